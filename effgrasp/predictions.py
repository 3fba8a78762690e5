"""Per-image predictions of an evaluation: ``predictions.csv`` (one row per image) and ``predictions_topk.csv``.

What a row holds (`PREDICTION_COLUMNS`):

- ``index``: the item's index in the dataset the loader read (``batch["index"]``); ``path``, ``object_id``: the
  item's source RGB file and object (``batch["path"]``, ``batch["object_id"]``).
- ``cx, cy, angle, length, jaw, score``: the top-1 grasp in **source-image** pixels and radians (the
  conventions of `effgrasp.geometry`), mapped back from the network's output pixels with the inverse of the
  item's ``matrix`` (source → output, ``batch["matrix"]``; `source_grasps`). ``score`` is the decoder's
  smoothed q at the centre; a row of the decoder's padding (no peak above its threshold) has ``score`` 0.
- ``top1_correct``, ``topk_correct``: the rectangle metric's own decision (`effgrasp.metrics`, the function
  ``GraspSuccessRate`` sums), 1 or 0.
- ``best_iou``, ``angle_diff_deg``, ``gt_distance``: the top-1 grasp against its *reference* ground-truth
  rectangle: among the rectangles it matches (angle difference below the threshold and IoU above it), the
  one it overlaps most; when it matches none, the one it overlaps most of all (ties, e.g. no overlap at all:
  the nearest centre). ``best_iou`` is their exact IoU, ``angle_diff_deg`` their angle difference modulo
  180° (degrees, in [0, 90]), ``gt_distance`` the distance of the two centres in source pixels. Hence on every
  row ``top1_correct == (score > 0 and best_iou > iou_threshold and angle_diff_deg < angle_threshold_deg)``
  (`decision_from_columns`). An image without ground truth has ``best_iou`` 0 and the other two empty.
- ``n_gt``: the ground-truth rectangles the metric saw (in the output crop).
- With simulated trials (``effgrasp-eval sgt=true``, the demo), `TRIAL_COLUMNS` after those: ``trial_success``
  (1: the executed grasp lifted an object), ``trial_cause`` (``success`` or the first failure,
  `effgrasp.synth.trials.CAUSES`), ``trial_rank`` (which decoded grasp was executed, 1 = the top-1; 0: none),
  ``trial_rect_correct`` (the rectangle metric's decision on that grasp, 0 when none), ``trial_opening_m`` and
  ``trial_insertion_m`` (the pre-grasp opening, how far below the centre's surface the fingertips went; empty
  when nothing was run).

IoU and angle difference are measured where the metric measures them, in output pixels (a similarity
transform keeps both). ``predictions_topk.csv`` holds every decoded grasp, ``(index, path, rank, cx, cy,
angle, length, jaw, score, correct)`` in source pixels, ``rank`` 1 = the top-1.

Only the collated batch's keys are used (``index``, ``path``, ``object_id``, ``matrix``, ``polygons``), never a
reader's records, so that any dataset whose items carry them (the file readers, streaming shards) works.
Rows are gathered per batch as columns (`batch_columns`), joined and ordered by ``index`` (`join_columns`), so
that one and several processes write the same file.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from effgrasp.errors import DatasetError, InputError
from effgrasp.geometry import (
    angle_difference,
    grasps_to_polygons,
    polygon_iou,
    polygons_to_grasps,
    wrap_angle,
)
from effgrasp.metrics import grasp_success_padded

PREDICTIONS_FILE = "predictions.csv"
TOPK_FILE = "predictions_topk.csv"
PREDICTION_COLUMNS = ("index", "path", "object_id", "cx", "cy", "angle", "length", "jaw", "score", "top1_correct",
                      "topk_correct", "best_iou", "angle_diff_deg", "gt_distance", "n_gt")
TRIAL_COLUMNS = ("trial_success", "trial_cause", "trial_rank", "trial_rect_correct", "trial_opening_m",
                 "trial_insertion_m")
TOPK_COLUMNS = ("index", "path", "rank", "cx", "cy", "angle", "length", "jaw", "score", "correct")
GRASP_FIELDS = ("cx", "cy", "angle", "length", "jaw", "score")
# Written with a fixed number of decimals (source pixels to 1/100, radians to 1e-5), the score to 6 significant
# digits (its sign, which the decision needs, is kept however small); the decision columns best_iou and
# angle_diff_deg exactly (shortest round-trip repr), so that the decision they imply is the metric's on every row.
FORMATS = {"cx": ".2f", "cy": ".2f", "angle": ".5f", "length": ".2f", "jaw": ".2f", "score": ".6g",
           "gt_distance": ".2f", "trial_opening_m": ".4f", "trial_insertion_m": ".4f"}
INTEGER_COLUMNS = ("index", "top1_correct", "topk_correct", "n_gt", "rank", "correct", "trial_success", "trial_rank",
                   "trial_rect_correct")
TEXT_COLUMNS = ("path", "object_id", "trial_cause")


def source_grasps(grasps: torch.Tensor, matrix: torch.Tensor) -> torch.Tensor:
    """Grasps in output pixels → the same grasps in source pixels, through the inverse of ``matrix``.

    Args:
        grasps: ``(B, k, 5 or 6)`` rows ``(cx, cy, angle, length, jaw[, score])`` in output pixels / radians.
        matrix: ``(B, 3, 3)`` source → output affine matrices (``[x_out, y_out, 1]ᵀ = A [x, y, 1]ᵀ``).
    Returns:
        ``(B, k, 5 or 6)`` float64: the centre mapped by ``A⁻¹``; the opening direction ``e_u = (cos a, -sin a)``
        mapped by the linear part ``L⁻¹`` gives the source angle (wrapped to [-π/2, π/2)) and, by its norm, the
        source opening; the jaw direction ``e_v = (sin a, cos a)`` likewise gives the source jaw. Exact for a
        similarity transform, flips and rotations included (a rectangle maps to a rectangle); for a general
        affine map the parallelogram's sides along the mapped directions. The score column is kept.
    """
    rows = torch.as_tensor(grasps, dtype=torch.float64)
    inverse = torch.linalg.inv(torch.as_tensor(matrix, dtype=torch.float64))  # (B, 3, 3)
    linear, offset = inverse[:, None, :2, :2], inverse[:, None, :2, 2]  # (B, 1, 2, 2), (B, 1, 2)
    cx, cy, angle, length, jaw = rows[..., :5].unbind(-1)
    centre = (linear @ torch.stack([cx, cy], -1)[..., None])[..., 0] + offset
    cos, sin = torch.cos(angle), torch.sin(angle)
    opening = (linear @ torch.stack([cos, -sin], -1)[..., None])[..., 0]  # (B, k, 2)
    closing = (linear @ torch.stack([sin, cos], -1)[..., None])[..., 0]
    out = rows.clone()
    out[..., 0], out[..., 1] = centre[..., 0], centre[..., 1]
    out[..., 2] = wrap_angle(torch.atan2(-opening[..., 1], opening[..., 0]))
    out[..., 3] = length * opening.norm(dim=-1)
    out[..., 4] = jaw * closing.norm(dim=-1)
    return out


def pad_polygons(polygons: Sequence[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """A list of ``B`` polygon tensors ``(N_i, 4, 2)`` → ``(padded (B, max(N_i, 1), 4, 2) float64, valid (B, N))``."""
    parts = [torch.as_tensor(p, dtype=torch.float64).reshape(-1, 4, 2).cpu() for p in polygons]
    n_max = max([p.shape[0] for p in parts] + [1])
    padded = torch.zeros(len(parts), n_max, 4, 2, dtype=torch.float64)
    valid = torch.zeros(len(parts), n_max, dtype=torch.bool)
    for i, p in enumerate(parts):
        padded[i, : p.shape[0]] = p
        valid[i, : p.shape[0]] = True
    return padded, valid


def reference_match(top1: torch.Tensor, padded: torch.Tensor, valid: torch.Tensor, angle_threshold_deg: float,
                    iou_threshold: float) -> dict[str, torch.Tensor]:
    """The top-1 grasp of each image against its reference ground-truth rectangle (see the module docstring).

    Args:
        top1: ``(B, 6)`` float64 top-1 rows in output pixels.
        padded, valid: `pad_polygons` of the images' ground truth (output pixels).
    Returns:
        ``{"best_iou": (B,), "angle_diff_deg": (B,) (NaN without ground truth), "centre": (B, 2) the reference's
        centre in output pixels (NaN without ground truth)}``, float64.
    """
    b, n = valid.shape
    pred_poly = grasps_to_polygons(top1[:, :5])  # (B, 4, 2)
    truth = polygons_to_grasps(padded)  # (B, N, 5)
    angle = angle_difference(top1[:, 2, None], truth[..., 2])  # (B, N) radians
    # Pairs whose circumscribed circles do not meet have IoU 0: only the others are clipped (as the metric does).
    centre_p, centre_g = pred_poly.mean(dim=1), padded.mean(dim=2)  # (B, 2), (B, N, 2)
    radius_p = (pred_poly - centre_p[:, None]).norm(dim=-1).amax(dim=-1)
    radius_g = (padded - centre_g[:, :, None]).norm(dim=-1).amax(dim=-1)
    distance = (centre_g - centre_p[:, None]).norm(dim=-1)  # (B, N)
    near = valid & (distance < radius_p[:, None] + radius_g)
    iou = torch.zeros(b, n, dtype=torch.float64)
    bi, ni = near.nonzero(as_tuple=True)
    if bi.numel():
        iou[bi, ni] = polygon_iou(pred_poly[bi], padded[bi, ni]).to(torch.float64)
    matched = (angle < math.radians(angle_threshold_deg)) & (iou > iou_threshold) & (top1[:, 5:6] > 0) & valid
    # lexicographic choice: the matches if any (else every rectangle), of those the highest IoU, then the nearest
    pool = torch.where(matched.any(dim=1, keepdim=True), matched, valid)
    top_iou = torch.where(pool, iou, torch.full_like(iou, -1.0)).amax(dim=1, keepdim=True)
    tied = pool & (iou == top_iou)
    pick = torch.where(tied, distance, torch.full_like(distance, math.inf)).argmin(dim=1)  # (B,)
    rows = torch.arange(b)
    has_gt = valid.any(dim=1)
    nan = torch.full((b,), math.nan, dtype=torch.float64)
    return {
        "best_iou": torch.where(has_gt, iou[rows, pick], torch.zeros(b, dtype=torch.float64)),
        "angle_diff_deg": torch.where(has_gt, torch.rad2deg(angle[rows, pick]), nan),
        "centre": torch.where(has_gt[:, None], centre_g[rows, pick], torch.full((b, 2), math.nan, dtype=torch.float64)),
    }


def batch_columns(batch: Mapping[str, Any], grasps: torch.Tensor, angle_threshold_deg: float = 30.0,
                  iou_threshold: float = 0.25) -> dict[str, Any]:
    """One batch's prediction rows, as columns.

    Args:
        batch: a collated batch with ``index`` (B,), ``path`` and ``object_id`` (lists of B strings), ``matrix``
            (B, 3, 3) and ``polygons`` (list of B tensors (N_i, 4, 2), output pixels).
        grasps: ``(B, k, 6)`` decoded rows in output pixels (`effgrasp.decoding.decode`).
        angle_threshold_deg, iou_threshold: the metric's thresholds.
    Returns:
        ``{column: list (text) or (B,) array}`` for `PREDICTION_COLUMNS`, and ``"topk"``: ``(B, k, 6)`` float64
        grasps in source pixels, ``"topk_correct_each"``: ``(B, k)`` bool.
    """
    missing = [key for key in ("index", "path", "object_id", "matrix", "polygons") if key not in batch]
    if missing:
        raise DatasetError(f"per-image predictions need the batch keys {missing}: the dataset's items do not carry "
                          "them (path, object_id, matrix; see effgrasp.data.datamodule.collate_grasps)")
    pred = grasps.detach().to(device="cpu", dtype=torch.float64)
    padded, valid = pad_polygons(batch["polygons"])
    correct = grasp_success_padded(pred, padded, valid, angle_threshold_deg, iou_threshold)  # (B, k): the metric's
    reference = reference_match(pred[:, 0], padded, valid, angle_threshold_deg, iou_threshold)
    matrix = torch.as_tensor(batch["matrix"], dtype=torch.float64).cpu()
    source = source_grasps(pred, matrix)  # (B, k, 6)
    # centre distance in source pixels: the output-pixel distance divided by the transform's scale
    scale = torch.linalg.det(matrix[:, :2, :2]).abs().sqrt()
    gap = (reference["centre"] - pred[:, 0, :2]).norm(dim=-1) / scale
    columns: dict[str, Any] = {
        "index": torch.as_tensor(batch["index"]).cpu().numpy().astype(np.int64),
        "path": [str(p) for p in batch["path"]],
        "object_id": [str(o) for o in batch["object_id"]],
        "top1_correct": correct[:, 0].numpy().astype(np.int64) if pred.shape[1] else np.zeros(len(pred), np.int64),
        "topk_correct": correct.any(dim=1).numpy().astype(np.int64),
        "best_iou": reference["best_iou"].numpy(),
        "angle_diff_deg": reference["angle_diff_deg"].numpy(),
        "gt_distance": gap.numpy(),
        "n_gt": valid.sum(dim=1).numpy().astype(np.int64),
        "topk": source.numpy(),
        "topk_correct_each": correct.numpy(),
    }
    for position, name in enumerate(GRASP_FIELDS):
        columns[name] = source[:, 0, position].numpy()
    return columns


def join_columns(chunks: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Batches' columns (`batch_columns`, from one or several processes) joined and ordered by ``index``."""
    if not chunks:
        return {}
    joined: dict[str, Any] = {}
    for key in chunks[0]:
        parts = [chunk[key] for chunk in chunks]
        joined[key] = [v for part in parts for v in part] if isinstance(parts[0], list) else np.concatenate(parts)
    order = np.argsort(joined["index"], kind="stable")
    return {key: [value[i] for i in order] if isinstance(value, list) else value[order]
            for key, value in joined.items()}


