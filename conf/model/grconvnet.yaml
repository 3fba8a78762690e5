# GR-ConvNet (Kumra et al. 2020), baseline.
_target_: effgrasp.models.baselines.GRConvNet
in_channels: ${channels:${data.modality}}
channel_size: 32
dropout: 0.0
