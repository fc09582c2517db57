# The paper's RootFinder schedule: Adam lr 1e-5 decayed by 0.01, batch 4, 300 epochs, 1500x600 input.
# This preset sets the network and optimiser; the whole recipe (data, GPU, epochs) is
#   python -m ems_lightning train experiment=paper_rootfinder
defaults:
  - rootfinder
  - _self_

params:
  base_channels: 64
  lr: 1.0e-5
  lr_decay: 0.01
