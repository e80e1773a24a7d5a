# drope-preprocess: scenario TFRecords (real WOMD or generated) -> scene shards + manifest.json.
#   drope-preprocess input='data/generated/train/*.tfrecord*' output_dir=data/processed/train num_workers=2
#   drope-preprocess input=../shared/womd/motion_data_one_scenario.tfrecord output_dir=data/processed/womd_one
# Re-running resumes: finished shards (marker with the same config hash) are skipped.
# An input that holds records but yields no scene at all exits with code 65 and one line of reasons.
#
# Cluster fan-out (WOMD: 1000 training files): one Hydra multirun job per slice of the sorted
# input files (job i takes files i, i + num_jobs, ...), e.g. through the submitit SLURM launcher:
#   drope-preprocess -m hydra/launcher=submitit_slurm hydra.launcher.cpus_per_task=16 \
#     hydra.launcher.timeout_min=240 num_workers=16 num_jobs=50 'job_index=range(0,50)' \
#     input='/datasets/womd/training/*.tfrecord*' output_dir=/scratch/womd/train
#   drope-preprocess stage=manifest input='/datasets/womd/training/*.tfrecord*' output_dir=/scratch/womd/train
# (every job refreshes manifest.json from the markers present; the last line makes it complete.)
defaults:
  - action_space: default
  - paths: default
  - hydra: default
  - _self_

task_name: preprocess
input: ???                 # TFRecord path, glob, or list of them
output_dir: ???            # shard folder for this split
stage: all                 # all: write shards + manifest | manifest: only rebuild manifest.json
scenes_per_shard: 64
num_workers: 1             # processes, each takes whole input files
num_jobs: 1                # cluster fan-out: this job handles files job_index::num_jobs
job_index: 0
overwrite: false           # redo chunks made with another config instead of refusing (each old shard is
                           # replaced by its finished new version; outputs of this config are kept)

scene:
  _target_: drope_traj.data.scene.SceneConfig
  max_agents: 128          # sim (valid at current) and eval agents are always kept
  max_map_tokens: 1024     # paper: 1024 map tokens
  segment_length: 25.0     # metres, paper: <= 25 m per map token
  points_per_token: 11
  heading_weight: 10.0     # inverse kinematics cost: |dp|^2 + w_h dh^2 + w_v dv^2; 10 keeps the
                           #   yaw labels from oscillating (kinematics.DEFAULT_HEADING_WEIGHT)
  speed_weight: 0.01
