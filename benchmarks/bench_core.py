"""Speed of the grasp core: polygon IoU (vs shapely, same run), Gaussian encoding, batched decoding.

Usage: ``.venv/bin/python benchmarks/bench_core.py [--threads 2] [--repeats 20]``.
Goals (issue 2): encode_gaussian <= 5 ms for a 300x300 map with 100 grasps; decode <= 0.5 ms per image
for a batch of 8 at 300x300.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Callable

import numpy as np
import shapely
import torch

from effgrasp.geometry import grasps_to_polygons, pairwise_polygon_iou, polygon_iou
from effgrasp.representation import decode, encode_gaussian, encode_rectangle


def _best_ms(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``fn`` in milliseconds after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1000.0)
    return float(np.median(times))


def _random_grasps(rng: np.random.Generator, n: int, size: int = 300) -> torch.Tensor:
    """Cornell-like grasps at 300x300: opening 20..100 px, jaw half the opening, any angle."""
    length = rng.uniform(20, 100, n)
    g = np.column_stack(
        [rng.uniform(0, size, (n, 2)), rng.uniform(-math.pi / 2, math.pi / 2, n), length, length / 2]
    )
    return torch.from_numpy(g)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    rows: list[tuple[str, str, str]] = []

    # polygon IoU: 20,000 overlapping rectangle pairs
    n_pairs = 20_000
    grasps_a = _random_grasps(rng, n_pairs)
    grasps_b = _random_grasps(rng, n_pairs)
    grasps_b[:, :2] = grasps_a[:, :2] + torch.from_numpy(
        rng.normal(0, 15, (n_pairs, 2))
    )  # mostly overlapping
    a, b = grasps_to_polygons(grasps_a), grasps_to_polygons(grasps_b)
    ours_ms = _best_ms(lambda: polygon_iou(a, b), max(3, args.repeats // 4))
    pa, pb = shapely.polygons(a.numpy()), shapely.polygons(b.numpy())

    def shapely_iou() -> np.ndarray:
        inter = shapely.area(shapely.intersection(pa, pb))
        return inter / (shapely.area(pa) + shapely.area(pb) - inter)

    shapely_ms = _best_ms(shapely_iou, max(3, args.repeats // 4))
    err = np.abs(polygon_iou(a, b).numpy() - shapely_iou()).max()
    ours_rate, shapely_rate = n_pairs / ours_ms * 1e3, n_pairs / shapely_ms * 1e3
    rows.append(
        (
            "polygon_iou pairs/s (20k pairs)",
            f"{ours_rate:,.0f}",
            f"shapely {shapely_rate:,.0f}; ratio {ours_rate / shapely_rate:.2f}x; max |err| {err:.1e}",
        )
    )
    gt = a[:30]
    pred = b[:5]
    metric_ms = _best_ms(lambda: pairwise_polygon_iou(pred, gt), args.repeats)
    rows.append(("pairwise_polygon_iou 5 x 30 (per image of the metric)", f"{metric_ms:.3f} ms", ""))

    # encoders: 300x300, 100 grasps
    polygons = grasps_to_polygons(_random_grasps(rng, 100)).float()
    enc_ms = _best_ms(lambda: encode_gaussian(polygons, (300, 300)), args.repeats)
    rows.append(
        (
            "encode_gaussian 300x300, 100 grasps",
            f"{enc_ms:.2f} ms",
            f"goal <= 5 ms: {'met' if enc_ms <= 5 else 'MISSED'}",
        )
    )
    rect_ms = _best_ms(lambda: encode_rectangle(polygons, (300, 300)), args.repeats)
    rows.append(("encode_rectangle 300x300, 100 grasps", f"{rect_ms:.2f} ms", ""))
    few = polygons[:10]
    few_ms = _best_ms(lambda: encode_gaussian(few, (300, 300)), args.repeats)
    rows.append(("encode_gaussian 300x300, 10 grasps", f"{few_ms:.2f} ms", ""))

    # decoder: batch of 8 maps at 300x300 (targets of 100 grasps, plus noise so there are many peaks)
    maps = [
        encode_gaussian(grasps_to_polygons(_random_grasps(rng, 100)).float(), (300, 300)) for _ in range(8)
    ]
    batch = {key: torch.stack([m[key] for m in maps])[:, None] for key in ("q", "cos", "sin", "width")}
    batch["q"] = batch["q"] + 0.05 * torch.rand_like(batch["q"])
    for smooth in (2.0, 0.0):
        dec_ms = _best_ms(lambda s=smooth: decode(batch, k=5, smooth_sigma=s), args.repeats) / 8
        goal = f"goal <= 0.5 ms: {'met' if dec_ms <= 0.5 else 'MISSED'}" if smooth else ""
        rows.append(
            (f"decode per image, batch 8, 300x300, k=5, smooth_sigma={smooth}", f"{dec_ms:.2f} ms", goal)
        )

    width = max(len(r[0]) for r in rows)
    load = os.getloadavg()[0]
    print(
        f"threads={torch.get_num_threads()}  torch {torch.__version__}  cores={os.cpu_count()}  load(1 min)={load:.1f}"
    )
    if load > (os.cpu_count() or 1):
        print("warning: the machine is busier than its core count; the figures include waiting for CPUs")
    print(f"{'what':<{width}}  {'figure':>14}  reference / note")
    for what, figure, note in rows:
        print(f"{what:<{width}}  {figure:>14}  {note}")


if __name__ == "__main__":
    main()
