# @package hydra.launcher
# SLURM through submitit: `drope-train -m hydra/launcher=slurm model=rpe,head_by_head`.
# Site facts (partition, account, qos) belong in the git-ignored conf/local/default.yaml, e.g.
#   hydra: {launcher: {partition: gpu, account: my_lab}}
defaults:
  - submitit_slurm

timeout_min: 1440
nodes: ${trainer.num_nodes}
tasks_per_node: ${trainer.devices}
gpus_per_node: ${trainer.devices}
cpus_per_task: 8
mem_gb: 64
max_num_timeout: 3       # resubmit on preemption; training resumes from last.ckpt
