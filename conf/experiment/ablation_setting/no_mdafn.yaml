# @package _global_
# Ablation column "MDAFN off": plain concatenation instead of the attention fusion.
model:
  mdafn: false
