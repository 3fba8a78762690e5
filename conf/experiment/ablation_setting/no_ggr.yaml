# @package _global_
# Ablation column "GGR off": GG-CNN's rectangle representation instead of the Gaussian one.
defaults:
  - override /representation: rectangle
