# The paper's RootFinder schedule: Adam lr 1e-5 decayed by 0.01, batch 4, 300 epochs, 1500x600 input.
#   python -m ems_lightning train module=rootfinder_paper data=synth_paper trainer=gpu trainer.max_epochs=300
defaults:
  - rootfinder
  - _self_

params:
  base_channels: 64
  lr: 1.0e-5
  lr_decay: 0.01
