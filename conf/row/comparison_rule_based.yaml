# @package _global_
# Table "comparison", row "Rule-based": random roots in the mask, the image orientation lifted onto the head, stop on leaving the mask.
defaults:
  - override /pipeline/roots: random
  - override /pipeline/orienter: image_lift
  - override /pipeline/ender: mask_exit
stage: full
table: comparison
table_row: rule_based
