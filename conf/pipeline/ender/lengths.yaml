# Upper bound: every fiber ends at its ground-truth length level (context gt_steps), or at the given steps.
name: lengths
params:
  steps: null
