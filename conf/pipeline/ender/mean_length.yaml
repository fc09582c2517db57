# The paper's baseline "End with mean length": every fiber grows `level` steps; null = the mean
# ground-truth fiber length of the training split in steps of s̄ (fitted; the paper's 0.0714 -> 5).
name: mean_length
params:
  level: null
  step_length: ${oc.select:synthesis.step_length,0.014}
