# Scene-centric baseline: sinusoidal absolute pose features added to the tokens, plain SDPA.
_target_: drope_traj.nn.attention.scene_centric.SceneCentricAttention
_partial_: true          # the network calls it once per block with dim and num_heads
num_frequencies: 16
min_wavelength: 1.0
max_wavelength: 1000.0
dropout: 0.0
