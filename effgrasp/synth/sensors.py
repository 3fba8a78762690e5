"""Sensor models applied to a rendered scene: the noisy depth written as ``0_<id>_stereo_depth.tiff``
(:func:`sensor_depth`) and the camera's colour response (:func:`camera_rgb`: blur, white balance, exposure,
gamma, noise).

Depth sensors, drawn per scene (``sensor["kind"]``, :func:`effgrasp.synth.randomize.sensor_kind`):

- ``clean``: no model, the perfect depth itself (no noise, no hole);
- ``stereo``: ``z + N(0, σ0 + σ2 z²)`` (noise growing with distance, z the perfect z-distance in metres),
  rounded to steps of ``q2 z²`` (disparity quantisation), then missing pixels (written as 0, which the readers
  treat as holes and inpaint): every pixel within ``edge_dilate_px`` of a depth discontinuity (a jump above
  ``edge_jump_m + edge_rel · z`` to a 4-neighbour, :func:`depth_jumps`) with probability ``edge_drop``, and
  ``holes`` random disks of radius 1..``hole_radius_px``;
- ``kinect``, a structured-light (Kinect v1) model after Nguyen, Izadi and Lovell, *Modeling Kinect Sensor
  Noise for Improved 3D Reconstruction and Tracking* (3DIMPVT 2012):
  shadows — the projector sits ``KINECT_BASELINE_M`` to one side of the camera (``projector_side`` = +1: image
  +x), and a pixel whose surface the projector cannot see because a nearer surface covers it in the
  projector's image reads 0 (:func:`projector_shadow`, on the side of each object away from the projector);
  axial noise ``σ_z = (1.2 mm + 1.9 mm · (z - 0.4 m)²) · kinect_noise_scale`` (the paper's fit for surfaces
  up to 60° off the ray); disparity quantisation to 1/8 pixel of a 580 px, 7.5 cm sensor
  (``Δz = z² / (8 · 580 · 0.075)``); flying pixels — a ``flying`` fraction of the pixels at a depth jump take a
  value mixed between the two surfaces; dropouts at edges and random holes as the stereo model.

Every kind's depth, ``clean`` included, is written as z (the default) or, with ``sensor["depth_as"] ==
"range"``, as the Euclidean range ``z · √(1 + ((u - cx)/fx)² + ((v - cy)/fy)²)`` (:func:`range_factor`;
Cornell's depth is the range of its point cloud).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from effgrasp.synth.arithmetic import power

KINECT_BASELINE_M = 0.075
KINECT_FOCAL_PX = 580.0
KINECT_SUBPIXEL = 8.0


def depth_jumps(z: np.ndarray, sensor: dict[str, Any]) -> np.ndarray:
    """``(H, W)`` bool: pixels next to a depth discontinuity (a jump above ``edge_jump_m + edge_rel · z`` to
    a 4-neighbour)."""
    jump = np.zeros(z.shape, dtype=bool)
    threshold = sensor["edge_jump_m"] + sensor["edge_rel"] * z
    dx = np.abs(np.diff(z, axis=1)) > np.minimum(threshold[:, 1:], threshold[:, :-1])
    dy = np.abs(np.diff(z, axis=0)) > np.minimum(threshold[1:], threshold[:-1])
    jump[:, 1:] |= dx
    jump[:, :-1] |= dx
    jump[1:] |= dy
    jump[:-1] |= dy
    return jump


def projector_shadow(z: np.ndarray, fx: float, side: int = 1, baseline_m: float = KINECT_BASELINE_M) -> np.ndarray:
    """``(H, W)`` bool: pixels the projector (``baseline_m`` to image +x for ``side`` = 1, -x for -1) cannot
    light.  A pixel at column u, depth z lands at projector column ``u - side · fx · b / z``; scanning each row
    away from the projector, a pixel is shadowed when a pixel nearer the projector already reached a projector
    column at or beyond its own (a nearer surface covers it)."""
    columns = np.arange(z.shape[1], dtype=np.float64)[None, :]
    projector = columns - side * fx * baseline_m / np.maximum(z.astype(np.float64), 1e-6)
    if side > 0:  # projector on the right: pixels to the right are nearer it; reach = running min from the right
        reach = np.minimum.accumulate(projector[:, ::-1], axis=1)[:, ::-1]
        covered = np.concatenate([reach[:, 1:], np.full((z.shape[0], 1), np.inf)], axis=1)
        return projector >= covered + 1e-9
    reach = np.maximum.accumulate(projector, axis=1)
    covered = np.concatenate([np.full((z.shape[0], 1), -np.inf), reach[:, :-1]], axis=1)
    return projector <= covered - 1e-9


def range_factor(shape: tuple[int, int], fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """``(H, W)`` float32 ``√(1 + ((u - cx)/fx)² + ((v - cy)/fy)²)``: Euclidean range / z of each pixel."""
    v, u = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64)
    return np.sqrt(1.0 + ((u - cx) / fx) ** 2 + ((v - cy) / fy) ** 2).astype(np.float32)


def kinect_noise(z: np.ndarray, sensor: dict[str, Any], rng: np.random.Generator) -> np.ndarray:
    """Axial noise, disparity quantisation and flying pixels of the structured-light model (module doc)."""
    sigma = (0.0012 + 0.0019 * (z - 0.4) ** 2) * np.float32(sensor.get("kinect_noise_scale", 1.0))
    noisy = z + rng.standard_normal(z.shape, dtype=np.float32) * sigma.astype(np.float32)
    step = np.maximum(z * z / np.float32(KINECT_SUBPIXEL * KINECT_FOCAL_PX * KINECT_BASELINE_M), np.float32(1e-6))
    noisy = np.round(noisy / step) * step
    jumps = depth_jumps(z, sensor) & (rng.random(z.shape) < sensor.get("flying", 0.5))
    if jumps.any():
        near = cv2.erode(z, np.ones((3, 3), np.uint8))
        far = cv2.dilate(z, np.ones((3, 3), np.uint8))
        mix = rng.random(z.shape, dtype=np.float32)
        noisy = np.where(jumps, near + mix * (far - near), noisy)
    return noisy.astype(np.float32)


def sensor_depth(depth: np.ndarray, sensor: dict[str, Any], rng: np.random.Generator,
                 intrinsics: tuple[float, float, float, float] | None = None) -> np.ndarray:
    """The noisy sensor depth of a perfect depth image (see the module doc).

    Args:
        depth: ``(H, W)`` float32 perfect z-distance (metres).
        sensor: the ``sensor`` values of :func:`effgrasp.synth.randomize.draw`.
        intrinsics: ``(fx, fy, cx, cy)`` pixels; needed by the ``kinect`` kind (shadows) and by
            ``depth_as = "range"``.
    Returns:
        ``(H, W)`` float32 metres; 0 where the sensor returns nothing (discontinuities, shadows, holes).
    """
    kind, depth_as = sensor.get("kind", "stereo"), sensor.get("depth_as", "z")
    if (kind == "kinect" or depth_as == "range") and intrinsics is None:
        raise ValueError(f"sensor kind {kind!r} / depth_as {depth_as!r} needs the camera intrinsics")
    z = depth.astype(np.float32)
    if kind == "clean":
        out = z.copy()
        return out * range_factor(z.shape, *intrinsics) if depth_as == "range" else out
    if kind == "kinect":
        noisy = kinect_noise(z, sensor, rng)
        shadow = projector_shadow(z, intrinsics[0], int(sensor.get("projector_side", 1)))
    else:
        noisy = z + rng.standard_normal(z.shape, dtype=np.float32) * (sensor["sigma0"] + sensor["sigma2"] * z * z)
        step = np.maximum(np.float32(sensor["quant_step2"]) * z * z, np.float32(1e-6))
        noisy = np.round(noisy / step) * step
        shadow = np.zeros(z.shape, dtype=bool)
    missing = _dropouts(z, sensor, rng) | shadow
    out = np.where(missing, 0.0, noisy).astype(np.float32)
    if depth_as == "range":
        out *= range_factor(z.shape, *intrinsics)
    return out


def _dropouts(z: np.ndarray, sensor: dict[str, Any], rng: np.random.Generator) -> np.ndarray:
    """Missing pixels at discontinuities (dilated, dropped with probability ``edge_drop``) and random holes."""
    jump = depth_jumps(z, sensor)
    radius = int(sensor["edge_dilate_px"])
    if radius > 0:
        jump = cv2.dilate(jump.astype(np.uint8), np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)) > 0
    missing = jump & (rng.random(z.shape) < sensor["edge_drop"])
    holes = np.zeros(z.shape, dtype=np.uint8)
    height, width = z.shape
    for _ in range(int(sensor["holes"])):
        centre = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        cv2.circle(holes, centre, max(1, int(round(rng.uniform(1.0, max(1.0, sensor["hole_radius_px"]))))), 1, -1)
    return missing | (holes > 0)


def camera_rgb(rgb: np.ndarray, values: dict[str, Any], rng: np.random.Generator) -> np.ndarray:
    """``(H, W, 3)`` uint8 rendered RGB → the camera's image: a Gaussian blur of σ ``blur_px`` pixels (defocus;
    none when 0 or absent), then per channel ``255 · clip(exposure · white_balance · x, 0, 1) ^ gamma`` (x the
    rendered level / 255: the exposure is one gain before the gamma, what it pushes beyond white clips; 1 when
    absent), then Gaussian noise of σ ``noise`` levels, rounded and clipped to uint8."""
    sigma = float(values.get("blur_px", 0.0))
    if sigma > 0.0:  # (8-bit Gaussian blur: OpenCV's bit-exact fixed-point kernel, the same on every host)
        rgb = cv2.GaussianBlur(rgb, (0, 0), sigma)
    levels = np.arange(256, dtype=np.float32) / 255.0
    gamma = float(np.float32(values["gamma"]))
    exposure = float(values.get("exposure", 1.0))
    # (the power from math, not numpy's: the same curve on every host, effgrasp.synth.arithmetic.power)
    table = np.stack([power(np.clip(levels * (gain * exposure), 0.0, 1.0), gamma) * 255.0
                      for gain in values["white_balance"]], axis=1)  # (256, 3) per-channel curve
    image = cv2.LUT(rgb, np.rint(table).astype(np.uint8)[:, None, :])
    noise = rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(values["noise"])
    return cv2.add(image, np.rint(noise).astype(np.int16), dtype=cv2.CV_8U)
