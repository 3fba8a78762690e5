"""The figures Cao et al. report (``../shared/seed/000_117e1e704e5f8e6b.txt``), for the columns beside ours.

All accuracies are top-1 rectangle-metric accuracies in percent.
"""

from __future__ import annotations

# Table "Detection Accuracy (%) of Different Methods on Cornell Dataset", rows "Efficient Grasping-*":
# (split, modality) -> accuracy. The paper's inference time for all three is 6 ms.
CORNELL: dict[tuple[str, str], float] = {
    ("image", "d"): 98.9, ("image", "rgb"): 96.6, ("image", "rgbd"): 98.9,
    ("object", "d"): 95.5, ("object", "rgb"): 91.0, ("object", "rgbd"): 97.8,
}

# Table "Detection Accuracy (%) of Different Methods on Jacquard Dataset": modality -> accuracy.
JACQUARD: dict[str, float] = {"d": 95.6, "rgb": 91.6, "rgbd": 93.6}

# Table "The impact of different network Settings on detection performance" (image-wise Cornell, RGB-D).
# Its columns are check marks over +GGR / +RFBM / +MDAFN; read column by column they are
#   (no GGR) 97.8 | (no RFBM) 94.4 | (no MDAFN) 96.6 | (all) 98.9.
# Keys: (ggr, rfbm, mdafn) switched on.
ABLATION: dict[tuple[bool, bool, bool], float] = {
    (False, True, True): 97.8,
    (True, False, True): 94.4,
    (True, True, False): 96.6,
    (True, True, True): 98.9,
}

# Figure "The grasp detection accuracy when using different scale factors of Gaussian kernel": the text
# gives only the best point (T = 16, object-wise Cornell, 97.8 %); the other points exist only in the
# figure (whose image is not in the source) and the paper does not say how sigma relates to T.
SCALE_FACTOR_BEST: tuple[int, float] = (16, 97.8)
SCALE_FACTOR_VALUES: tuple[int, ...] = (4, 8, 16, 32, 64)

# Table "Network size comparison of different methods": model config name -> (parameters, time).
# GG-CNN's row in the paper is Morrison et al. (66 k, 3 ms); GR-ConvNet is not in that table: its
# 1.9 M parameters are from Kumra et al. (2020), who give no time on comparable hardware.
MODEL_SIZE: dict[str, tuple[str, str]] = {
    "effgrasp": ("4.67 M", "5 ms"),
    "ggcnn2": ("66 k", "3 ms"),
    "grconvnet": ("1.9 M (Kumra et al.)", "—"),
}
