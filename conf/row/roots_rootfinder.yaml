# @package _global_
# Table "roots", row "RootFinder": the paper's RootFinder: density map -> DBSCAN count -> K-Means centres -> lift.
defaults:
  - override /pipeline/roots: density
stage: roots
table: roots
table_row: rootfinder
