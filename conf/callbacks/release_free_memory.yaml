# Return malloc's free pages to the kernel every 5 training steps. The apps keep large blocks in
# the heap (drope_traj.core.allocator), which fragments when block sizes change between batches,
# as RPE's edge lists do: an RPE job of the paper table then grew to 12.6 GB of RSS by step 91
# (killed by the OOM killer; live peak 4.4 GiB) at 8.3 s/step; trimming every step held it at
# 0.8-3.8 GB at 11 s/step, glibc's own malloc at ~3.4 GB at 14 s/step; every 20 steps still grew
# (13.6 GB at step 74). The rotary rows allocate the same sizes each step and barely notice.
# 0 turns it off.
release_free_memory:
  _target_: drope_traj.model.callbacks.ReleaseFreeMemory
  every_n_steps: 5
