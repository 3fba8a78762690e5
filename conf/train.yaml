# effgrasp-train: fit on train, select the checkpoint on val, test once with it.
#   effgrasp-train data=cornell data.root=PATH model=effgrasp trainer.max_epochs=N
defaults:
  - data: cornell
  - model: effgrasp
  - representation: gaussian
  - module: default
  - trainer: cpu
  - logger: csv
  - callbacks: default
  - paths: default
  - hydra: default
  - _self_
  - experiment: null
  - launcher: null

task_name: train
seed: 0
# null: start fresh; "last": resume from <run dir>/checkpoints/last.ckpt; or a path.
ckpt_path: null
# Run trainer.test with the val-selected checkpoint after fitting.
test: true
