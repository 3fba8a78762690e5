# make demo / python -m effgrasp.demo: the quickstart on the built-in synthetic scenes.
# Generates (or reuses) train scenes of the training object families and test scenes of unseen objects,
# trains model=effgrasp_lite, evaluates the val-selected checkpoint on the unseen objects with the
# rectangle metric and simulated grasp trials, and writes metrics.json, results.md and PNGs.
defaults:
  - paths: default
  # the gripper the commands and the simulated trials are for (conf/gripper/)
  - gripper: default
  - hydra: default
  - _self_

task_name: demo
seed: 0
# Scenes are cached here and reused when their manifest.json records the same set (settings and generator).
data_dir: ${paths.root_dir}/data/synthetic
# true: replace the scenes of another set found in data_dir (never done without it; needed once after a
# generator change, e.g. scenes made before the manifest recorded the generator).
regenerate: false
scenes_train: 400
scenes_test: 100
res: 300
# Network input side (scenes are resized res -> output_size).
output_size: 160
model: effgrasp_lite
epochs: 20
batch_size: 8
# A safety net on the training time only (Lightning's max_time, DD:HH:MM:SS): the demo stops after
# `epochs`, so its figures do not depend on how fast the host is that day (20 epochs take 9-12 min on
# a 2-core CPU; a tighter cap stopped a busy day's run at 15-18 epochs and 89-91 % top-1).
max_time: "00:00:30:00"
# How many test scenes get a PNG of input, maps and top grasp.
figures: 4
# Any further overrides of the train config.
train_overrides: []
# The figures results.md checks (fractions of the 100 test scenes), ones the demo meets on every host measured.
# Training rounds differently per CPU (torch's kernels) and per code change, so the same scenes and seed give
# other nets: test top-1 95-99 % in every fresh-clone run. Trial success is the grasp the detector executes with
# the command planned from the depth map (effgrasp/gripper.py): 93 % (93/100, 95 % CI 86.3-96.6) on a 2-core
# AVX2-only AMD EPYC, where the rectangle executed as it is got 61-62 % (docs/results/demo.md,
# docs/results/grasp-execution.md: the labelled grasps themselves succeed in 92 %).
goals:
  acc: 0.85
  sgt: 0.90
