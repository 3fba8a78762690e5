# EffGraspNet, the paper's network (≈4.67 M parameters at width 1.0 with 4 input channels).
_target_: effgrasp.models.effgrasp.EffGraspNet
in_channels: ${channels:${data.modality}}
width: 1.0
rfbm: true
mdafn: true
