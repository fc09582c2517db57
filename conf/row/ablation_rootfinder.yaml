# @package _global_
# Table "ablation", row "Baseline + RootFinder": RootFinder roots (integral count), OriPredictor, mean length.
defaults:
  - override /pipeline/roots: density_count
  - override /pipeline/orienter: learned
  - override /pipeline/ender: mean_length
stage: full
table: ablation
table_row: rootfinder
