"""The raw sample a reader returns, the input normalisation of the network, and its training pixel scale.

Channel order of the network input (``modality``): ``"d"`` → ``[d]``, ``"rgb"`` → ``[r, g, b]``,
``"rgbd"`` → ``[d, r, g, b]`` (depth first). `data_pixel_scale`: metres per network-input pixel of a data
config's training images (what checkpoints record as ``pixel_scale_m`` for the detector's scale-aware crop).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from effgrasp.data.depth_norm import normalise_depth

CHANNEL_NAMES = {"d": ("d",), "rgb": ("r", "g", "b"), "rgbd": ("d", "r", "g", "b")}  # input channels, in order
MODALITY_CHANNELS = {modality: len(names) for modality, names in CHANNEL_NAMES.items()}  # their counts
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


def normalise_rgb(rgb: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``rgb / 255 - mean`` of an ``(S, S, 3)`` uint8 image, mean over all pixels and channels; ``(3, S, S)``.

    One converting copy into the CHW array, then in-place scale and shift (several times faster than
    ``cv2.dnn.blobFromImage`` at 300² here).  ``out``: a C-contiguous ``(3, S, S)`` float32 array to write
    into (default: a new one).
    """
    mean = float(np.mean(cv2.mean(rgb)[:3]))
    if out is None:
        out = np.empty((3, *rgb.shape[:2]), np.float32)
    out[...] = rgb.transpose(2, 0, 1)
    out *= np.float32(1.0 / 255.0)
    out -= np.float32(mean / 255.0)
    return out


def network_input(rgb: np.ndarray | None, depth: np.ndarray | None, modality: str,
                  depth_norm: str = "mean") -> np.ndarray:
    """The ``(C, S, S)`` float32 network input of a transformed sample (channel order in the module doc;
    the depth channel normalised by ``depth_norm``, :mod:`effgrasp.data.depth_norm`)."""
    reference = depth if "d" in modality else rgb
    out = np.empty((MODALITY_CHANNELS[modality], *reference.shape[:2]), np.float32)
    if "d" in modality:
        normalise_depth(depth, out=out[0], depth_norm=depth_norm)
    if "rgb" in modality:
        normalise_rgb(rgb, out=out[-3:])
    return out


def data_pixel_scale(data: Mapping[str, Any]) -> float | None:
    """Metres per network-input pixel at the object plane of a data config's training images, when known.

    Synthetic scenes (a ``scene.json`` under ``data.root/*/``): ``eye_z / fx`` (the camera looks straight
    down at the plane z = 0) times the eval resize factor ``crop / output_size`` (``crop`` the dataset's
    ``crop_size``, else the shorter image side). Cornell and Jacquard record no camera: None (the detector
    then never rescales; see docs/robot.md). Domain-randomised scenes (``scene.json`` with a
    ``randomization`` entry) span a range of scales on purpose: None too, as no single training scale exists.
    """
    root = data.get("root")
    if not root:
        return None
    scenes = sorted(Path(str(root)).glob("*/scene.json"))[:1]
    if not scenes:
        return None
    try:
        scene = json.loads(scenes[0].read_text())
        if scene.get("randomization"):
            return None
        camera = scene["camera"]
        metres_per_px = float(camera["eye"][2]) / float(camera["fx"])
        crop = (data.get("dataset") or {}).get("crop_size") or min(int(camera["width"]), int(camera["height"]))
        return metres_per_px * float(crop) / float(data.get("output_size", 300))
    except (OSError, KeyError, TypeError, ValueError, IndexError):
        return None
