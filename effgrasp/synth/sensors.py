"""Sensor models applied to a rendered scene: the noisy depth written as ``0_<id>_stereo_depth.tiff``
(:func:`sensor_depth`, the model in :mod:`effgrasp.synth.randomize`'s doc) and the camera's colour response
(:func:`camera_rgb`)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np


def sensor_depth(depth: np.ndarray, sensor: dict[str, Any], rng: np.random.Generator) -> np.ndarray:
    """The noisy sensor depth of a perfect depth image (see the module doc).

    Args:
        depth: ``(H, W)`` float32 perfect z-distance (metres).
        sensor: the ``sensor`` values of :func:`draw`.
    Returns:
        ``(H, W)`` float32 metres; 0 where the sensor returns nothing (discontinuities and holes).
    """
    z = depth.astype(np.float32)
    noisy = z + rng.standard_normal(z.shape, dtype=np.float32) * (sensor["sigma0"] + sensor["sigma2"] * z * z)
    step = np.maximum(np.float32(sensor["quant_step2"]) * z * z, np.float32(1e-6))
    noisy = np.round(noisy / step) * step
    jump = np.zeros(z.shape, dtype=bool)
    threshold = sensor["edge_jump_m"] + sensor["edge_rel"] * z
    dx = np.abs(np.diff(z, axis=1)) > np.minimum(threshold[:, 1:], threshold[:, :-1])
    dy = np.abs(np.diff(z, axis=0)) > np.minimum(threshold[1:], threshold[:-1])
    jump[:, 1:] |= dx
    jump[:, :-1] |= dx
    jump[1:] |= dy
    jump[:-1] |= dy
    radius = int(sensor["edge_dilate_px"])
    if radius > 0:
        jump = cv2.dilate(jump.astype(np.uint8), np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)) > 0
    missing = jump & (rng.random(z.shape) < sensor["edge_drop"])
    holes = np.zeros(z.shape, dtype=np.uint8)
    height, width = z.shape
    for _ in range(int(sensor["holes"])):
        centre = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        cv2.circle(holes, centre, max(1, int(round(rng.uniform(1.0, max(1.0, sensor["hole_radius_px"]))))), 1, -1)
    missing |= holes > 0
    return np.where(missing, 0.0, noisy).astype(np.float32)


def camera_rgb(rgb: np.ndarray, values: dict[str, Any], rng: np.random.Generator) -> np.ndarray:
    """``(H, W, 3)`` uint8 rendered RGB → the same with per-channel gain, gamma and Gaussian noise."""
    levels = np.arange(256, dtype=np.float32) / 255.0
    table = np.stack([np.clip(levels * gain, 0.0, 1.0) ** np.float32(values["gamma"]) * 255.0
                      for gain in values["white_balance"]], axis=1)  # (256, 3) per-channel curve
    image = cv2.LUT(rgb, np.rint(table).astype(np.uint8)[:, None, :])
    noise = rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(values["noise"])
    return cv2.add(image, np.rint(noise).astype(np.int16), dtype=cv2.CV_8U)
