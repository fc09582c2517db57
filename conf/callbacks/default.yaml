# best-<epoch>.ckpt: the best epoch by the module's monitor (`test_after_fit` tests it; listed first, so
# it is the trainer's `checkpoint_callback`)
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${hydra:runtime.output_dir}/checkpoints
  filename: "best-{epoch:03d}"
  monitor: ${module.monitor}
  mode: ${module.monitor_mode}
  save_top_k: 1
  auto_insert_metric_name: false
# last.ckpt: the latest epoch, replaced every epoch (what `ckpt_path=` resumes from). Not the best
# callback's `save_last`: Lightning (2.6) only copies a checkpoint that callback saves, i.e. the best one.
last_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${hydra:runtime.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  every_n_epochs: 1
  enable_version_counter: false
  auto_insert_metric_name: false
progress_bar:
  _target_: lightning.pytorch.callbacks.TQDMProgressBar
  refresh_rate: 1
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
