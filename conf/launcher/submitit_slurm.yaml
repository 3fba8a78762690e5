# @package _global_
# Chosen once on the command line: launcher=NAME (+launcher=NAME while conf/train.yaml has no
# `- launcher: null` default). Hydra picks the launcher before it composes the swept configs.
# One SLURM job per sweep point through hydra-submitit-launcher (a job array, array_parallelism at once).
#   effgrasp-train -m experiment=cornell_iw launcher=submitit_slurm hydra.launcher.partition=gpu trainer=gpu
# Multi-GPU with Lightning's DDP: one SLURM task per GPU, e.g.
#   ... trainer=ddp trainer.devices=4 hydra.launcher.gpus_per_node=4 hydra.launcher.tasks_per_node=4
# (Lightning reads the task layout from the SLURM environment; num_nodes=N with hydra.launcher.nodes=N.)
defaults:
  - override /hydra/launcher: submitit_slurm

hydra:
  launcher:
    timeout_min: 720
    cpus_per_task: 8
    gpus_per_node: 1
    tasks_per_node: 1
    nodes: 1
    mem_gb: 32
    partition: null
    account: null
    array_parallelism: 32
