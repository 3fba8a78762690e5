defaults:
  - cpu
accelerator: gpu
devices: 1
deterministic: false
# bf16-mixed where the GPU supports bf16, else 16-mixed (effgrasp/precision.py).
precision: ${precision:gpu}
benchmark: true
