_target_: effgrasp.module.GraspModule
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 0.001
scheduler: null
max_width_px: ${representation.max_width_px}
top_k: 5
min_distance: 10
threshold: 0.1
smooth_sigma: 2.0
jaw_ratio: 0.5
angle_threshold_deg: 30.0
iou_threshold: 0.25
beta: 1.0
# channels_last network and inputs (effgrasp/precision.py).
channels_last: true
# torch.compile the net in place: 1.27x faster training steps on a 2-core CPU, after a compile of 10 s (warm cache)
# to minutes (cold); see benchmarks/RESULTS.md.
compile: false
