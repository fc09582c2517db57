# Rule-based: stop a fiber when its tip projects outside the view's eyebrow mask (never at the root).
name: mask_exit
params:
  max_steps: 64
  threshold: 0.5          # mask values above this are inside
