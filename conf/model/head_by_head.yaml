# DRoPE-RoPE head-by-head (paper's best, the default): even heads RoPE(x, y), odd heads DRoPE(heading).
defaults:
  - default
  - override net/attention: head_by_head
  - _self_
