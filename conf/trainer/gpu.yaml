defaults:
  - cpu
  - _self_
accelerator: gpu
devices: 1
precision: 32-true
# Deterministic algorithms where CUDA has them; warn (not fail) for ops without one (e.g. bilinear
# upsampling backward), which deterministic=true would turn into errors on a GPU.
deterministic: warn
