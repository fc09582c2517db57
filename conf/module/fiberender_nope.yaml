# FiberEnder without positional encoding (the paper's "w/o PE" ablation): G(p) = F(pi(p)), decoder on h_q.
# Paper size: module=fiberender_nope_paper.
defaults:
  - fiberender
  - _self_

name: fiberender_nope
params:
  mlp_channels: [64, 128, 64, 1]   # first = gru_hidden
