# Multi-device / multi-node Lightning DDP. On CPU: trainer=ddp trainer.accelerator=cpu trainer.devices=2
defaults:
  - cpu
  - _self_
accelerator: auto
devices: 2
num_nodes: 1
strategy: ddp
sync_batchnorm: true
