# Tasks that write no run directory (their output goes where the user says).
defaults:
  - override hydra_logging: none
  - override job_logging: none

run:
  dir: .
output_subdir: null
job:
  chdir: false
