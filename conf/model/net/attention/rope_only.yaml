# RoPE-only (paper's failure case): RoPE on position and multi-frequency RoPE on heading.
_target_: drope_traj.nn.attention.rope_only.RoPEOnlyAttention
_partial_: true          # the network calls it once per block with dim and num_heads
min_wavelength: 1.0
max_wavelength: 1000.0
heading_base: 10000.0    # RoFormer frequency ladder applied to the heading angle
value_transport: false
dropout: 0.0
