# @package _global_
# Train on orientation maps estimated from the synthetic photos (the real-image path's input)
# instead of the rendered ones, with photometric augmentation of the photo.
#   python -m ems_lightning train experiment=gabor_orientation module=<name>
data:
  orientation_source: gabor
  augment:
    noise_std: 0.01
    blur_sigma: [0.3, 0.8]
    mask_dropout_p: 0.2

tags: [gabor_orientation]
