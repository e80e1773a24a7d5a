# QCNet-style relative pose embedding on the 50 nearest keys (paper's RPE baseline).
defaults:
  - default
  - override net/attention: rpe
  - _self_
