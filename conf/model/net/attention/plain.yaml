# Plain multi-head SDPA that ignores poses: the control row.
_target_: drope_traj.nn.attention.plain.PlainAttention
_partial_: true          # the network calls it once per block with dim and num_heads
dropout: 0.0
