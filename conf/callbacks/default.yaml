# Best (by the task's monitor) and last checkpoints in <run dir>/checkpoints; optional early stopping.
checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: best
  monitor: ${task.monitor}
  mode: min
  save_last: false         # last.ckpt comes from `last` below: Lightning 2.6 writes it here only with a new best
  save_top_k: 1
  auto_insert_metric_name: false
last:                      # last.ckpt at every validation, whatever the best is: the point a resume continues from
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: last
  monitor: null            # no monitor: the newest checkpoint replaces the previous one
  save_top_k: 1
  save_last: false
  save_on_train_epoch_end: false   # at the end of each validation (mid-epoch too), not of each epoch
  enable_version_counter: false    # always last.ckpt, never last-v1.ckpt
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
early_stopping: null       # e.g. callbacks=early_stopping
