# DDP simulated on CPU (2 processes, gloo): exercises metric reduction and data splitting.
defaults:
  - default

strategy: ddp_spawn
accelerator: cpu
devices: 2
num_nodes: 1
use_distributed_sampler: false
