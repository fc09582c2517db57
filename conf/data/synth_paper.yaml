# The paper's reference sizes: 400 identities, flipped, 3 views each at 1500x600:
# 367 train identities x 6 = 2202 training images and 33 x 6 = 198 test images.
# The paper has no validation split; validation runs on the test split here, as there.
defaults:
  - synth
  - _self_

num_identities: 400
val_identities: 0
test_identities: 33
image_width: 1500
image_height: 600
generation_workers: 2
splits: {train: train, val: test, test: test}
