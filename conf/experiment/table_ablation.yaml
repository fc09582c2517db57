# @package _global_
# The paper's table "Quantitative comparisons for the ablation study": IoU and FDO of the whole pipeline.
#   python -m ems_lightning evaluate -m experiment=table_ablation ckpt.rootfinder=… ckpt.oripredictor=… ckpt.fiberender=…
# One run per row (conf/row/<row>.yaml names its pipeline) in a fixed folder, so that re-running an
# interrupted sweep only completes the rows without a metrics.json (resume=true). Aggregate with
#   python -m ems_lightning tables dir=${paths.log_dir}/tables/${tables_name}
hydra:
  mode: MULTIRUN
  sweep:
    dir: ${paths.log_dir}/tables/${tables_name}/ablation
    subdir: ${table_row}
  sweeper:
    params:
      row: ablation_baseline,ablation_rootfinder,ablation_fiberender,ablation_full,ablation_rootfinder_dbscan,ablation_full_dbscan
