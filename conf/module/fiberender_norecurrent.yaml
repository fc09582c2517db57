# FiberEnder without the recurrent module (the paper's "w/o recurrent module" ablation):
# an MLP on G(p_{q-1}) = [F(pi(p)), Phi(p)] of the current tip alone. Paper size: module=fiberender_norecurrent_paper.
defaults:
  - fiberender
  - _self_

name: fiberender_norecurrent
params:
  mlp_channels: [85, 128, 64, 1]   # first = out_channels + 21
