_target_: lightning.pytorch.Trainer
accelerator: cpu
devices: 1
max_epochs: 20
log_every_n_steps: 1   # a CPU step takes ~1 s: every step costs nothing, and short runs still log train/*
check_val_every_n_epoch: 1
deterministic: ${deterministic}
default_root_dir: ${hydra:runtime.output_dir}
enable_progress_bar: true
fast_dev_run: false
limit_train_batches: 1.0
limit_val_batches: 1.0
gradient_clip_val: null
precision: 32-true
