# OriPredictor (paper Sec. 5.3): stacked Hourglass on the orientation map, pixel-aligned features
# F(pi(p)) + positional encoding Phi(p) -> MLP -> unit 3D direction; L1 loss on every stack.
# CPU default: a small encoder/decoder that learns a useful field in minutes.
# Paper preset: module=oripredictor_paper.
name: oripredictor
params:
  # encoder (ems_lightning.nets.hourglass.StackedHourglass)
  num_stacks: 2
  depth: 3
  width: 64
  out_channels: 64
  num_groups: 32
  stem_stride: 4
  upsample: nearest
  # decoder (ems_lightning.nets.mlp.PointMLP): first = out_channels + 21 PE dims, last = 3
  mlp_channels: [85, 256, 128, 64, 3]
  refeed_input: false          # PIFu/HairStep-style: re-feed the joint feature into every layer
  mlp_activation: leaky_relu
  mlp_norm: none
  num_freqs: 3                 # Phi(p): 3 + 3*2*3 = 21 dims
  # optimisation: Adam, lr x lr_gamma at 60% of the run (the paper: epoch 60 of 100)
  lr: 1.0e-3
  weight_decay: 0.0
  lr_milestones: null          # epochs; null = use lr_milestone_fractions
  lr_milestone_fractions: [0.6]
  lr_gamma: 0.1
  max_epochs: ${trainer.max_epochs}
  # training queries: points along the ground-truth fibers (+ Gaussian jitter, world units)
  points_per_view: 4096
  point_jitter: 0.002
  image_log_every: 1
monitor: val/ori_l2
monitor_mode: min
