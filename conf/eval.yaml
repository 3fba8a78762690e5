# effgrasp-eval: evaluate a checkpoint on one split and write metrics.json and predictions.csv.
#   effgrasp-eval ckpt_path=FILE data=cornell data.root=PATH split=test|val|all [gallery=N]
defaults:
  - data: cornell
  - trainer: cpu
  # the gripper the commands and the simulated trials are for (conf/gripper/)
  - gripper: default
  # no logger unless asked for (logger=csv|tensorboard|wandb): the figures go to metrics.json
  - logger: null
  - paths: default
  - hydra: default
  - _self_

task_name: eval
seed: 0
ckpt_path: ???
# test | val: the parts of the run that made the checkpoint (its split settings are read from
# the checkpoint); all: every sample under data.root (a dataset the model never saw).
split: test
# Simulated grasp trials of the top-1 grasps (synthetic scenes with scene.json only).
sgt: false
# gallery.png beside predictions.csv: the N wrong top-1 grasps of highest score (0: none).
gallery: 0
