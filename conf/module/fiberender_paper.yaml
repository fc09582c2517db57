# The paper's FiberEnder (supplementary "Implementation Details"): one Hourglass stack (encoder initialised from
# a trained OriPredictor), RNN hidden code 256, MLP 277-1024-512-256-128-1, Adam lr 1e-4 decayed by 0.1 at
# epoch 50 of 100, all fibers of an eyebrow in one batch, 1500x600 input, pseudo-labels from OriPredictor fibers.
# This preset sets the network and optimiser; the whole recipe (data, one eyebrow per batch, GPU, epochs,
# pseudo-labels, encoder initialisation) is
#   python -m ems_lightning train experiment=paper_fiberender module.params.pseudo_oripredictor=PATH
# Not stated in the paper: the GRU layer count (2) and
# the hourglass depth (4, as oripredictor_paper, so that init_from matches that checkpoint's first stack).
defaults:
  - fiberender
  - _self_

params:
  num_stacks: 1
  depth: 4
  width: 256
  out_channels: 256
  gru_hidden: 256
  gru_layers: 2
  mlp_channels: [277, 1024, 512, 256, 128, 1]
  fiber_chunk: 1024
  lr: 1.0e-4
  lr_milestones: [50]   # "in the 50th epoch": epochs 0-49 at 1e-4, the rest at 1e-5 (0-based epochs)
  lr_milestone_fractions: null
  lr_gamma: 0.1
