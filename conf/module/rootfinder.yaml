# RootFinder (paper Sec. 5.2): U-Net orientation map -> root density map, MSE loss.
# CPU default: a small U-Net that trains in minutes. Paper preset: module=rootfinder_paper.
name: rootfinder
params:
  base_channels: 16
  depth: 4
  norm: batch
  lr: 1.0e-3
  weight_decay: 0.0
  lr_decay: 0.1           # total exponential decay over max_epochs (paper preset: 0.01)
  max_epochs: ${trainer.max_epochs}
  density_scale: 10.0     # target multiplier: brow densities ~0.3 roots/px become O(1) outputs
  loss_cell_sizes: [1]    # the paper's pixel MSE; e.g. [1, 3, 6, 12] adds cell-count errors (density_loss.py)
  image_log_every: 1
monitor: val/loss
monitor_mode: min
# Extra callbacks of this module (merged with the `callbacks` group by the train task).
callbacks:
  root_metrics:   # val/<strategy>/{nde,dcd}@φ after clustering + lifting, on a few val views
    _target_: ems_lightning.callbacks.root_metrics.RootMetricsCallback
    num_views: 4
    every_n_epochs: 1
    strategies: [density, density_count]
    radii: [0.04, 0.02, 0.01]
    lift_samples: 50000
