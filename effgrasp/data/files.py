"""Decoding of the files the grasping datasets are distributed as, with errors that name the file.

Every decoder raises :class:`effgrasp.data.DatasetError` (never returns ``None``) so that a damaged file is
reported by name.  Depth maps are float32 metres; holes (NaN, inf, or values <= 0) are filled by the
readers the ggcnn way (:func:`effgrasp.data.depth.inpaint_depth`).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import tifffile

from effgrasp.data import DatasetError

CORNELL_SHAPE = (480, 640)


def _imread(path: Path, flags: int, what: str) -> np.ndarray:
    """``cv2.imread`` that raises :class:`DatasetError` naming the file instead of returning None."""
    image = cv2.imread(str(path), flags)
    if image is None:
        problem = (
            "does not exist" if not Path(path).exists() else "cannot be decoded (unreadable or truncated)"
        )
        raise DatasetError(f"{path}: {what} {problem}")
    return image


def read_rgb(path: Path) -> np.ndarray:
    """Decode a colour PNG/JPEG to an ``(H, W, 3)`` uint8 array in RGB order."""
    return cv2.cvtColor(_imread(path, cv2.IMREAD_COLOR, "RGB image"), cv2.COLOR_BGR2RGB)


def read_mask(path: Path) -> np.ndarray:
    """Decode an object mask PNG to an ``(H, W)`` uint8 array, 1 on the object and 0 elsewhere."""
    return (_imread(path, cv2.IMREAD_GRAYSCALE, "mask image") > 127).astype(np.uint8)


def read_depth_tiff(path: Path) -> np.ndarray:
    """Decode a single-channel depth TIFF to an ``(H, W)`` float32 array (metres, as stored)."""
    if not Path(path).exists():
        raise DatasetError(f"{path}: depth image does not exist")
    try:
        depth = tifffile.imread(str(path))
    except Exception as error:  # tifffile raises several types for damaged files
        raise DatasetError(f"{path}: depth image cannot be decoded ({error})") from error
    depth = np.asarray(depth)
    if depth.ndim == 3 and depth.shape[-1] == 1:
        depth = depth[..., 0]
    if depth.ndim != 2:
        raise DatasetError(f"{path}: depth image has shape {depth.shape}, expected (H, W)")
    return depth.astype(np.float32, copy=False)


def read_pcd_depth(path: Path, shape: tuple[int, int] = CORNELL_SHAPE) -> np.ndarray:
    """Convert a Cornell point cloud (PCD ASCII) to an ``(H, W)`` float32 depth image in metres.

    The ggcnn way (``DepthImage.from_pcd``): every data line ``x y z rgb index`` puts the point's Euclidean
    distance from the camera, ``sqrt(x² + y² + z²)`` (the file is in millimetres, hence ``/ 1000``), at the
    flat pixel ``index`` of the ``shape`` image (row = index // W, column = index % W).  Header lines and
    lines that are not five numbers are skipped; pixels without a point stay 0 (holes, filled later by
    :func:`effgrasp.data.depth.inpaint_depth`).
    """
    if not Path(path).exists():
        raise DatasetError(f"{path}: point cloud does not exist")
    rows = []
    with open(path) as handle:
        for line in handle:
            fields = line.split()
            if len(fields) != 5:
                continue
            try:
                rows.append([float(v) for v in fields])
            except ValueError:
                continue
    depth = np.zeros(shape[0] * shape[1], dtype=np.float64)
    if rows:
        points = np.asarray(rows)
        index = points[:, 4].astype(np.int64)
        if index.min() < 0 or index.max() >= depth.size:
            raise DatasetError(f"{path}: point index outside the {shape[0]}x{shape[1]} image")
        depth[index] = np.sqrt((points[:, :3] ** 2).sum(axis=1)) / 1000.0
    return depth.reshape(shape).astype(np.float32)
