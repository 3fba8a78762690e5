# @package _global_
# The shipped Cornell fine-tune (weights/effgrasp_lite-rgbd-cornell.ckpt): the depth file given a colour input
# (init_input=adapt: its depth weights kept, the colour weights of the input layer start at zero), trained on
# object-wise Cornell in RGB-D for 25 CPU-minutes; the recipe that measured best over the five folds
# (docs/results/rgbd-vs-depth.md: 40/50 against 30-31/50 at the same budget, paired). The shipped file:
#   effgrasp-train experiment=cornell_finetune data.root=PATH data.fold=4 data.seed=9
# The five folds it was measured on (then python -m experiments.five_folds ... --report-only for the pairs):
#   effgrasp-train -m experiment=cornell_finetune data.root=PATH
defaults:
  - override /data: cornell
  - override /model: effgrasp_lite

task_name: cornell_finetune
init_from: ${paths.root_dir}/weights/effgrasp_lite-d.ckpt
init_input: adapt
data:
  split: object
  n_folds: 5
  modality: rgbd
  depth_norm: table
  output_size: 224
trainer:
  max_epochs: 10000  # a cap: max_time ends the run first
  max_time: "00:00:25:00"

hydra:
  sweeper:
    params:
      data.fold: 0,1,2,3,4
