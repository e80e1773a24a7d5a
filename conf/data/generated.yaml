# SUMO-generated scenes (drope-generate -> drope-preprocess), one shard folder per split:
#   drope-preprocess input='data/generated/train/*.tfrecord*' output_dir=data/processed/train
defaults:
  - /action_space@action_space: default
  - _self_

_target_: drope_traj.data.datamodule.SceneDataModule
train_dir: ${paths.data_dir}/processed/train
val_dir: ${paths.data_dir}/processed/val
test_dir: ${paths.data_dir}/processed/test
batch_size: 8
eval_batch_size: 8
num_workers: 2
seed: ${oc.select:seed,0}
shuffle_window: 4          # shard pieces shuffled together (the deterministic shuffle buffer)
size_batches: false        # true: training batches of scenes with similar agent counts (less padding)
drop_last: true
val_subset: null           # e.g. 64: closed-loop validation on the first 64 val scenes only
pin_memory: false
prefetch_factor: 2
multiprocessing_context: forkserver   # workers start small, not forked from the trainer (null: platform default)
