# effgrasp-predict: grasps for your own RGB and/or depth image.
#   effgrasp-predict ckpt_path=FILE rgb=FILE depth=FILE out=DIR
defaults:
  - paths: default
  # the gripper the commands and the simulated trials are for (conf/gripper/)
  - gripper: default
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
# Replace the output files of an earlier prediction of the same image in `out` (folders: a JSON written under
# the same checkpoint and settings is kept and the frame not predicted again; one of other settings is replaced).
overwrite: false
# null: this hardware's default precision (effgrasp/precision.py), as training ran; or any Lightning name
# (32-true, bf16-mixed, 16-mixed; 32 is 32-true), or int8 with runtime=onnxruntime|openvino.
precision: null
# Camera intrinsics of the images (pixels): {fx: .., fy: .., cx: .., cy: ..}, [fx, fy, cx, cy] or a 3x3 K;
# with a depth image each grasp also gets position_m (camera frame, metres), yaw_deg, opening_m, jaw_m.
intrinsics: null
# Or a camera file (YAML / JSON with fx, fy, cx, cy or K, optionally under `camera:`; a scene.json works).
camera: null
# auto: with intrinsics and depth, resample the input so that objects appear at the checkpoint's training
# pixel scale (metres per pixel at the table); off: the plain centre crop. crop_size, when set, wins.
rescale: auto
# Radius (pixels) of the window whose median valid depth gives a grasp's depth.
depth_window: 3
# Folder / glob mode: images per forward pass, and whether to write the PNGs too (null: only for one image).
batch_size: 8
save_images: null
progress: true
device: cpu
# torch (eager, `device` and `precision` as set), onnxruntime or openvino (the net exported to ONNX when the
# detector is built, run on the CPU: fp32, or precision=int8 for static int8, effgrasp/runtime.py; openvino
# needs the effgrasp[int8] extra). ckpt_path may also be an int8 model written by effgrasp-export (.onnx/.xml).
runtime: torch
# precision=int8 with a .ckpt: quantised on load, calibrated on these frames (a folder or glob, paired like
# rgb/depth folders; read and placed as the frames predicted are: the depth_scale in force, a camera file's own
# included, and the camera) or, when null, on built-in synthetic scenes of table-top views.
calib: null
# precision=int8 with a .ckpt: keep the quantised model next to it (<stem>.<runtime>-int8.*) and reuse it.
cache_int8: false
