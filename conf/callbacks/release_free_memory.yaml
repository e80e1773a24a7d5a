# Return malloc's free pages to the kernel every 5 training steps. The apps keep large blocks in
# the heap (drope_traj.core.allocator), which fragments when block sizes change between batches,
# as RPE's edge lists do. A paper-table RPE job (one torch thread, beside one other job) without
# trimming grew to 15.7 GB of RSS by step 104, still climbing (live peak 4.4 GiB), at 8.3 s/step;
# trimming every 20 steps still grew (13.6 GB at step 74; the OOM killer took it at step 91 when a
# benchmark started beside it); every step held it at 0.8-3.8 GB at 11 s/step; glibc's own malloc
# (DROPE_TRAJ_MALLOC=system) at ~3.4 GB at 14 s/step. Every 5 steps: the project table's RPE job
# stays at 3.0-4.3 GB at 5.0 s/step (a lighter setting; results/heap_trim.md). The rotary rows
# allocate the same sizes each step and barely notice. The paper table's RPE job (no radii, every
# query fills its 50 nearest) outgrows every 5 steps: 13.9 GB, OOM-killed beside a second job; the
# Table 2 experiments trim every step (10.3-11.3 GiB at most).
# 0 turns it off.
release_free_memory:
  _target_: drope_traj.model.callbacks.ReleaseFreeMemory
  every_n_steps: 5
