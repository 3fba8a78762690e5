# The same architecture with fewer channels, sized for CPU demos.
_target_: effgrasp.models.effgrasp.EffGraspNet
in_channels: ${channels:${data.modality}}
width: 0.25
rfbm: true
mdafn: true
