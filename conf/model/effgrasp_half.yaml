# The same architecture at half the channels (1.17 M parameters): at 30 CPU-minutes of synthetic pretraining it
# measured best of the widths 0.25 / 0.5 / 1.0 (weights/README.md, "Width").
_target_: effgrasp.models.effgrasp.EffGraspNet
in_channels: ${channels:${data.modality}}
width: 0.5
rfbm: true
mdafn: true
