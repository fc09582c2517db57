# Baseline: one constant growing direction, mirrored across the face's midplane; the mean
# ground-truth segment direction of the training split unless `direction` is given.
name: mean_direction
params:
  direction: null
