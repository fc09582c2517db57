# @package _global_
# One batch of train/val/test, no loggers: checks that everything runs.
defaults:
  - override /logger: none

trainer:
  fast_dev_run: true
  enable_progress_bar: false
