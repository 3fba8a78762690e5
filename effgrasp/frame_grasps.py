"""A frame's decoded grasps as `effgrasp.geometry.Grasp` records, what `effgrasp.detector.GraspDetector` returns:
the network's rows mapped to input pixels (`pixel_grasps`), the metric fields' missing depths logged
(`log_grasps_without_depth`), each grasp's gripper command planned from the depth map (`commanded_grasps`), and
which intrinsics argument is one camera per frame (`per_frame`)."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from effgrasp.camera import Intrinsics, back_project
from effgrasp.geometry import Grasp
from effgrasp.gripper import Gripper, plan_grasps

log = logging.getLogger("effgrasp.detector")


def commanded_grasps(grasps: Sequence[Grasp], depth: np.ndarray, camera: Intrinsics, gripper: Gripper) -> list[Grasp]:
    """``grasps`` (input pixels, best first) with their gripper commands planned on ``depth`` (``(H, W)``
    metres) by `effgrasp.gripper.plan_grasps`, in its order (the decoder's, or with ``gripper.reorder`` the
    first grasp whose fingers reach their depth first). A grasp without a command (no depth at its centre)
    keeps ``command`` None."""
    if not grasps:
        return list(grasps)
    rows = np.array([[g.cx, g.cy, g.angle, g.length_px, g.jaw_px, g.score] for g in grasps])
    order, commands = plan_grasps(rows, depth, camera.fx, camera.fy, gripper)
    out = []
    for i in order:
        command = commands[i]
        tip = None if command is None else back_project(command.cx, command.cy, command.tip_depth_m, camera)
        out.append(dataclasses.replace(grasps[i], command=command, tip_position_m=tip))
    return out


def log_grasps_without_depth(grasps: Sequence[Grasp], what: str, radius: int) -> None:
    """Log (warning) how many of a frame's ``grasps`` got no metric fields for want of a valid depth."""
    missing = sum(grasp.position_m is None for grasp in grasps)
    if missing:
        log.warning("%s: %d of %d grasps have no valid depth within %d px of their centre (holes, or outside "
                    "the image): position_m is None for them", what, missing, len(grasps), radius)


def per_frame(intrinsics: Any, count: int) -> bool:
    """True when ``intrinsics`` is a list / tuple of ``count`` cameras rather than one camera (a nested
    3×3 K list or ``(fx, fy, cx, cy)`` is one camera)."""
    if not isinstance(intrinsics, (list, tuple)) or len(intrinsics) != count:
        return False
    try:
        shape = np.asarray(intrinsics, dtype=np.float64).shape
    except (TypeError, ValueError):
        return True
    return shape not in ((3, 3), (4,))


def pixel_grasps(rows: torch.Tensor, matrix: np.ndarray) -> list[Grasp]:
    """``(k, 6)`` decoded rows in network pixels → `Grasp`s in input pixels (rows with score ≤ 0 dropped).

    ``matrix`` is the ``(3, 3)`` input → network map of the eval transform (isotropic scale and shift), so
    the angle is unchanged and lengths divide by the scale.
    """
    scale = float(matrix[0, 0])
    grasps = []
    for cx, cy, angle, length, jaw, score in rows.tolist():
        if score <= 0:
            continue
        grasps.append(Grasp(cx=float((cx - matrix[0, 2]) / scale), cy=float((cy - matrix[1, 2]) / scale),
                            angle=float(angle), length_px=length / scale, jaw_px=jaw / scale, score=score))
    return grasps
