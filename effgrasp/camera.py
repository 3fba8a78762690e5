"""Camera geometry of the detector: pinhole intrinsics, back-projection, depth at a pixel, the scale-aware crop.

- `Intrinsics` and `parse_intrinsics` (a dict, an object with ``fx, fy, cx, cy``, a 3×3 K or
  ``(fx, fy, cx, cy)``), `load_camera_file` (YAML / JSON, optional ``depth_scale``);
- `back_project`: pixel ``(u, v)`` at depth ``z`` metres → camera-frame point (OpenCV: x right, y down,
  z forward), metres;
- `window_depth`: the median valid depth around a pixel; `plane_depth`: the depth of the table;
- `scale_aware_crop`: the crop side that shows objects at a checkpoint's training pixel scale;
- `metric_grasp`: a pixel `effgrasp.geometry.Grasp` with its metric fields (position, yaw, opening, jaw).

Pixel centres sit at integer coordinates (OpenCV's K); the formulas are in `effgrasp.detector`'s module doc.
Bad input raises `effgrasp.errors.InputError` with a one-line message.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from effgrasp.errors import InputError
from effgrasp.geometry import Grasp, wrap_angle

APPROACH = (0.0, 0.0, 1.0)  # camera-frame unit vector along which the gripper moves in (top-down grasps)
RESCALE_MODES = ("auto", "off")  # the detector's rescale: the scale-aware crop when it can be computed, or never


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels of the image they belong to (pixel centres at integer coordinates)."""

    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name of the matrix
        """The (3, 3) float64 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def parse_intrinsics(value: Any, what: str = "intrinsics") -> Intrinsics:
    """`Intrinsics` from a dict / object with ``fx, fy, cx, cy``, a dict with ``K`` or ``camera``, a 3×3 K,
    or a sequence ``(fx, fy, cx, cy)``.

    Raises `InputError`: a K that is not 3×3 (or not ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``), a missing
    key, a non-finite value, or a focal length ≤ 0.
    """
    if isinstance(value, Intrinsics):
        fx, fy, cx, cy = value.fx, value.fy, value.cx, value.cy
    elif isinstance(value, Mapping):
        if "camera" in value and isinstance(value["camera"], Mapping):
            return parse_intrinsics(value["camera"], what)
        if "K" in value or "k" in value:
            return parse_intrinsics(value.get("K", value.get("k")), what)
        missing = [key for key in ("fx", "fy", "cx", "cy") if key not in value]
        if missing:
            raise InputError(f"{what}: missing {', '.join(missing)}; give fx, fy, cx, cy (pixels) or a 3x3 K")
        fx, fy, cx, cy = (value[key] for key in ("fx", "fy", "cx", "cy"))
    elif all(hasattr(value, key) for key in ("fx", "fy", "cx", "cy")):
        fx, fy, cx, cy = (getattr(value, key) for key in ("fx", "fy", "cx", "cy"))
    else:
        try:
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise InputError(f"{what}: {value!r} is neither fx, fy, cx, cy nor a 3x3 K matrix") from err
        if array.shape == (4,):
            fx, fy, cx, cy = array.tolist()
        elif array.shape != (3, 3):
            raise InputError(f"{what}: K matrix has shape {array.shape}; expected 3x3 "
                             "[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
        else:
            if not np.allclose(array[2], [0.0, 0.0, 1.0]) or abs(array[1, 0]) > 1e-9:
                raise InputError(f"{what}: K's last row must be [0, 0, 1] and K[1][0] must be 0; got {array.tolist()}")
            fx, fy, cx, cy = array[0, 0], array[1, 1], array[0, 2], array[1, 2]
    try:
        fx, fy, cx, cy = (float(v) for v in (fx, fy, cx, cy))
    except (TypeError, ValueError) as err:
        raise InputError(f"{what}: fx, fy, cx, cy must be numbers; got {(fx, fy, cx, cy)!r}") from err
    if not all(math.isfinite(v) for v in (fx, fy, cx, cy)):
        raise InputError(f"{what}: fx, fy, cx, cy must be finite; got {(fx, fy, cx, cy)}")
    if fx <= 0 or fy <= 0:
        raise InputError(f"{what}: focal length must be positive (pixels); got fx={fx:g}, fy={fy:g}")
    return Intrinsics(fx, fy, cx, cy)


def load_camera_file(path: str | Path) -> tuple[Intrinsics, dict[str, Any]]:
    """Intrinsics (and the file's other keys) from a camera file, YAML or JSON.

    Format: ``fx, fy, cx, cy`` (pixels) at the top level, or ``K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``,
    or either under a ``camera:`` key (so a synthetic scene's ``scene.json`` works as it is); optional
    ``depth_scale`` (metres per stored depth unit). Returns ``(intrinsics, everything in the file)``.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: camera file not found")
    text = path.read_text()
    try:
        if path.suffix.lower() == ".json":
            record = json.loads(text)
        else:
            import yaml

            record = yaml.safe_load(text)
    except Exception as err:  # noqa: BLE001 - any parse error is a bad file
        raise InputError(f"{path}: camera file cannot be parsed ({type(err).__name__}: {err})") from err
    if not isinstance(record, Mapping):
        raise InputError(f"{path}: camera file must hold a mapping with fx, fy, cx, cy or K")
    return parse_intrinsics(record, str(path)), dict(record)


def back_project(u: float, v: float, z: float, intrinsics: Intrinsics) -> tuple[float, float, float]:
    """The camera-frame point (metres, OpenCV frame) of pixel ``(u, v)`` at depth ``z`` metres."""
    return ((u - intrinsics.cx) * z / intrinsics.fx, (v - intrinsics.cy) * z / intrinsics.fy, float(z))


def window_depth(depth: np.ndarray, u: float, v: float, radius: int = 3) -> float | None:
    """Median of the valid depths (finite, > 0) of ``depth`` in the ``(2 radius + 1)²`` window at ``(u, v)``.

    ``depth``: ``(H, W)`` metres with holes as 0 / NaN / inf; ``(u, v)``: pixels (column, row), anywhere:
    the window is clipped to the image. Returns None when the clipped window holds no valid depth, or when
    it lies wholly outside the image (a grasp in the padded border of a crop larger than the image).
    """
    if not (math.isfinite(u) and math.isfinite(v)):
        return None
    height, width = depth.shape
    col, row = int(round(u)), int(round(v))
    top, bottom = max(row - radius, 0), min(row + radius + 1, height)
    left, right = max(col - radius, 0), min(col + radius + 1, width)
    if top >= bottom or left >= right:  # the window lies wholly outside the image
        return None
    patch = depth[top:bottom, left:right]
    valid = patch[np.isfinite(patch) & (patch > 0)]
    return float(np.median(valid)) if valid.size else None


def plane_depth(depth: np.ndarray) -> float:
    """The depth of the object plane (the table) in metres: the median of the valid depths of the frame.

    Assumes a roughly top-down view in which the table covers most of the image.
    """
    return float(np.nanmedian(depth))


def scale_aware_crop(output_size: int, pixel_scale_m: float, intrinsics: Intrinsics, plane_z: float) -> float:
    """Side (input pixels) of the centre crop that shows objects at the training scale.

    The input image has ``plane_z / f`` metres per pixel at the plane (``f = sqrt(fx fy)``); the network saw
    ``pixel_scale_m`` metres per network pixel, so the crop spans ``output_size · pixel_scale_m`` metres:
    ``output_size · pixel_scale_m · f / plane_z`` pixels. A side larger than the image is padded by
    replicating the border (objects appear smaller in the net than in the image's pixels); a smaller one
    sees only the image's centre.
    """
    focal = math.sqrt(intrinsics.fx * intrinsics.fy)
    return output_size * pixel_scale_m * focal / plane_z


def metric_grasp(grasp: Grasp, depth: np.ndarray, intrinsics: Intrinsics, radius: int = 3) -> Grasp:
    """``grasp`` with its metric fields filled in from ``depth`` (``(H, W)`` metres, holes 0/NaN) and
    ``intrinsics`` (the formulas: `effgrasp.detector`'s module doc).

    When the depth window at the grasp centre holds no valid depth (all holes, or the centre outside the
    image) the grasp is returned as it is: its metric fields stay None, never a guessed depth.
    """
    z = window_depth(depth, grasp.cx, grasp.cy, radius)
    if z is None:
        return grasp
    position = back_project(grasp.cx, grasp.cy, z, intrinsics)
    c, s = math.cos(grasp.angle), math.sin(grasp.angle)
    # Opening direction in the image (x right, y down) is (c, -s); the jaw direction (s, c).
    opening = grasp.length_px * z * math.hypot(c / intrinsics.fx, s / intrinsics.fy)
    jaw = grasp.jaw_px * z * math.hypot(s / intrinsics.fx, c / intrinsics.fy)
    return Grasp(grasp.cx, grasp.cy, grasp.angle, grasp.length_px, grasp.jaw_px, grasp.score,
                 position_m=position, yaw=wrap_angle(-grasp.angle), opening_m=opening, jaw_m=jaw,
                 approach=APPROACH)
