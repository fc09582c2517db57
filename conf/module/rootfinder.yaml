# RootFinder (paper Sec. 5.2): U-Net orientation map -> root density map, MSE loss.
# CPU default: a small U-Net that trains in minutes. Paper preset: module=rootfinder_paper.
name: rootfinder
params:
  base_channels: 16
  depth: 4
  norm: batch
  lr: 1.0e-3
  weight_decay: 0.0
  lr_decay: 0.01
  max_epochs: ${trainer.max_epochs}
  density_scale: 100.0
  image_log_every: 1
monitor: val/loss
monitor_mode: min
