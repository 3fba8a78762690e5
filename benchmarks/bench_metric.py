"""The rectangle metric and the decoder against the anchors' implementations, on the real Cornell samples.

- Rectangle metric: ours (`effgrasp.metrics.grasp_success`: exact polygon IoU, batched over predictions and
  ground truths) vs GG-CNN's ``utils/dataset_processing/grasp.py`` way: per prediction, loop over the
  ground-truth rectangles, skip on the angle, else ``skimage.draw.polygon`` both rectangles onto a shared
  canvas and count pixels (IoU = intersection / union). Per image, 5 predictions (perturbed ground-truth
  grasps), all ground-truth polygons of the image at 300². Also the raster error: max |IoU_raster − IoU_exact|
  over all pairs, and how many success decisions differ.
- Decode: ours (`effgrasp.decoding.decode`, batch 8, 300², k=5) vs GG-CNN's ``post_process_output``
  + ``detect_grasps`` (``scipy.ndimage.gaussian_filter`` sigma 2 on q, angle and width, then
  ``skimage.feature.peak_local_max``), per image, on noisy Gaussian target maps of the real samples.

One thread for both sides (scipy / skimage are single-threaded). Usage:
``.venv/bin/python benchmarks/bench_metric.py [--rounds 5]``
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

import numpy as np
import torch
from scipy.ndimage import gaussian_filter
from skimage.draw import polygon as draw_polygon
from skimage.feature import peak_local_max

from effgrasp.data.cornell import CornellDataset
from effgrasp.decoding import decode
from effgrasp.geometry import grasps_to_polygons, pairwise_polygon_iou, polygons_to_grasps
from effgrasp.metrics import grasp_success
from effgrasp.representation import GaussianEncoder

REPO = Path(__file__).resolve().parents[1]
DEFAULT_ROOT = Path(os.environ.get("EFFGRASP_DATA", REPO.parent / "shared" / "data")) / "cornell"
GOAL_METRIC_SPEEDUP = 50.0
GOAL_DECODE_SPEEDUP = 6.0


# --- the anchors' references -------------------------------------------------------------------------


def raster_iou(a: np.ndarray, b: np.ndarray) -> float:
    """GG-CNN's ``GraspRectangle.iou`` without its angle test: both (4, 2) (x, y) polygons drawn with
    ``skimage.draw.polygon`` on a canvas covering both, IoU from pixel counts."""
    rr1, cc1 = draw_polygon(a[:, 1], a[:, 0])
    rr2, cc2 = draw_polygon(b[:, 1], b[:, 0])
    if len(rr1) == 0 or len(rr2) == 0:
        return 0.0
    r_min, c_min = min(rr1.min(), rr2.min()), min(cc1.min(), cc2.min())  # shift: GG-CNN wraps negatives
    r_max, c_max = max(rr1.max(), rr2.max()) + 1 - r_min, max(cc1.max(), cc2.max()) + 1 - c_min
    canvas = np.zeros((r_max, c_max))
    canvas[rr1 - r_min, cc1 - c_min] += 1
    canvas[rr2 - r_min, cc2 - c_min] += 1
    union = np.sum(canvas > 0)
    return float(np.sum(canvas == 2) / union) if union else 0.0


def reference_success(pred: np.ndarray, gt: np.ndarray, angle_threshold: float = math.pi / 6,
                      iou_threshold: float = 0.25) -> np.ndarray:
    """GG-CNN's ``max_iou`` per prediction: loop over gt, angle shortcut, raster IoU; (k,) bool."""
    gt_angles = polygons_to_grasps(torch.from_numpy(gt)).numpy()[:, 2]
    pred_polygons = grasps_to_polygons(torch.from_numpy(pred[:, :5])).numpy()
    out = np.zeros(len(pred), bool)
    for i, (row, poly) in enumerate(zip(pred, pred_polygons, strict=True)):
        best = 0.0
        for gt_poly, gt_angle in zip(gt, gt_angles, strict=True):
            diff = abs((row[2] - gt_angle + math.pi / 2) % math.pi - math.pi / 2)
            if diff > angle_threshold:
                continue
            best = max(best, raster_iou(poly, gt_poly))
        out[i] = best > iou_threshold
    return out


