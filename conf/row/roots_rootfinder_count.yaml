# @package _global_
# Table "roots", row "RootFinder (integral count)": RootFinder with the count from the density integral (beyond the paper).
defaults:
  - override /pipeline/roots: density_count
stage: roots
table: roots
table_row: rootfinder_count
