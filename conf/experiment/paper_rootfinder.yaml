# @package _global_
# The paper's RootFinder training (supplementary "Implementation Details"): U-Net at 1500x600,
# Adam lr 1e-5 decayed by 0.01 over 300 epochs, batch 4, on one GPU.
#   python -m ems_lightning train experiment=paper_rootfinder
defaults:
  - override /module: rootfinder_paper
  - override /data: synth_paper
  - override /trainer: gpu

trainer:
  max_epochs: 300
  limit_val_batches: 50   # validation on the first 200 training views (data=synth_paper)

data:
  augment:
    enabled: false   # the paper augments by the 3D flip and the 3 views only

tags: [paper_rootfinder]