def _text(name: str, value: Any) -> str:
    if name in TEXT_COLUMNS:
        return str(value)
    if value is None:
        return ""
    if name in INTEGER_COLUMNS:
        return str(int(value))
    value = float(value)
    if math.isnan(value):
        return ""
    return format(value, FORMATS[name]) if name in FORMATS else repr(value)


def write_predictions(folder: Path | str, columns: Mapping[str, Any]) -> list[Path]:
    """Write ``predictions.csv`` and ``predictions_topk.csv`` into ``folder`` from `join_columns`' result;
    returns the two paths (nothing is written for no rows)."""
    if not columns or not len(columns["index"]):
        return []
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / PREDICTIONS_FILE, folder / TOPK_FILE]
    n = len(columns["index"])
    names = PREDICTION_COLUMNS + (TRIAL_COLUMNS if "trial_success" in columns else ())
    with paths[0].open("w", newline="") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(names)
        for i in range(n):
            writer.writerow([_text(name, columns[name][i]) for name in names])
    topk, each = columns["topk"], columns["topk_correct_each"]
    with paths[1].open("w", newline="") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(TOPK_COLUMNS)
        for i in range(n):
            for rank in range(topk.shape[1]):
                values = dict(zip(GRASP_FIELDS, topk[i, rank], strict=True))
                writer.writerow([columns["index"][i], columns["path"][i], rank + 1,
                                 *(_text(name, values[name]) for name in GRASP_FIELDS), int(each[i, rank])])
    return paths


