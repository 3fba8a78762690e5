# @package _global_
# Chosen once on the command line: launcher=NAME (+launcher=NAME while conf/train.yaml has no
# `- launcher: null` default). Hydra picks the launcher before it composes the swept configs.
# Parallel jobs on this machine through hydra-joblib-launcher (one process per job).
#   effgrasp-train -m experiment=ablation launcher=joblib hydra.launcher.n_jobs=4
defaults:
  - override /hydra/launcher: joblib

hydra:
  launcher:
    n_jobs: 2
