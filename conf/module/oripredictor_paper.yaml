# The paper's OriPredictor (supplementary "Implementation Details"): Hourglass with four stacks,
# MLP 277-1024-512-256-128-3, Adam lr 1e-4 decayed by 0.1 at epoch 60, batch 4, 100 epochs, 1500x600 input.
# This preset sets the network and optimiser; the whole recipe (data, GPU, epochs) is
#   python -m ems_lightning train experiment=paper_oripredictor
# The hourglass depth is not stated in the paper: 4 (Newell et al.) here.
defaults:
  - oripredictor
  - _self_

params:
  num_stacks: 4
  depth: 4
  width: 256
  out_channels: 256
  mlp_channels: [277, 1024, 512, 256, 128, 3]
  lr: 1.0e-4
  lr_milestones: [60]   # "decayed by 0.1 in the 60th epoch": epochs 0-59 at 1e-4, the rest at 1e-5 (0-based epochs)
  lr_milestone_fractions: null
  lr_gamma: 0.1
