# @package _global_
# The paper's settings table (ablation): image-wise Cornell, RGB-D, four columns x 3 seeds (12 runs).
# One swept key selects a whole column: the config group experiment/ablation_setting
# (all | no_ggr | no_rfbm | no_mdafn, see conf/experiment/ablation_setting/), appended with `+`
# because it is not in train.yaml's defaults list. One column alone:
#   effgrasp-train experiment=ablation +experiment/ablation_setting=no_rfbm
#   effgrasp-train -m experiment=ablation
#   python -m experiments.tables ablation multirun/ablation/<time>
defaults:
  - override /data: cornell
  - override /model: effgrasp

task_name: ablation
data:
  split: image
  modality: rgbd

hydra:
  sweeper:
    params:
      +experiment/ablation_setting: all,no_ggr,no_rfbm,no_mdafn
      seed: 0,1,2
