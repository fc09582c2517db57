# The paper's baseline: uniform random pixels of the fiber mask, lifted.
# count_source: gt (oracle count) | density (RootFinder integral, needs ckpt.rootfinder) | fixed
name: random
params:
  count_source: gt
  fixed_count: 1000
  checkpoint: ${ckpt.rootfinder}
  mask_dilate_px: 2   # count_source=density: the integral inside the fiber mask dilated by this (as density_count)
  device: ${oc.select:device,null}
  lift_samples: 50000
  seed: ${seed}