def reference_decode(q: np.ndarray, cos: np.ndarray, sin: np.ndarray, width: np.ndarray, k: int = 5,
                     min_distance: int = 10, threshold: float = 0.1, max_width_px: float = 150.0) -> np.ndarray:
    """GG-CNN's ``post_process_output`` + ``detect_grasps`` for one (H, W) image: (k, 6) rows."""
    q = gaussian_filter(q, 2.0)
    angle = gaussian_filter(np.arctan2(sin, cos) / 2.0, 2.0)
    width = gaussian_filter(width * max_width_px, 1.0)
    peaks = peak_local_max(q, min_distance=min_distance, threshold_abs=threshold, num_peaks=k)
    rows = np.zeros((k, 6), np.float32)
    for n, (r, c) in enumerate(peaks):
        rows[n] = (c, r, angle[r, c], width[r, c], width[r, c] / 2, q[r, c])
    return rows


# --- inputs ------------------------------------------------------------------------------------------


def cornell_polygons(root: Path) -> list[torch.Tensor]:
    """Ground-truth polygons of every Cornell sample after the eval transform, (N_i, 4, 2) at 300²."""
    dataset = CornellDataset(root, modality="rgbd", augment=False, cache=None)
    return [dataset[i]["polygons"].to(torch.float64) for i in range(len(dataset))]


def perturbed_predictions(gt: torch.Tensor, rng: np.random.Generator, k: int = 5) -> torch.Tensor:
    """(k, 6) predictions near random ground-truth grasps (the regime where IoU must be computed)."""
    grasps = polygons_to_grasps(gt).numpy()
    picked = grasps[rng.integers(0, len(grasps), k)]
    rows = picked.copy()
    rows[:, :2] += rng.normal(0, 6, (k, 2))  # pixels
    rows[:, 2] += rng.normal(0, 0.3, k)  # radians
    rows[:, 3] *= rng.uniform(0.7, 1.3, k)
    rows[:, 4] = rows[:, 3] / 2
    return torch.from_numpy(np.column_stack([rows, np.ones(k)]))


def _rounds(fns: dict[str, callable], rounds: int) -> dict[str, list[float]]:
    """Seconds of each callable in ``rounds`` interleaved rounds (one warm-up call each first)."""
    for fn in fns.values():
        fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return times


def _figure(ours: list[float], reference: list[float], unit: str, goal: float, per: int, note: str) -> dict:
    """Schema row for a time figure (ms per item) with speed-up = reference / ours (median of rounds)."""
    ours_ms = np.asarray(ours) * 1e3 / per
    ref_ms = np.asarray(reference) * 1e3 / per
    ratio = float(np.median(ref_ms) / np.median(ours_ms))
    ratios = ref_ms / ours_ms
    return {"value": float(np.median(ours_ms)), "unit": unit, "spread": float(np.subtract(*np.percentile(ours_ms, [75, 25]))),
            "reference_value": float(np.median(ref_ms)),
            "reference_spread": float(np.subtract(*np.percentile(ref_ms, [75, 25]))),
            "ratio": ratio, "ratio_spread": [float(ratios.min()), float(ratios.max())], "runs": len(ours_ms),
            "goal": f">= {goal:g}x faster", "met": ratio >= goal, "note": note}


