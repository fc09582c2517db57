# Run directories are unique per process even within the same second (microseconds + pid).
run:
  dir: ${paths.log_dir}/${task_name}/runs/${now:%Y-%m-%d_%H-%M-%S-%f}_${ems_pid:}
sweep:
  dir: ${paths.log_dir}/${task_name}/multiruns/${now:%Y-%m-%d_%H-%M-%S-%f}_${ems_pid:}
  subdir: ${hydra.job.num}
job:
  chdir: false
