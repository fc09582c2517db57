# Evaluate a strategy on a split. Example (roots, the paper's RootFinder table):
#   python -m ems_lightning evaluate stage=roots pipeline/roots=density ckpt.rootfinder=PATH   (the paper's DBSCAN count)
#   python -m ems_lightning evaluate stage=orientation pipeline/orienter=learned ckpt.oripredictor=PATH
#   python -m ems_lightning evaluate stage=length pipeline/ender=rnn ckpt.fiberender=PATH ckpt.oripredictor=PATH
# The paper's tables, one Hydra multirun each (rows in conf/row/, tables in conf/experiment/table_*.yaml):
#   python -m ems_lightning evaluate -m experiment=table_ablation ckpt.rootfinder=… ckpt.oripredictor=… ckpt.fiberender=…
defaults:
  - paths: default
  - hydra: default
  - data: synth
  - pipeline/roots: density_count   # the recommended roots (the paper's DBSCAN count, `density`, finds ~5 per view here)
  - pipeline/orienter: learned
  - pipeline/ender: rnn
  - _self_
  - row: null           # one row of a paper table (conf/row/<row>.yaml: stage + pipeline)
  - experiment: null    # a paper table as a multirun (conf/experiment/table_*.yaml)
  - launcher: null      # joblib (local parallel) | slurm (submitit); default: Hydra's sequential launcher

task_name: evaluate
stage: roots            # roots | orientation | length | full (the whole pipeline)
split: test
max_views: null         # evaluate only the first N views of the split
render_views: 3         # stage=full: PNG renders (3 viewpoints, beside the ground truth) of the first N views
seed: 0
device: null            # where the networks of the pipeline run (null = CPU; e.g. cuda)
# CPU threads of torch (null = torch's default, one per core). float32 sums depend on the thread count
# (a 1e-4 change in IoU between 1 and 2 threads), so fix it to compare with metrics made elsewhere;
# metrics.json records the count the run used as `torch_threads`.
threads: null
# A run whose folder already holds a metrics.json of the same config is not run again (interrupted sweeps
# complete only the missing rows). false = always recompute.
resume: true
# Labels of a paper-table row (set by conf/row/*.yaml; read by the `tables` task).
table: null
table_row: null
tables_name: default  # experiment sweeps write to ${paths.log_dir}/tables/<tables_name>/<table>/<row>
radii: [0.04, 0.02, 0.01]
ckpt:
  rootfinder: null
  oripredictor: null
  fiberender: null
  fiberender_nope: null          # pipeline/ender=rnn_nope (the length table)
  fiberender_norecurrent: null   # pipeline/ender=rnn_norecurrent (the length table)
# The paper's growing algorithm (ems_lightning.synthesis.grow).
synthesis:
  step_length: 0.014    # s̄ (face width 2)
  theta_deg: 30.0       # smoothing threshold θ
  max_steps: 64
  skin_clearance: null  # full pipeline only; beyond the paper: e.g. 0.0008 lifts points under the skin
# The IoU of stage=length and stage=full (ems_lightning.metrics.iou: Zhu–Bridson particles on one shared
# grid, world units; the paper gives none of these sizes).
iou:
  grid_spacing: 0.004     # voxel size h
  kernel_radius: 0.01     # kernel support R
  particle_radius: 0.004  # particle radius r
plugins: []
