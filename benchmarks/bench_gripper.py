"""Speed of the gripper command: `effgrasp.gripper.plan_grasps` on k = 10 candidates of a 640×480 frame,
against the plain reference (`benchmarks/reference_gripper.py`: one grasp, one opening, one pixel at a time)
timed in the same run (issue 40, item 6).

Usage: ``.venv/bin/python benchmarks/bench_gripper.py [--repeats 200]``; ``measure()`` returns the figures for
``benchmarks/run_all.py``. Goal: at most 2 ms per frame. The frame: a table 0.6 m from a 615 px camera with 12
random boxes (1-9 cm tall) and 3 % holes; the candidates: random centres, angles and openings (5-60 px), so
that many need their opening widened and some never clear. ``ratio``: the reference's median over the
package's (> 1: faster). Times are medians of wall-clock calls; ``spread`` the inter-quartile range.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
from bench_core import times_ms

from effgrasp.gripper import Gripper, metres_per_pixel, plan_grasps

GOAL_MS = 2.0
FX = 615.0


def frame(seed: int = 0, k: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """``(depth (480, 640) metres, grasps (k, 6))``: the benchmark's frame and candidates."""
    rng = np.random.default_rng(seed)
    cols, rows = np.meshgrid(np.arange(640.0), np.arange(480.0))
    depth = np.full((480, 640), 0.6)
    for _ in range(12):
        x, y = rng.uniform(-0.18, 0.18), rng.uniform(-0.13, 0.13)
        length, width, height, yaw = rng.uniform(0.02, 0.1), rng.uniform(0.01, 0.06), rng.uniform(0.01, 0.09), rng.uniform(-3, 3)
        px, py = (cols - 319.5) * 0.6 / FX - x, -(rows - 239.5) * 0.6 / FX - y
        along, across = px * math.cos(yaw) + py * math.sin(yaw), -px * math.sin(yaw) + py * math.cos(yaw)
        inside = (np.abs(along) <= length / 2) & (np.abs(across) <= width / 2)
        depth = np.where(inside, np.minimum(depth, 0.6 - height), depth)
    depth[rng.random(depth.shape) < 0.03] = 0.0
    grasps = np.column_stack([rng.uniform(80, 560, k), rng.uniform(60, 420, k), rng.uniform(-1.5, 1.5, k),
                              rng.uniform(5, 60, k), np.full(k, 10.0), np.linspace(0.9, 0.1, k)])
    return depth.astype(np.float32), grasps


def measure(repeats: int = 200) -> dict[str, dict]:
    """The planner's median time per frame against the reference's (see the module doc)."""
    from reference_gripper import reference_command

    depth, grasps = frame()
    gripper = Gripper()
    widest = max(metres_per_pixel(a, 0.6, FX, FX)[0] for a in grasps[:, 2])
    ours = times_ms(lambda: plan_grasps(grasps, depth, FX, FX, gripper), repeats)
    reference = times_ms(lambda: [reference_command(g, depth, FX, FX, gripper, widest) for g in grasps],
                          max(repeats // 20, 3))
    q1, q2, q3 = np.percentile(ours, [25, 50, 75])
    value, ref = float(q2), float(np.median(reference))
    return {"gripper command, 10 candidates": {
        "value": value, "unit": "ms", "spread": float(q3 - q1), "reference_value": ref, "ratio": ref / value,
        "runs": int(repeats), "goal": f"<= {GOAL_MS:.0f} ms", "met": value <= GOAL_MS,
        "note": "effgrasp.gripper.plan_grasps on a 640x480 frame of 12 boxes, 3 % holes; reference: one grasp, "
                "one opening, one pixel at a time (benchmarks/reference_gripper.py)"}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args()
    for name, figure in measure(args.repeats).items():
        print(f"{name}: {figure['value']:.3f} ms (IQR {figure['spread']:.3f}), reference {figure['reference_value']:.1f} "
              f"ms, {figure['ratio']:.0f}x; goal {figure['goal']}: {'met' if figure['met'] else 'not met'}")


if __name__ == "__main__":
    main()
