# @package _global_
# Ablation column "RFBM off": no receptive field block in the bottleneck.
model:
  rfbm: false
