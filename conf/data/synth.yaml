# The embedded procedural EBStore-like dataset (CPU default size).
# Generated into the cache on first use; see ems_lightning.data.synth_config.SynthConfig.
name: synth
root: null                  # a dataset folder in the on-disk format (e.g. real data); null = generated cache
cache_dir: ${paths.cache_dir}/datasets
generation_workers: 1

# --- generator (change any of these and a new dataset is generated: the cache is keyed by a hash)
seed: 0
num_identities: 60
val_identities: 4
test_identities: 6
flip: true
views_per_model: 3
image_width: 384
image_height: 160
camera_radius: 4.0
azimuth_range_deg: 10.0
polar_range_deg: 15.0
view_half_width: 1.05
mean_fibers: 973.6
between_brows_prob: 0.35
head_samples: 50000
min_clearance: 0.0008
fiber_width_px: 0.6

# --- loading
orientation_source: rendered   # rendered | gabor (estimated from photo.png on the device)
batch_size: 4
num_workers: 0
splits: {train: train, val: val, test: test}
# Ground-truth density kernels (pixels): sigma = beta x mean distance to the k nearest roots, clamped.
# At 384x160 a root's 3 nearest roots lie ~1.3 px away (median), so beta x that is ~0.4 px and
# sigma_min=1.5 px sets most kernels (see README RootFinder).
density: {k: 3, beta: 0.3, sigma_min: 1.5, sigma_max: 4.0}
gabor: {name: gabor, params: {}}   # orientation filter for orientation_source=gabor
# Kornia batch augmentation on the device, training only (ems_lightning.data.augment.BatchAugment).
# Geometric transforms keep orientation, mask, density, roots and the camera consistent.
augment:
  enabled: true
  rotation_deg: 5.0
  scale: [0.95, 1.05]
  translate_frac: 0.03
  hflip: false               # only for purely 2D modules (the 3D mirror is already in the data)
  p_geometric: 0.5
  noise_std: 0.0
  blur_sigma: null
  p_photometric: 1.0
  orientation_jitter_deg: 0.0
  mask_dropout_p: 0.0
  mask_dropout_size: [0.02, 0.1]
