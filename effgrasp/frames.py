"""One camera frame's arrays, checked and converted for the detector: RGB to ``(H, W, 3)`` uint8, depth times
``depth_scale`` to ``(H, W)`` float32 metres with holes as NaN.

- `as_rgb`: uint8 or uint16 RGB (grey replicated, alpha dropped), channel order as given;
- `check_depth_scale`: metres per stored depth unit, any finite real > 0;
- `as_depth`: refuses 8-bit, non-numeric, non-(H, W) depth, no valid pixel, or a median depth outside
  [`MIN_PLAUSIBLE_DEPTH_M`, `MAX_PLAUSIBLE_DEPTH_M`] (wrong units or scale).

Bad input raises `effgrasp.errors.InputError` with a one-line message naming ``what`` (a file or frame).
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from effgrasp.errors import InputError

# Median depth above / below this many metres after ``depth_scale`` means the units are wrong.
MAX_PLAUSIBLE_DEPTH_M = 20.0
MIN_PLAUSIBLE_DEPTH_M = 0.02


def as_rgb(rgb: Any, what: str = "rgb") -> np.ndarray:
    """An RGB array as ``(H, W, 3)`` uint8 (uint16 divided by 257; grey replicated; alpha dropped).

    Channel order is taken as given (RGB); for OpenCV's BGR arrays pass ``bgr[..., ::-1]``.
    """
    image = np.asarray(rgb)
    if image.dtype == np.uint16:
        image = (image / 257.0).round().astype(np.uint8)
    if image.dtype != np.uint8:
        raise InputError(f"{what}: RGB image of dtype {image.dtype}; expected 8- or 16-bit")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    elif image.ndim != 3 or image.shape[2] not in (3, 4):
        raise InputError(f"{what}: RGB image has shape {image.shape}; expected (H, W, 3)")
    return np.ascontiguousarray(image[..., :3])


def check_depth_scale(depth_scale: Any, what: str = "depth") -> float:
    """``depth_scale`` (metres per stored depth unit) as a float: any finite real number > 0, numpy scalars
    included; `InputError` naming ``what`` otherwise (booleans and strings too)."""
    real = isinstance(depth_scale, numbers.Real) and not isinstance(depth_scale, (bool, np.bool_))
    if not (real and math.isfinite(depth_scale) and depth_scale > 0):
        raise InputError(f"{what}: depth_scale={depth_scale!r}; expected a number > 0 (metres per stored unit)")
    return float(depth_scale)


def as_depth(depth: Any, depth_scale: float = 1.0, what: str = "depth") -> np.ndarray:
    """A depth array times ``depth_scale`` as ``(H, W)`` float32 metres, holes (0, NaN, inf) kept as NaN.

    Refuses (with `InputError`): 8-bit or non-numeric data, a non-(H, W) shape, no valid pixel, and a
    median depth outside [`MIN_PLAUSIBLE_DEPTH_M`, `MAX_PLAUSIBLE_DEPTH_M`] (wrong units or scale).
    """
    depth = np.asarray(depth)
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[..., 0]
    if depth.ndim != 2:
        raise InputError(f"{what}: depth has shape {depth.shape}; expected a single-channel (H, W) image")
    if depth.dtype == np.uint8:
        raise InputError(f"{what}: 8-bit depth cannot hold metric depth; give float metres or 16-bit millimetres "
                         "with depth_scale=0.001")
    if depth.dtype == np.bool_ or not (np.issubdtype(depth.dtype, np.floating)
                                       or np.issubdtype(depth.dtype, np.integer)):
        raise InputError(f"{what}: depth of dtype {depth.dtype}; expected float or 16-bit integers")
    depth_scale = check_depth_scale(depth_scale, what)
    metres = depth.astype(np.float32) * np.float32(depth_scale)
    valid = np.isfinite(metres) & (metres > 0)
    if not valid.any():
        raise InputError(f"{what}: depth has no valid pixel (all NaN or zero)")
    metres[~valid] = np.nan
    median = float(np.median(metres[valid]))
    if median > MAX_PLAUSIBLE_DEPTH_M:
        raise InputError(f"{what}: median depth {median:.1f} m after depth_scale={depth_scale:g} is implausible; "
                         "for depth in millimetres pass depth_scale=0.001")
    if median < MIN_PLAUSIBLE_DEPTH_M:
        raise InputError(f"{what}: median depth {median:.4f} m after depth_scale={depth_scale:g} is implausible; "
                         "depth stored in metres needs depth_scale=1 (0.001 is for millimetres)")
    return metres
