"""The raw sample a reader returns, and the input normalisation of the network.

Channel order of the network input (``modality``): ``"d"`` → ``[d]``, ``"rgb"`` → ``[r, g, b]``,
``"rgbd"`` → ``[d, r, g, b]`` (depth first).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

MODALITY_CHANNELS = {"d": 1, "rgb": 3, "rgbd": 4}  # input channels of each modality (the one table)
SPLIT_KINDS = ("image", "object", "all")  # how a dataset is split into train / val / test (``data.split``)


@dataclass
class RawSample:
    """One dataset sample as decoded from its files, before any transform (source pixels).

    Attributes:
        rgb: ``(H, W, 3)`` uint8 RGB, or None when the modality does not use colour.
        depth: ``(H, W)`` float32 depth in metres (holes inpainted), or None when not used.
        mask: ``(H, W)`` uint8 object mask (1 = object), or None when the dataset has none.
        polygons: ``(N, 4, 2)`` float32 positive grasp rectangles (x, y) in source pixels.
        negatives: ``(M, 4, 2)`` float32 negative rectangles (Cornell ``cneg.txt``; empty elsewhere).
        object_id: the object the image shows (for object-wise splits).
        path: the sample's RGB file.
    """

    rgb: np.ndarray | None
    depth: np.ndarray | None
    mask: np.ndarray | None
    polygons: np.ndarray
    negatives: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 2), np.float32))
    object_id: str = ""
    path: Path = Path()


def normalise_depth(depth: np.ndarray) -> np.ndarray:
    """``clip(d - mean(d), -1, 1)`` of an ``(S, S)`` depth map in metres (GG-CNN's normalisation)."""
    depth = depth.astype(np.float32, copy=False)
    return np.clip(depth - depth.mean(), -1.0, 1.0)


def normalise_rgb(rgb: np.ndarray) -> np.ndarray:
    """``rgb / 255 - mean`` of an ``(S, S, 3)`` uint8 image, mean over all pixels and channels; ``(3, S, S)``.

    One ``cv2.dnn.blobFromImage`` call (subtract, scale and HWC → CHW in a single pass).
    """
    mean = float(np.mean(cv2.mean(rgb)[:3]))
    return cv2.dnn.blobFromImage(rgb, 1.0 / 255.0, mean=(mean, mean, mean))[0]


def network_input(rgb: np.ndarray | None, depth: np.ndarray | None, modality: str) -> np.ndarray:
    """The ``(C, S, S)`` float32 network input of a transformed sample (channel order in the module doc)."""
    channels = []
    if "d" in modality:
        channels.append(normalise_depth(depth)[None])
    if "rgb" in modality:
        channels.append(normalise_rgb(rgb))
    return np.concatenate(channels, axis=0)
