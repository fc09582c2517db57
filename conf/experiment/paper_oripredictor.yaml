# @package _global_
# The paper's OriPredictor training (supplementary "Implementation Details"): Hourglass with four
# stacks at 1500x600, MLP 277-1024-512-256-128-3, Adam lr 1e-4 decayed by 0.1 at epoch 60 of 100,
# batch 4, on one GPU.
#   python -m ems_lightning train experiment=paper_oripredictor
defaults:
  - override /module: oripredictor_paper
  - override /data: synth_paper
  - override /trainer: gpu

trainer:
  max_epochs: 100
  limit_val_batches: 50   # validation on the first 200 training views (data=synth_paper)

data:
  augment:
    enabled: false   # the paper augments by the 3D flip and the 3 views only

tags: [paper_oripredictor]
