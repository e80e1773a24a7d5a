# Multi-GPU / multi-node data parallel: `trainer=ddp trainer.devices=8 trainer.num_nodes=4`.
defaults:
  - default

strategy: ddp
accelerator: gpu
devices: 4
num_nodes: 1
precision: bf16-mixed
sync_batchnorm: false
use_distributed_sampler: false   # the streaming dataset splits shards across ranks itself
