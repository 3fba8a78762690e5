# effgrasp-export: ONNX with a dynamic batch axis, checked against eager before success.
#   effgrasp-export ckpt_path=FILE out=FILE.onnx
defaults:
  - paths: default
  - hydra: default
  - _self_

task_name: export
ckpt_path: ???
out: ???
opset: 17
atol: 1.0e-4
