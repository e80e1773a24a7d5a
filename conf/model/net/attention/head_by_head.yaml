# DRoPE-RoPE head-by-head (paper's best): even heads RoPE(x, y), odd heads DRoPE(heading).
_target_: drope_traj.nn.attention.head_by_head.HeadByHeadAttention
_partial_: true          # the network calls it once per block with dim and num_heads
min_wavelength: 1.0      # metres; RoPE wavelengths are spaced geometrically in between
max_wavelength: 1000.0
harmonics: 1             # DRoPE integer harmonics (1 = the paper)
value_transport: false   # beyond-paper: rotate values by the key pose, outputs back by the query's
dropout: 0.0
