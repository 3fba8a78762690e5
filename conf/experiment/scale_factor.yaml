# @package _global_
# The paper's scale-factor figure: Gaussian T in {4, 8, 16, 32, 64} for both sigma modes
# (sigma = T pixels, or sigma = length / T and jaw / T), object-wise Cornell, RGB-D, 5 folds (50 runs).
#   effgrasp-train -m experiment=scale_factor
#   python -m experiments.tables scale_factor multirun/scale_factor/<time>
#   python -m experiments.plot_scale_factor multirun/scale_factor/<time> --out scale_factor.png
defaults:
  - override /data: cornell
  - override /model: effgrasp
  - override /representation: gaussian

task_name: scale_factor
data:
  split: object
  modality: rgbd

hydra:
  sweeper:
    params:
      representation.T: 4,8,16,32,64
      representation.sigma: pixels,relative
      data.fold: 0,1,2,3,4
