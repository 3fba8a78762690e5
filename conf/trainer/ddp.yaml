# Multi-GPU / multi-node through Lightning's own DDP strategy (one process per device;
# under SLURM Lightning reads the task layout from the environment).
defaults:
  - cpu
accelerator: auto
devices: auto
num_nodes: 1
strategy: ddp
sync_batchnorm: true
deterministic: false
# GPUs when CUDA is available (bf16-mixed / 16-mixed), else the CPU rule (effgrasp/precision.py).
precision: ${precision:auto}
