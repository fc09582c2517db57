# Train one network. Example:
#   python -m ems_lightning train module=<name> data=synth trainer=cpu logger=tensorboard
defaults:
  - _self_
  - paths: default
  - hydra: default
  - data: synth
  - module: ???
  - trainer: cpu
  - logger: tensorboard
  - callbacks: default
  - experiment: null
  - launcher: null   # joblib (local parallel sweeps) | slurm (submitit); default: sequential
  - debug: null

task_name: train
# Free-form labels of the run (experiments set them).
tags: []
seed: 42
# Lightning's deterministic algorithms switch (also seeds every worker).
deterministic: true
# Modules to import at start so that their registry entries exist (third-party variants).
plugins: []
# Resume from a checkpoint (path) or null.
ckpt_path: null
# Run the test loop with the best checkpoint after fitting.
test_after_fit: false
