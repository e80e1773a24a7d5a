# Real WOMD (v1.2+ Scenario TFRecords), preprocessed per split, e.g.
#   drope-preprocess input='/datasets/womd/training/*.tfrecord*' output_dir=${paths.data_dir}/womd/train
# Point paths.data_dir (or these keys) elsewhere from the CLI or conf/local/. The shard folders
# may also be URL prefixes that webdataset's gopen streams (http(s)://, pipe:...).
defaults:
  - /action_space@action_space: default
  - _self_

_target_: drope_traj.data.datamodule.SceneDataModule
train_dir: ${paths.data_dir}/womd/train
val_dir: ${paths.data_dir}/womd/val
test_dir: ${paths.data_dir}/womd/test
batch_size: 64             # paper: 64 per step
eval_batch_size: 16
num_workers: 8
seed: ${oc.select:seed,0}
shuffle_window: 8
size_batches: false        # true: training batches of scenes with similar agent counts (less padding)
drop_last: true
val_subset: 512            # fast closed-loop validation; null = the whole validation split
pin_memory: true
prefetch_factor: 2
multiprocessing_context: forkserver   # workers start small, not forked from the trainer (null: platform default)
