# Plain progress lines (step / max_steps, loss, steps/s, elapsed, ETA) when stdout is no terminal,
# e.g. `make quickstart > log 2>&1`; on a terminal the rich bar shows the same.
progress_log:
  _target_: drope_traj.model.callbacks.ProgressLog
  every_n_steps: null      # a line every N optimiser steps (null: by time only)
  every_s: 30              # ... or every this many seconds, whichever comes first
  first_after: 10          # the first line (with an ETA) after this many steps
  on_tty: first            # on a terminal (rich bar): none | first (the early ETA only) | all