def _parse(name: str, text: str) -> Any:
    if name in TEXT_COLUMNS:
        return text
    if name in INTEGER_COLUMNS:
        return int(text)
    return float(text) if text != "" else math.nan


def predictions_file(path: Path | str) -> Path:
    """``path`` itself when it is a file, else ``<path>/predictions.csv``; `FileNotFoundError` naming both."""
    path = Path(path)
    found = path / PREDICTIONS_FILE if path.is_dir() else path
    if not found.is_file():
        raise FileNotFoundError(f"{path}: no {PREDICTIONS_FILE} (expected an eval run folder or the file itself)")
    return found


def read_predictions(path: Path | str) -> list[dict[str, Any]]:
    """The rows of a ``predictions.csv`` (or of the one in a run folder ``path``), typed: integers for the
    counts and decisions, floats (NaN for empty) for the rest, text for ``path``, ``object_id`` and
    ``trial_cause``; the `TRIAL_COLUMNS` too when the file has them (all of them, else `InputError`).

    Raises `InputError` naming the file when a column of `PREDICTION_COLUMNS` is missing."""
    found = predictions_file(path)
    with found.open(newline="") as handle:
        reader = csv.DictReader(handle)
        fields = reader.fieldnames or []
        missing = [c for c in PREDICTION_COLUMNS if c not in fields]
        if missing:
            raise InputError(f"{found}: not a predictions file (no column {', '.join(missing)})")
        names = PREDICTION_COLUMNS
        if any(c in fields for c in TRIAL_COLUMNS):
            absent = [c for c in TRIAL_COLUMNS if c not in fields]
            if absent:
                raise InputError(f"{found}: trial columns without {', '.join(absent)} (written by an older effgrasp?)")
            names = PREDICTION_COLUMNS + TRIAL_COLUMNS
        return [{name: _parse(name, row[name]) for name in names} for row in reader]


def decision_from_columns(row: Mapping[str, Any], angle_threshold_deg: float = 30.0,
                          iou_threshold: float = 0.25) -> bool:
    """The rectangle metric's decision as the row's own columns state it (equal to ``top1_correct``)."""
    angle = row["angle_diff_deg"]
    return bool(row["score"] > 0 and row["best_iou"] > iou_threshold and not math.isnan(angle)
                and angle < angle_threshold_deg)


def gather_from_ranks(local: list) -> list:
    """Every process's ``local`` list joined (rank order) under ``torch.distributed`` with several processes
    (``all_gather_object``, so every rank gets the whole list); ``local`` itself in one process."""
    import torch.distributed as dist

    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return list(local)
    gathered: list = [None] * dist.get_world_size()
    dist.all_gather_object(gathered, local)
    return [item for part in gathered for item in part]
