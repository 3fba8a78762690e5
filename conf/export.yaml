# effgrasp-export: ONNX with a dynamic batch axis, checked against eager before success.
#   effgrasp-export ckpt_path=FILE out=FILE.onnx
#   effgrasp-export ckpt_path=FILE out=FILE precision=int8 [runtime=onnxruntime|openvino] [calib=DIR|GLOB]
defaults:
  - paths: default
  - hydra: default
  - _self_

task_name: export
ckpt_path: ???
out: ???
opset: 17
atol: 1.0e-4
# fp32 (null) or int8 (static quantisation, written as FILE.onnx or FILE.xml + .bin with a FILE.json sidecar).
precision: null
# the runtime an int8 model is quantised for: onnxruntime or openvino.
runtime: onnxruntime
# int8 calibration frames (folder or glob, paired like effgrasp-predict's); null: built-in synthetic scenes.
calib: null
depth_scale: 1.0
crop_size: null
