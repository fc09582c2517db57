# Multi-device / multi-node Lightning DDP. On CPU: trainer=ddp trainer.accelerator=cpu trainer.devices=2
defaults:
  - cpu
  - _self_
accelerator: auto
devices: 2
num_nodes: 1
strategy: ddp
# BatchNorm statistics synchronised across processes on GPUs; PyTorch's SyncBatchNorm needs CUDA,
# so on CPU (gloo) each process keeps its own.
sync_batchnorm: ${ems_on_cuda:${trainer.accelerator}}
