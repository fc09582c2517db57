# @package _global_
# Table "length", row "End with mean length (Baseline)": every fiber grows the training split's mean level.
defaults:
  - override /pipeline/orienter: learned
  - override /pipeline/ender: mean_length
stage: length
table: length
table_row: mean_length
