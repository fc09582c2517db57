# @package _global_
# Table "length", row "FiberEnder w/o PE": module=fiberender_nope (ckpt.fiberender_nope).
defaults:
  - override /pipeline/orienter: learned
  - override /pipeline/ender: rnn_nope
stage: length
table: length
table_row: nope
