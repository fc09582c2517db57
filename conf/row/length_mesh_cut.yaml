# @package _global_
# Table "length", row "Cut by ground-truth mesh": stop where the next point leaves the ground-truth Zhu-Bridson mesh.
defaults:
  - override /pipeline/orienter: learned
  - override /pipeline/ender: mesh_cut
stage: length
table: length
table_row: mesh_cut
