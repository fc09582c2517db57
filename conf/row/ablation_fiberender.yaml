# @package _global_
# Table "ablation", row "Baseline + FiberEnder": random roots (ground-truth count), OriPredictor, FiberEnder.
defaults:
  - override /pipeline/roots: random
  - override /pipeline/orienter: learned
  - override /pipeline/ender: rnn
stage: full
table: ablation
table_row: fiberender
pipeline:
  ender:
    params:
      module_type: fiberender   # the full FiberEnder (not an ablated variant)
