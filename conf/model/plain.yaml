# Control: attention that ignores poses entirely.
defaults:
  - default
  - override net/attention: plain
  - _self_
