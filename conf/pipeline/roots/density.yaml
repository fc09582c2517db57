# The paper's RootFinder roots: density -> DBSCAN count -> K-Means centres -> lift.
name: density
params:
  checkpoint: ${ckpt.rootfinder}
  threshold: 0.01
  eps: 1.5
  min_samples: 2
  mask_dilate_px: 2     # density outside the fiber mask dilated by this many px is dropped (-1: off)
  weight_power: 2.0     # K-Means weighs pixels by density**p; 2 makes the centres follow the density (1: plain)
  supersample: 1        # K-Means on the pixels (the paper); n: on the map resampled n times finer
  lift_samples: 50000
  device: ${oc.select:device,null}   # where the U-Net runs: the task's `device` (null = CPU)
  seed: ${seed}
