# @package _global_
# The paper's network-size table: parameters and inference time of EffGraspNet and the baselines.
# Not a training run: experiments/model_size.py (a Hydra app on conf/train.yaml) builds each model,
# counts its parameters and times its forward pass on one RGB-D 300 x 300 input.
#   python -m experiments.model_size -m experiment=model_size [latency.device=cuda]
#   python -m experiments.tables model_size multirun/model_size/<time>
defaults:
  - override /data: cornell
  - override /representation: gaussian

task_name: model_size
data:
  modality: rgbd
latency:
  device: cpu
  batch_size: 1
  warmup: 5
  repeats: 20
  threads: null
  # null: this hardware's default precision (effgrasp/precision.py), as training and predict use; or 32-true, bf16-mixed, ...
  precision: null

hydra:
  sweeper:
    params:
      model: effgrasp,ggcnn2,grconvnet
