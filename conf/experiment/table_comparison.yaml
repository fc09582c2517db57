# @package _global_
# The paper's table "Quantitative comparisons with existing related methods": IoU and FDO of the whole pipeline.
#   python -m ems_lightning evaluate -m experiment=table_comparison ckpt.rootfinder=… ckpt.oripredictor=… ckpt.fiberender=…
# One run per row (conf/row/<row>.yaml names its pipeline) in a fixed folder, so that re-running an
# interrupted sweep only completes the rows without a metrics.json (resume=true). Aggregate with
#   python -m ems_lightning tables dir=${paths.log_dir}/tables/${tables_name}
hydra:
  mode: MULTIRUN
  sweep:
    dir: ${paths.log_dir}/tables/${tables_name}/comparison
    subdir: ${table_row}
  sweeper:
    params:
      row: comparison_rule_based,comparison_scalp_svr,comparison_ems,comparison_ems_dbscan
