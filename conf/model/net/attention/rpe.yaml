# QCNet-style relative pose embedding on keys and values, K nearest keys per query (paper: 50).
_target_: drope_traj.nn.attention.rpe.RPEAttention
_partial_: true          # the network calls it once per block with dim and num_heads
k_neighbours: 50         # null = every key (full mode, O(N^2) memory; see rpe_full.yaml)
num_frequencies: 64      # learnable Fourier frequencies per relative-pose input (QCNet: 64)
share_embedding: true    # QCNet: kNN + relative-pose embedding once per relation and forward, shared by its layers
dropout: 0.0
