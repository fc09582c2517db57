# The paper's RootFinder schedule: Adam lr 1e-5 decayed by 0.01, batch 4, 300 epochs, 1500x600 input.
# This preset sets the network and optimiser; the whole recipe (data, GPU, epochs) is
#   python -m ems_lightning train experiment=paper_rootfinder
# The paper names only "a U-Net [Ronneberger 2015]". Our U-Net (nets/unet.py) keeps its 4-level
# 64...1024 widths and its skips, and chooses what the paper leaves open: same padding (output size
# = input size, the density is compared pixel for pixel), bilinear upsampling and BatchNorm.
defaults:
  - rootfinder
  - _self_

params:
  base_channels: 64
  lr: 1.0e-5
  lr_decay: 0.01
