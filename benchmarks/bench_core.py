"""Speed of the grasp core: polygon IoU, Gaussian encoding, batched decoding and the metric update, each
against a reference implementation timed in the same run.

Usage: ``.venv/bin/python benchmarks/bench_core.py [--threads 2] [--repeats 40]``; ``measure()`` returns the
figures for ``benchmarks/run_all.py``.
Goals (issue 2): encode_gaussian <= 5 ms for a 300x300 map with 100 grasps; decode <= 0.5 ms per image
for a batch of 8 at 300x300; ``GraspSuccessRate.update`` well under 1 ms per image (k = 5, 30 gt).

References (same inputs, same run): shapely's vectorised intersection for the IoU and the metric; a
plain per-grasp numpy rasteriser (bounding-box window, dense formula) for the encoder; scipy.ndimage
(gaussian_filter + maximum_filter + sort) for the decoder. ``ratio`` is always the speed-up over the
reference (> 1: ours is faster). Times are wall-clock medians; ``spread`` is the interquartile range.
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
from scipy import ndimage

from effgrasp.decoding import decode
from effgrasp.geometry import grasps_to_polygons, polygon_iou, polygons_to_grasps
from effgrasp.metrics import GraspSuccessRate
from effgrasp.representation import encode_gaussian, encode_rectangle


def times_ms(fn: Callable[[], object], repeats: int) -> np.ndarray:
    """Wall times of ``fn`` in milliseconds, ``repeats`` calls after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1000.0)
    return np.asarray(times)


def _median_iqr(times: np.ndarray, scale: float = 1.0) -> tuple[float, float]:
    q1, q2, q3 = np.percentile(times * scale, [25, 50, 75])
    return float(q2), float(q3 - q1)


def _random_grasps(rng: np.random.Generator, n: int, size: int = 300) -> torch.Tensor:
    """Cornell-like grasps at 300x300: opening 20..100 px, jaw half the opening, any angle."""
    length = rng.uniform(20, 100, n)
    g = np.column_stack(
        [rng.uniform(0, size, (n, 2)), rng.uniform(-math.pi / 2, math.pi / 2, n), length, length / 2]
    )
    return torch.from_numpy(g)


def _reference_encode(polygons: np.ndarray, shape: tuple[int, int], T: float = 16.0) -> np.ndarray:
    """q map by the definition, one grasp at a time over its bounding box (numpy, float64)."""
    h, w = shape
    q = np.zeros(shape)
    for cx, cy, a, length, jaw in polygons_to_grasps(torch.from_numpy(polygons)).numpy():
        r = 0.5 * math.hypot(length, jaw) + 1
        y0, y1 = max(int(cy - r), 0), min(int(cy + r) + 1, h)
        x0, x1 = max(int(cx - r), 0), min(int(cx + r) + 1, w)
        if y0 >= y1 or x0 >= x1:
            continue
        ys, xs = np.mgrid[y0:y1, x0:x1]
        dx, dy = xs - cx, ys - cy
        u = dx * math.cos(a) - dy * math.sin(a)
        v = dx * math.sin(a) + dy * math.cos(a)
        inside = (np.abs(u) <= length / 2 + 1e-4) & (np.abs(v) <= jaw / 2 + 1e-4)  # the encoder's border rule
        g = np.where(inside, np.exp(-(u**2 + v**2) / (2 * T**2)), 0.0)
        np.maximum(q[y0:y1, x0:x1], g, out=q[y0:y1, x0:x1])
    return q


def _reference_decode(q: np.ndarray, k: int = 5, sigma: float = 2.0, radius: int = 10) -> list[np.ndarray]:
    """Peak positions per image with scipy.ndimage: blur, maximum filter, sort (float32 like the maps)."""
    out = []
    for image in q:
        s = ndimage.gaussian_filter(image, sigma, mode="mirror", truncate=4.0)
        peaks = (s == ndimage.maximum_filter(s, size=2 * radius + 1, mode="constant", cval=-np.inf)) & (
            s >= 0.1
        )
        ys, xs = np.nonzero(peaks)
        order = np.argsort(-s[ys, xs], kind="stable")[:k]
        out.append(np.stack([xs[order], ys[order]], 1))
    return out


