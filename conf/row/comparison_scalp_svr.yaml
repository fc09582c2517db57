# @package _global_
# Table "comparison", row "Scalp hair SVR": dense pre-sampled roots on the brow bone, OriPredictor, cut by the ground-truth mesh.
defaults:
  - override /pipeline/roots: dense_uniform
  - override /pipeline/orienter: learned
  - override /pipeline/ender: mesh_cut
stage: full
table: comparison
table_row: scalp_svr
pipeline:
  roots:
    params:
      num_roots: 10000             # "usually 10k" pre-sampled roots (the paper, Sec. 2)
  ender:
    params:
      remove_outside_roots: true   # strands outside the (ground-truth) volume are cut away, as in hair SVR
