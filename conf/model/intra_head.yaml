# DRoPE-RoPE intra-head: every head splits its pairs between RoPE(x, y) and DRoPE(heading).
defaults:
  - default
  - override net/attention: intra_head
  - _self_