def measure(root: Path = DEFAULT_ROOT, rounds: int = 5) -> dict[str, dict]:
    """The figures of this benchmark in the run_all schema."""
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    gts = cornell_polygons(root)
    preds = [perturbed_predictions(gt, rng) for gt in gts]
    gts_np = [gt.numpy() for gt in gts]
    preds_np = [p.numpy() for p in preds]

    def ours_metric() -> list:
        return [grasp_success(p, g) for p, g in zip(preds, gts, strict=True)]

    def reference_metric() -> list:
        return [reference_success(p, g) for p, g in zip(preds_np, gts_np, strict=True)]

    times = _rounds({"ours": ours_metric, "reference": reference_metric}, rounds)
    # the raster error: every prediction x ground-truth pair, IoU by rasterising vs exact
    errors, disagree, decisions = [], 0, 0
    for p, g, p_np, g_np in zip(preds, gts, preds_np, gts_np, strict=True):
        exact = pairwise_polygon_iou(grasps_to_polygons(p[:, :5]), g).numpy()
        polys = grasps_to_polygons(torch.from_numpy(p_np[:, :5])).numpy()
        raster = np.array([[raster_iou(a, b) for b in g_np] for a in polys])
        errors.append(np.abs(raster - exact).max())
        disagree += int((grasp_success(p, g).numpy() != reference_success(p_np, g_np)).sum())
        decisions += len(p)
    n_gt = float(np.mean([len(g) for g in gts]))
    metric = _figure(times["ours"], times["reference"], "ms/image", GOAL_METRIC_SPEEDUP, len(gts),
                     f"{len(gts)} Cornell images, 5 predictions x {n_gt:.0f} gt polygons on average; raster "
                     f"max |IoU error| {max(errors):.3f}, {disagree}/{decisions} success decisions differ")
    raster_error = {"value": float(max(errors)), "unit": "IoU (max abs)", "spread": float(np.percentile(errors, 75)
                    - np.percentile(errors, 25)), "reference_value": 0.0, "ratio": None, "runs": len(errors),
                    "goal": "exact (0)", "met": None,
                    "note": "rasterising reference vs exact IoU over all pairs; ours is exact (polygon clipping)"}

    # decode: noisy Gaussian targets of the first 8 samples
    encoder = GaussianEncoder()
    maps = [encoder(g.float(), (300, 300)) for g in gts[:8]]
    batch = {key: torch.stack([m[key] for m in maps])[:, None].float() for key in ("q", "cos", "sin", "width")}
    noise = torch.Generator().manual_seed(0)
    batch["q"] = batch["q"] + 0.05 * torch.rand(batch["q"].shape, generator=noise)
    arrays = {key: value[:, 0].numpy() for key, value in batch.items()}

    def ours_decode() -> torch.Tensor:
        return decode(batch, k=5, min_distance=10, threshold=0.1, smooth_sigma=2.0)

    def reference_decode_batch() -> list:
        return [reference_decode(arrays["q"][i], arrays["cos"][i], arrays["sin"][i], arrays["width"][i])
                for i in range(len(maps))]

    times = _rounds({"ours": ours_decode, "reference": reference_decode_batch}, rounds * 4)
    ours_rows, ref_rows = ours_decode().numpy(), reference_decode_batch()
    same_top1 = np.mean([np.abs(o[0, :2] - r[0, :2]).max() <= 2 for o, r in zip(ours_rows, ref_rows, strict=True)])
    decode_fig = _figure(times["ours"], times["reference"], "ms/image", GOAL_DECODE_SPEEDUP, len(maps),
                         f"batch of {len(maps)} at 300², k=5, smooth sigma 2; top-1 peak within 2 px of the "
                         f"reference's in {same_top1:.0%} of images")
    return {"rectangle metric": metric, "rectangle metric raster error": raster_error, "decode": decode_fig}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=DEFAULT_ROOT)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    for name, row in measure(args.root, args.rounds).items():
        ratio = f"{row['ratio']:.1f}x" if row["ratio"] is not None else "-"
        print(f"{name:<32} {row['value']:10.4f} {row['unit']:<12} ref {row['reference_value']:10.4f}  {ratio:>7}  "
              f"goal {row['goal']}: {row['met']}  ({row['note']})")


if __name__ == "__main__":
    main()
