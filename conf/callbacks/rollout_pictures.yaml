# PNGs of the first validation scenes' rollouts, written to disk and sent to every image logger.
rollout_pictures:
  _target_: drope_traj.model.callbacks.RolloutPictures
  output_dir: ${paths.output_dir}/rollouts
  num_scenes: 2
  every_n_epochs: 1
