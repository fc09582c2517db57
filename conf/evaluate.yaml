# Evaluate a strategy on a split. Example (roots, the paper's RootFinder table):
#   python -m ems_lightning evaluate stage=roots pipeline/roots=density ckpt.rootfinder=PATH
#   python -m ems_lightning evaluate stage=orientation pipeline/orienter=learned ckpt.oripredictor=PATH
#   python -m ems_lightning evaluate stage=length pipeline/ender=rnn ckpt.fiberender=PATH ckpt.oripredictor=PATH
defaults:
  - paths: default
  - hydra: default
  - data: synth
  - pipeline/roots: density
  - pipeline/orienter: learned
  - pipeline/ender: rnn
  - _self_

task_name: evaluate
stage: roots            # roots | orientation | length | full (the whole pipeline)
split: test
max_views: null         # evaluate only the first N views of the split
render_views: 3         # stage=full: PNG renders (3 viewpoints, beside the ground truth) of the first N views
seed: 0
radii: [0.04, 0.02, 0.01]
ckpt:
  rootfinder: null
  oripredictor: null
  fiberender: null
# The paper's growing algorithm (ems_lightning.synthesis.grow).
synthesis:
  step_length: 0.014    # s̄ (face width 2)
  theta_deg: 30.0       # smoothing threshold θ
  max_steps: 64
plugins: []
