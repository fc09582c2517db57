# @package _global_
# Table "comparison", row "EMS": RootFinder (integral count), OriPredictor, FiberEnder.
defaults:
  - override /pipeline/roots: density_count
  - override /pipeline/orienter: learned
  - override /pipeline/ender: rnn
stage: full
table: comparison
table_row: ems
pipeline:
  ender:
    params:
      module_type: fiberender   # the full FiberEnder (not an ablated variant)
