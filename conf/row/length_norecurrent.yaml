# @package _global_
# Table "length", row "FiberEnder w/o recurrent module": module=fiberender_norecurrent (ckpt.fiberender_norecurrent).
defaults:
  - override /pipeline/orienter: learned
  - override /pipeline/ender: rnn_norecurrent
stage: length
table: length
table_row: norecurrent
