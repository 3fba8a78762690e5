"""A plain reference of `effgrasp.gripper.plan_command`: one grasp at a time, one opening at a time, pixel by
pixel along the closing line, written from the module doc's five steps without the batching (the first version
of the planner). `benchmarks/bench_gripper.py` times the package against it, `tests/test_gripper.py` checks that
both give the same commands."""

from __future__ import annotations

import math

import numpy as np

from effgrasp.camera import window_depth
from effgrasp.gripper import OPENING_STEP_M, Gripper, metres_per_pixel


def reference_profile(depth: np.ndarray, cx: float, cy: float, angle: float, count: int, band_m: float,
                      along: float, across: float) -> tuple[np.ndarray, np.ndarray]:
    """``(offsets, nearest)``: 2 count + 1 samples 1 px apart along ``(cos a, -sin a)``, the least valid depth
    over the band's pixels across it (``inf``: none)."""
    c, s = math.cos(angle), math.sin(angle)
    n_across = max(int(math.ceil(band_m / across - 1e-12)), 3)
    offsets, nearest = [], []
    for step in range(-count, count + 1):
        best = math.inf
        for j in range(n_across):
            w = (-band_m / 2 + band_m * j / (n_across - 1)) / across
            col, row = round(cx + step * c + w * s), round(cy - step * s + w * c)
            if 0 <= row < depth.shape[0] and 0 <= col < depth.shape[1]:
                value = float(depth[row, col])
                if math.isfinite(value) and value > 0:
                    best = min(best, value)
        offsets.append(step * along)
        nearest.append(best)
    return np.array(offsets), np.array(nearest)


def reference_command(grasp, depth: np.ndarray, fx: float, fy: float, gripper: Gripper, span_pixel_m: float
                      ) -> tuple[float, float, float, float, bool] | None:
    """``(cx, cy, opening, tip depth, reached)`` of one grasp; ``span_pixel_m``: the metres per pixel that sizes
    the profile's span (the package uses the largest of the frame's candidates)."""
    cx, cy, angle, length = (float(v) for v in grasp[:4])
    z = window_depth(depth, cx, cy, 3)
    if z is None:
        return None
    along, across = metres_per_pixel(angle, z, fx, fy)
    least = min(length * along * gripper.opening_scale + gripper.opening_margin, gripper.max_opening)
    half_span = gripper.max_opening / 2 + gripper.finger_thickness + span_pixel_m
    count = max(int(math.ceil(half_span / along - 1e-12)), 1)
    offsets, nearest = reference_profile(depth, cx, cy, angle, count, gripper.finger_width, along, across)
    finite = nearest[np.isfinite(nearest)]
    tip = min(z + gripper.finger_depth, (finite.max() if finite.size else z) - gripper.min_height)
    shift, opening = 0.0, least
    centre = count
    if gripper.recentre and nearest[centre] < tip - gripper.tolerance:
        left = right = centre
        while left > 0 and nearest[left - 1] < tip - gripper.tolerance:
            left -= 1
        while right < len(nearest) - 1 and nearest[right + 1] < tip - gripper.tolerance:
            right += 1
        run = (offsets[left] - along / 2, offsets[right] + along / 2)
        shift = (run[0] + run[1]) / 2
        opening = min(max(least, run[1] - run[0] + 2 * gripper.clearance), gripper.max_opening)
    deepest = None
    while True:
        t = gripper.finger_thickness
        mask = (((offsets >= shift - opening / 2 - t - 1e-9 * along) & (offsets <= shift - opening / 2 + 1e-9 * along))
                | ((offsets >= shift + opening / 2 - 1e-9 * along) & (offsets <= shift + opening / 2 + t + 1e-9 * along)))
        under = float(nearest[mask].min()) if mask.any() else math.inf
        if under >= tip - gripper.tolerance:
            reached, tip_depth = True, tip
            break
        if deepest is None or under > deepest[1]:
            deepest = (opening, under)
        if opening >= gripper.max_opening:
            opening, reached = deepest[0], False
            tip_depth = max(min(tip, deepest[1] - gripper.min_height), z)
            break
        opening = min(opening + OPENING_STEP_M, gripper.max_opening)
    c, s = math.cos(angle), math.sin(angle)
    return cx + shift / along * c, cy - shift / along * s, opening, tip_depth, reached
