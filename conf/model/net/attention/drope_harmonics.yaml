# Beyond-paper: head-by-head with DRoPE integer harmonics (pair i turns by (i mod K + 1) * theta).
defaults:
  - head_by_head
  - _self_

harmonics: 4
