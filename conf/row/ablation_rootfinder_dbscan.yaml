# @package _global_
# Table "ablation", row "Baseline + RootFinder" with the paper's DBSCAN count: RootFinder roots, OriPredictor, mean length.
defaults:
  - override /pipeline/roots: density
  - override /pipeline/orienter: learned
  - override /pipeline/ender: mean_length
stage: full
table: ablation
table_row: rootfinder_dbscan
