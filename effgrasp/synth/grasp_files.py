"""Jacquard's ``x;y;theta;w;h`` grasp text: writing effgrasp grasps ``(M, 5)`` and reading them back
(theta convention in the package doc)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def jacquard_lines(grasps: np.ndarray) -> str:
    """Jacquard ``x;y;theta;w;h`` text of effgrasp grasps ``(M, 5)`` (theta = -degrees(angle), see module doc)."""
    lines = []
    for cx, cy, angle, length, jaw in np.asarray(grasps, dtype=np.float64).reshape(-1, 5):
        theta = -math.degrees(angle)
        lines.append(f"{cx:.4f};{cy:.4f};{theta:.4f};{length:.4f};{jaw:.4f}")
    return "".join(line + "\n" for line in lines)


def read_grasps(path: str | Path) -> np.ndarray:
    """Effgrasp grasps ``(M, 5)`` (cx, cy, angle, length, jaw) of a ``_grasps.txt`` file, read by the
    Jacquard label reader (:func:`effgrasp.data.labels.read_jacquard_grasps`; NaN lines dropped) with the
    reader's angle sign (``angle = THETA_SIGN · radians(theta)``, inverse of :func:`jacquard_lines`)."""
    from effgrasp.data.jacquard import THETA_SIGN
    from effgrasp.data.labels import read_jacquard_grasps

    rows, _ = read_jacquard_grasps(Path(path))
    rows[:, 2] = THETA_SIGN * np.radians(rows[:, 2])
    return rows


def grasps_from_jacquard_lines(text: str) -> np.ndarray:
    """:func:`read_grasps` of ``x;y;theta;w;h`` text (kept for callers holding the text; prefer
    :func:`read_grasps` on the file)."""
    import tempfile

    with tempfile.TemporaryDirectory() as directory:
        path = Path(directory) / "grasps.txt"
        path.write_text(text)
        return read_grasps(path)
