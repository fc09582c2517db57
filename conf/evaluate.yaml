# Evaluate a strategy on a split. Example (roots, the paper's RootFinder table):
#   python -m ems_lightning evaluate stage=roots pipeline/roots=density ckpt.rootfinder=PATH
defaults:
  - paths: default
  - hydra: default
  - data: synth
  - pipeline/roots: density
  - _self_

task_name: evaluate
stage: roots            # roots (later issues add the whole pipeline)
split: test
max_views: null         # evaluate only the first N views of the split
seed: 0
radii: [0.04, 0.02, 0.01]
ckpt:
  rootfinder: null
plugins: []
