# @package _global_
# The paper's FiberEnder training (supplementary "Implementation Details"): the encoder loaded from a
# trained OriPredictor, trained on pseudo-labels (fibers that OriPredictor grows from the ground-truth
# roots, cut at the ground-truth lengths), Adam lr 1e-4 decayed by 0.1 at epoch 50 of 100, 1500x600,
# on one GPU. The OriPredictor checkpoint is required:
#   python -m ems_lightning train experiment=paper_fiberender module.params.pseudo_oripredictor=PATH
# The ablations keep the recipe: add module=fiberender_nope_paper or module=fiberender_norecurrent_paper.
defaults:
  - override /module: fiberender_paper
  - override /data: synth_paper
  - override /trainer: gpu

trainer:
  max_epochs: 100
  limit_val_batches: 200   # validation on the first 200 training views (data=synth_paper)

data:
  batch_size: 1    # "all fibers of one eyebrow are passed into the network in a batch"
  augment:
    enabled: false   # the paper augments by the 3D flip and the 3 views only

module:
  params:
    labels: pseudo
    # pseudo_oripredictor: the OriPredictor checkpoint, given on the command line (required by labels=pseudo)
    init_from: ${module.params.pseudo_oripredictor}   # the paper: "we load a pre-trained checkpoint"

tags: [paper_fiberender]
