# effgrasp-predict: grasps for your own RGB and/or depth image.
#   effgrasp-predict ckpt_path=FILE rgb=FILE depth=FILE out=DIR
defaults:
  - paths: default
  - hydra: default
  - _self_

task_name: predict
ckpt_path: ???
rgb: null
depth: null
# Multiplies the stored depth values to give metres (0.001 for 16-bit PNG in millimetres).
depth_scale: 1.0
out: ${paths.output_dir}
k: 5
# Smallest q of a reported grasp (null: the value the checkpoint was evaluated with).
threshold: null
# Side of the centre square crop before resizing to the network input (null: the shorter side).
crop_size: null
# Images with more pixels than this are refused.
max_pixels: 50000000
# Replace the output files of an earlier prediction of the same image in `out`.
overwrite: false
# null: this hardware's default precision (effgrasp/precision.py), as training ran; or 32-true, bf16-mixed, 16-mixed.
precision: null
