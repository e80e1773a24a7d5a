# DRoPE-RoPE intra-head: each head's pairs split into a RoPE(x, y) part and a DRoPE(heading) part.
_target_: drope_traj.nn.attention.intra_head.IntraHeadAttention
_partial_: true          # the network calls it once per block with dim and num_heads
rope_fraction: 0.5       # share of each head's pairs rotated by position; the rest by heading
min_wavelength: 1.0
max_wavelength: 1000.0
harmonics: 1
value_transport: false
dropout: 0.0
