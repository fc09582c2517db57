# @package _global_
# SLURM sweeps with Hydra's submitit launcher (pip install 'ems_lightning[slurm]'), one job per run:
#   python -m ems_lightning train -m module=fiberender,fiberender_nope,fiberender_norecurrent launcher=slurm \
#       hydra.launcher.partition=gpu trainer=gpu
# Multi-GPU / multi-node training inside a job: trainer=ddp trainer.devices=N trainer.num_nodes=M with
# hydra.launcher.tasks_per_node=N hydra.launcher.nodes=M (Lightning reads the SLURM environment).
defaults:
  - override /hydra/launcher: submitit_slurm

hydra:
  launcher:
    submitit_folder: ${hydra.sweep.dir}/.submitit/%j
    timeout_min: 240
    nodes: 1
    tasks_per_node: 1
    gpus_per_node: 1
    cpus_per_task: 8
    mem_gb: 32
    partition: null
    array_parallelism: 64
