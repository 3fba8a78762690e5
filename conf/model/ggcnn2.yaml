# GG-CNN2 (Morrison et al. 2019), baseline.
_target_: effgrasp.models.baselines.GGCNN2
in_channels: ${channels:${data.modality}}
