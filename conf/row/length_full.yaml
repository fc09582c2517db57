# @package _global_
# Table "length", row "FiberEnder": module=fiberender (ckpt.fiberender).
defaults:
  - override /pipeline/orienter: learned
  - override /pipeline/ender: rnn
stage: length
table: length
table_row: full
pipeline:
  ender:
    params:
      module_type: fiberender   # the full FiberEnder (not an ablated variant)
