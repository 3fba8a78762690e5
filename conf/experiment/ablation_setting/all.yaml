# @package _global_
# Ablation column "all on": GGR + RFBM + MDAFN (the defaults of model=effgrasp, representation=gaussian).
