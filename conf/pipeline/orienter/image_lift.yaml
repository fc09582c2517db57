# Rule-based baseline: the image's 2D orientation lifted onto the skin's tangent plane,
# signed to grow laterally (away from the brow's medial end; ties up).
name: image_lift
params:
  normal_samples: 50000   # dense brow samples for skin normals
  seed: ${oc.select:seed,0}
  mask_threshold: 0.5     # below this mask value at pi(p): fall back to the lateral tangent direction
  up_weight: 0.0          # weight of t_y in the sign rule (0 = purely lateral)