def _reference_success(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Rectangle metric of one image with shapely (vectorised over the k x N pairs)."""
    pp = shapely.polygons(grasps_to_polygons(torch.from_numpy(pred[:, :5])).numpy())[:, None]
    gp = shapely.polygons(gt)[None, :]
    inter = shapely.area(shapely.intersection(pp, gp))
    iou = inter / (shapely.area(pp) + shapely.area(gp) - inter)
    d = gt[:, 1] - gt[:, 0]
    diff = np.abs(pred[:, 2, None] - np.arctan2(-d[:, 1], d[:, 0])[None]) % math.pi
    diff = np.minimum(diff, math.pi - diff)
    return ((iou > 0.25) & (diff < math.radians(30))).any(axis=1) & (pred[:, 5] > 0)


def _figure(
    value: float,
    unit: str,
    spread: float,
    goal: str,
    reference: str,
    reference_value: float | None,
    faster: bool,
) -> dict:
    ratio = None
    if reference_value is not None and value > 0:
        ratio = value / reference_value if faster else reference_value / value
    return {
        "value": value,
        "unit": unit,
        "reference_value": reference_value,
        "ratio": ratio,
        "goal": goal,
        "spread": spread,
        "reference": reference,
    }


def measure(repeats: int = 40) -> dict[str, dict]:
    """Time the grasp core at the current ``torch.get_num_threads()``; see the module docstring."""
    rng = np.random.default_rng(0)
    figures: dict[str, dict] = {}

    # polygon IoU: 20,000 mostly overlapping rectangle pairs
    n_pairs = 20_000
    grasps_a = _random_grasps(rng, n_pairs)
    grasps_b = _random_grasps(rng, n_pairs)
    grasps_b[:, :2] = grasps_a[:, :2] + torch.from_numpy(rng.normal(0, 15, (n_pairs, 2)))
    a, b = grasps_to_polygons(grasps_a), grasps_to_polygons(grasps_b)
    pa, pb = shapely.polygons(a.numpy()), shapely.polygons(b.numpy())

    def shapely_iou() -> np.ndarray:
        inter = shapely.area(shapely.intersection(pa, pb))
        return inter / (shapely.area(pa) + shapely.area(pb) - inter)

    err = float(np.abs(polygon_iou(a, b).numpy() - shapely_iou()).max())
    few = max(3, repeats // 4)
    ours, ours_iqr = _median_iqr(n_pairs / times_ms(lambda: polygon_iou(a, b), few) * 1e3)
    ref, _ = _median_iqr(n_pairs / times_ms(shapely_iou, few) * 1e3)
    figures["polygon_iou"] = _figure(
        ours, "pairs/s", ours_iqr, "faster than shapely", f"shapely (max |err| {err:.1e})", ref, True
    )

    # encoder: 300x300, 100 grasps
    polygons = grasps_to_polygons(_random_grasps(rng, 100)).float()
    err = float(
        np.abs(
            encode_gaussian(polygons, (300, 300))["q"].numpy()
            - _reference_encode(polygons.double().numpy(), (300, 300))
        ).max()
    )
    enc, enc_iqr = _median_iqr(times_ms(lambda: encode_gaussian(polygons, (300, 300)), repeats))
    ref, _ = _median_iqr(times_ms(lambda: _reference_encode(polygons.double().numpy(), (300, 300)), few))
    figures["encode_gaussian"] = _figure(
        enc,
        "ms",
        enc_iqr,
        "<= 5 ms (300x300, 100 grasps)",
        f"per-grasp numpy window (max |err| {err:.1e})",
        ref,
        False,
    )
    rect, rect_iqr = _median_iqr(times_ms(lambda: encode_rectangle(polygons, (300, 300)), repeats))
    figures["encode_rectangle"] = _figure(rect, "ms", rect_iqr, "", "none", None, False)

    # decoder: batch of 8 maps at 300x300 (targets of 100 grasps, plus noise so there are many peaks)
    maps = [
        encode_gaussian(grasps_to_polygons(_random_grasps(rng, 100)).float(), (300, 300)) for _ in range(8)
    ]
    batch = {key: torch.stack([m[key] for m in maps])[:, None] for key in ("q", "cos", "sin", "width")}
    gen = torch.Generator().manual_seed(0)
    batch["q"] = batch["q"] + 0.05 * torch.rand(batch["q"].shape, generator=gen)
    q_np = batch["q"][:, 0].numpy()
    same = all(
        np.array_equal(decode(batch, k=5)[i, :, :2].numpy().astype(int), r)
        for i, r in enumerate(_reference_decode(q_np))
    )
    dec, dec_iqr = _median_iqr(times_ms(lambda: decode(batch, k=5), repeats), 1 / 8)
    ref, _ = _median_iqr(times_ms(lambda: _reference_decode(q_np), few), 1 / 8)
    figures["decode"] = _figure(
        dec,
        "ms/image",
        dec_iqr,
        "<= 0.5 ms/image (batch 8, 300x300, k=5, smooth_sigma=2)",
        f"scipy.ndimage blur + maximum_filter (same peaks: {same})",
        ref,
        False,
    )
    raw, raw_iqr = _median_iqr(times_ms(lambda: decode(batch, k=5, smooth_sigma=0.0), repeats), 1 / 8)
    figures["decode_unsmoothed"] = _figure(raw, "ms/image", raw_iqr, "", "none", None, False)

    # metric: batch of 8 images, k = 5 predictions, 30 ground-truth polygons each
    gt = [grasps_to_polygons(_random_grasps(rng, 30)).float() for _ in range(8)]
    pred = torch.cat([_random_grasps(rng, 40), torch.rand(40, 1)], dim=1).reshape(8, 5, 6).float()
    pred[:, :, :2] = torch.stack([g.mean(dim=1)[:5] for g in gt]) + 3.0  # near a gt, so both outcomes occur
    metric = GraspSuccessRate()

    def metric_update() -> None:
        metric.update(pred, gt)

    upd, upd_iqr = _median_iqr(times_ms(metric_update, repeats), 1 / 8)
    pred_np, gt_np = pred.double().numpy(), [g.double().numpy() for g in gt]
    ref, _ = _median_iqr(
        times_ms(lambda: [_reference_success(p, g) for p, g in zip(pred_np, gt_np, strict=True)], repeats),
        1 / 8,
    )
    figures["metric_update"] = _figure(
        upd, "ms/image", upd_iqr, "well under 1 ms/image (k=5, 30 gt)", "shapely per image", ref, False
    )
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=40)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()[0]
    figures = measure(args.repeats)
    load = max(load_before, os.getloadavg()[0])
    print(
        f"threads={torch.get_num_threads()}  torch {torch.__version__}  cores={os.cpu_count()}  load(1 min)={load:.1f}"
    )
    if load > (os.cpu_count() or 1):
        print("warning: the machine is busier than its core count; the figures include waiting for CPUs")
    print(
        f"{'what':<20} {'value':>14} {'unit':<9} {'iqr':>10} {'reference':>14} {'speed-up':>9}  goal / reference"
    )
    for name, f in figures.items():
        ref = "" if f["reference_value"] is None else f"{f['reference_value']:,.3f}"
        ratio = "" if f["ratio"] is None else f"{f['ratio']:.2f}x"
        print(
            f"{name:<20} {f['value']:>14,.3f} {f['unit']:<9} {f['spread']:>10,.3f} {ref:>14} {ratio:>9}  "
            f"{f['goal']}{' | ' if f['goal'] else ''}{f['reference']}"
        )


if __name__ == "__main__":
    main()
