"""Parsers of the grasp label files (small text files, all parsed when a dataset is built).

- Cornell ``pcdXXXXcpos.txt`` / ``cneg.txt``: 4 lines ``x y`` per rectangle (source pixels); p0→p1 runs
  along the gripper opening.  A rectangle with any NaN vertex is dropped and counted.
- Jacquard ``<n>_<scene>_grasps.txt``: one line ``x;y;theta;w;h`` per grasp (pixels, theta in degrees,
  ``w`` the opening, ``h`` the jaw).

Any other unparsable line raises :class:`effgrasp.data.DatasetError` naming the file and the line.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from effgrasp.data import DatasetError


def _number(text: str, path: Path, line_number: int, line: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise DatasetError(f"{path}:{line_number}: cannot parse {line.strip()!r} as numbers") from None


def read_cornell_rectangles(path: Path) -> tuple[np.ndarray, int]:
    """Rectangles of a Cornell ``cpos``/``cneg`` file.

    Returns:
        ``(polygons (N, 4, 2) float32 in source pixels, number of rectangles dropped for a NaN vertex)``.
    Raises:
        DatasetError: a line that is not two numbers, or a vertex count that is not a multiple of 4.
    """
    vertices = []
    with open(path) as handle:
        for line_number, line in enumerate(handle, start=1):
            fields = line.split()
            if not fields:
                continue
            if len(fields) != 2:
                raise DatasetError(f"{path}:{line_number}: expected 'x y', got {line.strip()!r}")
            vertices.append([_number(f, path, line_number, line) for f in fields])
    if len(vertices) % 4:
        raise DatasetError(f"{path}: {len(vertices)} vertex lines, not a multiple of 4 (truncated rectangle)")
    polygons = np.asarray(vertices, dtype=np.float32).reshape(-1, 4, 2)
    finite = np.isfinite(polygons).all(axis=(1, 2))
    return polygons[finite], int((~finite).sum())


def read_jacquard_grasps(path: Path) -> tuple[np.ndarray, int]:
    """Grasps of a Jacquard ``_grasps.txt``.

    Returns:
        ``(grasps (N, 5) float64 rows (x, y, theta_deg, w, h), number of lines dropped for a NaN value)``.
    """
    rows = []
    dropped = 0
    with open(path) as handle:
        for line_number, line in enumerate(handle, start=1):
            if not line.strip():
                continue
            fields = line.strip().split(";")
            if len(fields) != 5:
                raise DatasetError(f"{path}:{line_number}: expected 'x;y;theta;w;h', got {line.strip()!r}")
            values = [_number(f, path, line_number, line) for f in fields]
            if any(math.isnan(v) for v in values):
                dropped += 1
            else:
                rows.append(values)
    return np.asarray(rows, dtype=np.float64).reshape(-1, 5), dropped
