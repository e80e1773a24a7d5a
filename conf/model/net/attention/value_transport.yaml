# Beyond-paper: head-by-head with rotary value transport (outputs carry relative pose).
defaults:
  - head_by_head
  - _self_

value_transport: true
