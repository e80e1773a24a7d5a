# RPE with one relative-pose embedding per layer (each of the 12 spatial attentions embeds anew):
# the pre-QCNet-faithful variant, kept for comparison (issue 14, item 2).
defaults:
  - rpe
  - _self_

share_embedding: false
