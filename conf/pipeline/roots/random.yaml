# The paper's baseline: uniform random pixels of the fiber mask, lifted.
# count_source: gt (oracle count) | density (RootFinder integral, needs ckpt.rootfinder) | fixed
name: random
params:
  count_source: gt
  fixed_count: 1000
  checkpoint: ${ckpt.rootfinder}
  lift_samples: 50000
  seed: ${seed}
