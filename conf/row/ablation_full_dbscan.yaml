# @package _global_
# Table "ablation", row "Full" with the paper's DBSCAN count: RootFinder, OriPredictor, FiberEnder.
defaults:
  - override /pipeline/roots: density
  - override /pipeline/orienter: learned
  - override /pipeline/ender: rnn
stage: full
table: ablation
table_row: full_dbscan
pipeline:
  ender:
    params:
      module_type: fiberender   # the full FiberEnder (not an ablated variant)
