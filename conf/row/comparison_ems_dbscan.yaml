# @package _global_
# Table "comparison", row "EMS (paper's DBSCAN count)": RootFinder with the paper's DBSCAN count, OriPredictor, FiberEnder.
defaults:
  - override /pipeline/roots: density
  - override /pipeline/orienter: learned
  - override /pipeline/ender: rnn
stage: full
table: comparison
table_row: ems_dbscan
pipeline:
  ender:
    params:
      module_type: fiberender   # the full FiberEnder (not an ablated variant)
