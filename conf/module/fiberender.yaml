# FiberEnder (paper Sec. 5.4): per growing step G(p) = [F(pi(p)), Phi(p)] (1-stack Hourglass features +
# positional encoding) -> stacked GRU -> MLP on [h_q, Phi(p_{q-1})] -> p(continue); BCE on one
# {full sequence: stop, random proper prefix: continue} pair per fiber and epoch.
# CPU default: a small encoder/GRU/MLP, ground-truth fibers resampled at the growing step, encoder from scratch.
# The paper's recipe (pseudo-labels from a trained OriPredictor, encoder initialised from it):
#   ... module.params.labels=pseudo module.params.pseudo_oripredictor=PATH module.params.init_from=PATH
# (init_from copies encoder tensors whose names and shapes match: use the OriPredictor's width/out/depth/stem).
# Paper preset: module=fiberender_paper.
name: fiberender
params:
  # encoder (ems_lightning.nets.hourglass.StackedHourglass); only the last stack is used
  num_stacks: 1
  depth: 3
  width: 64
  out_channels: 64
  num_groups: 32
  stem_stride: 4
  upsample: nearest
  num_freqs: 3                 # Phi(p): 21 dims
  # stacked one-directional GRU over G(p_0..p_{q-1}) (the paper: hidden 256; layers not stated -> 2)
  gru_hidden: 64
  gru_layers: 2
  # decoder: first = gru_hidden + 21 (fiberender), last = 1 logit of "continue"
  mlp_channels: [85, 128, 64, 1]
  mlp_activation: leaky_relu
  # training fibers: gt (ground truth resampled at s-bar) | pseudo (grown by pseudo_oripredictor, GT lengths)
  labels: gt
  pseudo_oripredictor: null   # an OriPredictor checkpoint (labels=pseudo)
  init_from: null              # an OriPredictor checkpoint for the encoder (the paper), or null = from scratch
  fiber_chunk: 2048            # fibers per GRU/decoder chunk (activation-checkpointed when a view has more)
  threshold: 0.5               # p(continue) below which a fiber stops (val/acc, val/mle); val/mle_best calibrates
  mle_margin: 8                # val/mle: steps past the GT tip the ender may still grow (the cap)
  mean_level: 5                # val/mle_mean_length: every fiber at this level (the paper's mean length)
  step_length: 0.014           # s-bar of the training fibers, their levels and the MLE (= synthesis.step_length)
  theta_deg: 30.0              # labels=pseudo: the synthesis' smoothing threshold when growing training fibers
  # optimisation: Adam, lr x lr_gamma at 50% of the run (the paper: epoch 50 of 100)
  lr: 1.0e-3
  weight_decay: 0.0
  lr_milestones: null
  lr_milestone_fractions: [0.5]
  lr_gamma: 0.1
  max_epochs: ${trainer.max_epochs}
  image_log_every: 1
monitor: val/mle_best          # the MLE at the validation-calibrated threshold (what the rnn ender uses)
monitor_mode: min
