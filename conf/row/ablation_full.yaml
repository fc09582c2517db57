# @package _global_
# Table "ablation", row "Full": RootFinder (integral count), OriPredictor, FiberEnder.
defaults:
  - override /pipeline/roots: density_count
  - override /pipeline/orienter: learned
  - override /pipeline/ender: rnn
stage: full
table: ablation
table_row: full
pipeline:
  ender:
    params:
      module_type: fiberender   # the full FiberEnder (not an ablated variant)
