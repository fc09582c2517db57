# Every fiber grows a fixed number of steps (length steps·s̄).
name: max_steps
params:
  steps: 5
