# @package _global_
# Table "ablation", row "Baseline": random roots in the mask (ground-truth count), OriPredictor, mean length.
defaults:
  - override /pipeline/roots: random
  - override /pipeline/orienter: learned
  - override /pipeline/ender: mean_length
stage: full
table: ablation
table_row: baseline
