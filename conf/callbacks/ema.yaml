# Exponential moving average of the weights (Lightning's EMAWeightAveraging): validation, the saved
# checkpoints' state_dict and so drope-eval use the average; the raw weights are kept in the
# checkpoint for resuming. Add it with callbacks=[default,ema]. Not in the defaults: on the
# quickstart it closed 45 % of the test gap against 47 % without (results/quickstart_batch.md).
ema:
  _target_: lightning.pytorch.callbacks.EMAWeightAveraging
  decay: 0.995             # horizon ~200 steps
  update_starting_at_step: null
