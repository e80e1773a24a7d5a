# Scene-centric baseline: absolute pose features in the tokens, plain attention.
defaults:
  - default
  - override net/attention: scene_centric
  - _self_
