# The paper's reference sizes: 400 identities, flipped, 3 views each at 1500x600:
# 367 train identities x 6 = 2202 training images and 33 x 6 = 198 test images.
# The paper has no validation split. Validation (checkpoint selection, the FiberEnder's calibrated stop
# threshold) runs on the training split, so that nothing is chosen on the test images; the paper
# recipes (experiment=paper_*) validate on its first 200 views (trainer.limit_val_batches=50).
defaults:
  - synth
  - _self_

num_identities: 400
val_identities: 0
test_identities: 33
image_width: 1500
image_height: 600
generation_workers: 2
splits: {train: train, val: train, test: test}
