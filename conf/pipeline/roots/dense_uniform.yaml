# Scalp-hair convention: dense pre-sampled roots on the whole brow-bone region.
name: dense_uniform
params:
  num_roots: 4000
  seed: ${seed}
