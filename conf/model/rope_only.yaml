# RoPE on position and on heading (the variant the paper argues against: not 2*pi-periodic).
defaults:
  - default
  - override net/attention: rope_only
  - _self_
