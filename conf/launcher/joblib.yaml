# @package _global_
# Local parallel sweeps with Hydra's joblib launcher (pip install 'ems_lightning[sweep]'):
#   python -m ems_lightning evaluate -m experiment=table_ablation launcher=joblib hydra.launcher.n_jobs=2 ckpt.…=…
# Each job is a separate process; give each a share of the cores (e.g. OMP_NUM_THREADS=1 with n_jobs = cores).
defaults:
  - override /hydra/launcher: joblib

hydra:
  launcher:
    n_jobs: 2          # parallel jobs (-1 = one per core)
    backend: loky      # processes, not threads (torch releases the GIL, but each job builds its own pipeline)
    verbose: 0
