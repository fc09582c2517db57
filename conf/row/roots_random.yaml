# @package _global_
# Table "roots", row "Random": uniform random pixels of the fiber mask (ground-truth count), lifted onto the brow bone.
defaults:
  - override /pipeline/roots: random
stage: roots
table: roots
table_row: random
