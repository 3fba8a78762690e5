# @package _global_
# The paper's Cornell table, object-wise column: EffGraspNet, inputs D / RGB / RGB-D x 5 folds (15 runs).
#   effgrasp-train -m experiment=cornell_ow
#   python -m experiments.tables cornell multirun/cornell_ow/<time> [multirun/cornell_ow/<time>]
defaults:
  - override /data: cornell
  - override /model: effgrasp
  - override /representation: gaussian

task_name: cornell_ow
data:
  split: object
  n_folds: 5

hydra:
  sweeper:
    params:
      data.modality: d,rgb,rgbd
      data.fold: 0,1,2,3,4
