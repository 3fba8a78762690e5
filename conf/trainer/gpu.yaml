defaults:
  - cpu
accelerator: gpu
devices: 1
deterministic: false
benchmark: true
