# @package _global_
# The paper's table "Quantitative comparisons for the determination of fiber length": MLE (x1e-2). Needs ckpt.fiberender, ckpt.fiberender_nope and ckpt.fiberender_norecurrent.
#   python -m ems_lightning evaluate -m experiment=table_length ckpt.oripredictor=… ckpt.fiberender=… ckpt.fiberender_nope=… ckpt.fiberender_norecurrent=…
# One run per row (conf/row/<row>.yaml names its pipeline) in a fixed folder, so that re-running an
# interrupted sweep only completes the rows without a metrics.json (resume=true). Aggregate with
#   python -m ems_lightning tables dir=${paths.log_dir}/tables/${tables_name}
hydra:
  mode: MULTIRUN
  sweep:
    dir: ${paths.log_dir}/tables/${tables_name}/length
    subdir: ${table_row}
  sweeper:
    params:
      row: length_mean_length,length_mesh_cut,length_norecurrent,length_nope,length_full
