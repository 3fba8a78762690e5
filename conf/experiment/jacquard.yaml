# @package _global_
# The paper's Jacquard table: EffGraspNet, inputs D / RGB / RGB-D, object-wise fold 0 (3 runs).
# The paper trains Jacquard without augmentation (conf/data/jacquard.yaml already says augment: false).
#   effgrasp-train -m experiment=jacquard
#   python -m experiments.tables jacquard multirun/jacquard/<time>
defaults:
  - override /data: jacquard
  - override /model: effgrasp
  - override /representation: gaussian

task_name: jacquard

hydra:
  sweeper:
    params:
      data.modality: d,rgb,rgbd
      seed: 0
