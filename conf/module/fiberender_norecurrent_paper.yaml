# The paper-sized "w/o recurrent module" ablation: MLP 277-1024-512-256-128-1 on G(p_{q-1}) (256 + 21).
defaults:
  - fiberender_paper
  - _self_

name: fiberender_norecurrent
params:
  mlp_channels: [277, 1024, 512, 256, 128, 1]
