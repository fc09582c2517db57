# @package _global_
# The paper's table "Quantitative comparisons for the localization of fiber roots": DCD/NDE at three radii.
#   python -m ems_lightning evaluate -m experiment=table_roots ckpt.rootfinder=…
# One run per row (conf/row/<row>.yaml names its pipeline) in a fixed folder, so that re-running an
# interrupted sweep only completes the rows without a metrics.json (resume=true). Aggregate with
#   python -m ems_lightning tables dir=${paths.log_dir}/tables/${tables_name}
hydra:
  mode: MULTIRUN
  sweep:
    dir: ${paths.log_dir}/tables/${tables_name}/roots
    subdir: ${table_row}
  sweeper:
    params:
      row: roots_random,roots_rootfinder,roots_rootfinder_count
