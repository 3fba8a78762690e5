# @package _global_
# Chosen once on the command line: launcher=NAME (+launcher=NAME while conf/train.yaml has no
# `- launcher: null` default). Hydra picks the launcher before it composes the swept configs.
# Each job as a local submitit process (the same code path as SLURM, for checking a sweep before
# sending it to the cluster). Logs and pickles go to <sweep dir>/.submitit/.
#   effgrasp-train -m experiment=ablation launcher=submitit_local
defaults:
  - override /hydra/launcher: submitit_local

hydra:
  launcher:
    timeout_min: 240
    cpus_per_task: 2
    gpus_per_node: 0
    tasks_per_node: 1
    nodes: 1
