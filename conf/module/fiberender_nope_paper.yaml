# The paper-sized "w/o PE" ablation (fiberender_paper without Phi): decoder 256-1024-512-256-128-1.
defaults:
  - fiberender_paper
  - _self_

name: fiberender_nope
params:
  mlp_channels: [256, 1024, 512, 256, 128, 1]
