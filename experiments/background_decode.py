"""The background rule at decode time: a net's top-1 grasp taken as its best peak off the surfaces that do not
rest on the table, against its plain top-1, image by image (issue 32, item 2).

    .venv/bin/python -m experiments.background_decode weights/effgrasp_lite-d.ckpt [more.ckpt ...] \\
        --cornell ../shared/data/cornell --jacquard ../shared/data/jacquard --out outputs/background_decode

The network's input is left as the checkpoint was trained on it (``data.depth_norm`` of its run) and the maps
are decoded with the checkpoint's decoder settings, `CANDIDATES` peaks an image; the *masked* top-1 is the best
of those peaks whose centre is not on `effgrasp.data.depth_norm.background_mask` of the eval crop's depth (holes
filled along the table first, `without_holes`; the plane of `table_plane`): a wall or stack at the image border
rising more than ``BACKGROUND_HEIGHT`` above the table, with its outline.  Where a net puts its top-1 on the wall
behind Cornell's table, this asks whether its next peak, off the wall, is right.  (Zeroing ``q`` on the mask
before decoding does not ask that: the decoder's smoothing leaves the wall's response on the pixels next to
the mask, and the top-1 moves to the wall's foot.)

Images: every one of each dataset as ``effgrasp-eval split=all`` reads it (`experiments.int8_accuracy.
eval_dataset`; the readers' datasets, not ``data.shards``): Cornell, Jacquard with the perfect and with the
stereo depth (the same 23 scenes, reported apart).  The checkpoint must read depth (``data.modality`` d or rgbd).
Per image (the JSON's ``per_image``, in the order of ``paths``): ``plain`` and ``masked`` (top-1 correct,
rectangle metric); ``top1_on_background`` (the plain top-1's centre pixel is in the mask); ``masked_top1``
(``[cx, cy, score]``, network pixels; None where no peak is off the mask); ``masked_top1_height_m`` (metres
above the table plane at its centre: ≈ 0 on the bare table, negative beyond its edge);
``masked_top1_mask_distance_px`` (from its centre to the nearest mask pixel); ``background_px`` (the mask's
pixels); ``first_correct_rank`` (1-based rank of the first correct grasp among the `CANDIDATES` peaks, on the
mask or not; None when none is: the net has no right peak to fall back on); ``labels_on_background``
(labelled grasp centres inside the mask: 0 unless the mask swallowed the object, as where the table is not the
largest surface and the plane is fitted to the floor); ``label_height_m`` (the 95th percentile of the height
above the plane inside the labelled rectangles: how tall the object stands where it is grasped).  The Markdown
gives each column's counts with Wilson 95 % intervals and the paired table masked − plain (Newcombe's interval,
exact McNemar p; `effgrasp.compare`), then where the masked top-1 went on the images whose plain top-1 was on
the background.  Writes ``<out>/background_decode.{json,md}``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from effgrasp.data.depth_norm import BACKGROUND_RISE
from effgrasp.metrics import rate_with_interval
from experiments.int8_accuracy import eval_dataset, metric_settings
from experiments.real_figures import per_checkpoint_main

CANDIDATES = 20  # peaks decoded an image, best first, among which the masked top-1 is the first off the mask
ON_TABLE_M = BACKGROUND_RISE  # |height| within this of the plane: the bare table
LABEL_HEIGHT_PERCENTILE = 95


def background_of(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(mask, height)`` of an eval crop's depth ``(S, S)`` metres (holes filled along the table first):
    ``mask`` ``(S, S)`` bool, `background_mask`; ``height`` ``(S, S)`` float32, metres above the fitted table
    plane (negative beyond it).  All False / 0 for a crop that is all holes."""
    from effgrasp.data.depth_norm import background_mask, table_plane, without_holes

    filled = without_holes(depth)
    if filled is None:
        return np.zeros(depth.shape, bool), np.zeros(depth.shape, np.float32)
    surface = table_plane(filled)
    return background_mask(filled, surface), surface - filled


def centre_pixel(grasp: torch.Tensor, size: int) -> tuple[int, int] | None:
    """``(row, column)`` of a decoded row's centre in an ``S × S`` map; None for no grasp (score 0)."""
    if float(grasp[5]) <= 0:
        return None
    column, row = (min(max(int(v), 0), size - 1) for v in grasp[:2].tolist())
    return row, column


def first_off_mask(grasps: torch.Tensor, mask: np.ndarray) -> int | None:
    """The index of the first row of ``grasps`` ``(k, 6)`` (decoded, best first) with a grasp whose centre pixel
    is not in ``mask`` ``(S, S)``; None when there is none."""
    for index, grasp in enumerate(grasps):
        at = centre_pixel(grasp, mask.shape[0])
        if at is not None and not mask[at]:
            return index
    return None


def label_height(height: np.ndarray, polygons: np.ndarray) -> float | None:
    """The `LABEL_HEIGHT_PERCENTILE` th percentile of ``height`` ``(S, S)`` metres inside the labelled rectangles
    ``polygons`` ``(N, 4, 2)`` (x, y network pixels); None without a labelled pixel."""
    inside = np.zeros(height.shape, np.uint8)
    for polygon in np.asarray(polygons, np.float64):
        cv2.fillPoly(inside, [np.round(polygon).astype(np.int32)], 1)
    if not inside.any():
        return None
    return float(np.percentile(height[inside.astype(bool)], LABEL_HEIGHT_PERCENTILE))


def check_reads_depth(info: dict[str, Any], checkpoint: Path) -> None:
    """``ValueError`` naming ``checkpoint`` when its run reads no depth (the rule is computed from the depth)."""
    modality = str(info.get("data", {}).get("modality", "rgbd"))
    if "d" not in modality:
        raise ValueError(f"{checkpoint}: data.modality={modality!r} reads no depth; the background rule needs the "
                         "depth of each image (a checkpoint of modality d or rgbd)")


def per_image(net: torch.nn.Module, info: dict[str, Any], overrides: list[str],
              checkpoint: Path) -> dict[str, Any]:
    """The per-image record of one dataset (``overrides``: its ``effgrasp-eval`` overrides); see the module doc."""
    from effgrasp.decoding import decode, decode_settings
    from effgrasp.metrics import grasp_success

    settings, metric = decode_settings(info.get("module", {})), metric_settings(info)
    dataset, indices = eval_dataset(checkpoint, overrides)
    if not hasattr(dataset, "eval_sample"):
        raise ValueError(f"{checkpoint}: {type(dataset).__name__} keeps no eval crop's depth (data.shards); "
                         "give the dataset's folder (data.root) instead")
    keys = ("plain", "masked", "top1_on_background", "masked_top1", "masked_top1_height_m",
            "masked_top1_mask_distance_px", "first_correct_rank", "background_px", "labels_on_background",
            "label_height_m")
    found: dict[str, list] = {key: [] for key in keys}
    paths = []
    for index in indices:
        item, crop = dataset[index], dataset.eval_sample(index)
        mask, height = background_of(crop.depth)
        with torch.no_grad():
            maps = {key: value.float() for key, value in net(item["image"][None]).items()}
        grasps = decode(maps, k=CANDIDATES, **settings)[0]
        right = grasp_success(grasps, item["polygons"], **metric)  # (CANDIDATES,): each peak's decision
        index = first_off_mask(grasps, mask)
        size = mask.shape[0]
        plain_at = centre_pixel(grasps[0], size)
        masked_at = None if index is None else centre_pixel(grasps[index], size)
        distance = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5) if mask.any() else None
        centres = item["polygons"].reshape(-1, 4, 2).mean(dim=1).round().long().clamp(0, size - 1).numpy()
        found["plain"].append(bool(right[0]))
        found["masked"].append(index is not None and bool(right[index]))
        found["top1_on_background"].append(plain_at is not None and bool(mask[plain_at]))
        found["masked_top1"].append(
            None if masked_at is None else [round(v, 3) for v in grasps[index, [0, 1, 5]].tolist()])
        found["masked_top1_height_m"].append(None if masked_at is None else round(float(height[masked_at]), 4))
        found["masked_top1_mask_distance_px"].append(
            None if masked_at is None or distance is None else round(float(distance[masked_at]), 2))
        ranks = right.nonzero()
        found["first_correct_rank"].append(int(ranks[0, 0]) + 1 if ranks.numel() else None)
        found["background_px"].append(int(mask.sum()))
        found["labels_on_background"].append(int(mask[centres[:, 1], centres[:, 0]].sum()))
        level = label_height(height, item["polygons"].numpy())
        found["label_height_m"].append(None if level is None else round(level, 4))
        paths.append(str(item["path"]))
    return {"paths": paths, "per_image": found}


def moved_to(record: dict[str, Any]) -> dict[str, int]:
    """Where the masked top-1 lies on the images whose plain top-1 was on the background: ``raised`` (more than
    `ON_TABLE_M` above the table plane: an object, or a raised surface the mask keeps), ``table`` (within it),
    ``beyond`` (more than that below the plane: past the table's edge), ``none`` (no peak left)."""
    counts = {"raised": 0, "table": 0, "beyond": 0, "none": 0}
    flags = record["per_image"]
    for on_background, height in zip(flags["top1_on_background"], flags["masked_top1_height_m"], strict=True):
        if on_background:
            key = ("none" if height is None else "raised" if height > ON_TABLE_M else
                   "beyond" if height < -ON_TABLE_M else "table")
            counts[key] += 1
    return counts


def measure(checkpoint: Path, sets: dict[str, list[str]]) -> dict[str, Any]:
    """``{dataset: per-image record with its "paired" summary (masked − plain)}`` of one checkpoint."""
    from effgrasp.compare import paired_table, summarize
    from effgrasp.config import load_checkpoint

    net, info = load_checkpoint(checkpoint)
    check_reads_depth(info, checkpoint)
    results = {}
    for name, overrides in sets.items():
        record = per_image(net.eval(), info, overrides, checkpoint)
        flags = record["per_image"]
        record["paired"] = summarize(paired_table(flags["masked"], flags["plain"]))
        results[name] = record
        print(f"{checkpoint.name} {name}: plain {sum(flags['plain'])}, masked {sum(flags['masked'])} of "
              f"{len(flags['plain'])}; top-1 on the background {sum(flags['top1_on_background'])}", flush=True)
    return results


def markdown(results: dict[str, dict[str, Any]]) -> str:
    """One row per checkpoint and dataset: both top-1 figures, the plain top-1 grasps on the background, the
    images whose mask holds a labelled grasp centre, the paired table and difference masked − plain; then where
    the masked top-1 went on the images whose plain top-1 was on the background."""
    from effgrasp.compare import format_difference, format_p

    lines = ["| checkpoint | images | plain | masked | plain top-1 on the background | images with labels in the "
             "mask | both right | only masked | only plain | masked − plain | exact McNemar |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for checkpoint, columns in results.items():
        for name, record in columns.items():
            flags, pair = record["per_image"], record["paired"]
            n = len(record["paths"])
            swallowed = sum(count > 0 for count in flags["labels_on_background"])
            lines.append(f"| {checkpoint} | {name} ({n}) | {rate_with_interval(sum(flags['plain']), n)} | "
                         f"{rate_with_interval(sum(flags['masked']), n)} | {sum(flags['top1_on_background'])} | "
                         f"{swallowed} | {pair['both']} | {pair['only_a']} | {pair['only_b']} | "
                         f"{format_difference(pair)} | {format_p(pair['p_value'])} |")
    lines += ["", "Jacquard perfect and stereo are the same scenes (two depth files each): never pooled.", "",
              "Where the masked top-1 went on the images whose plain top-1 lay on the background (its centre's "
              f"height above the table plane; within {ON_TABLE_M * 100:g} cm: the table):", ""]
    for checkpoint, columns in results.items():
        for name, record in columns.items():
            counts = moved_to(record)
            if not sum(counts.values()):
                continue
            flags = record["per_image"]
            moved = [i for i, on in enumerate(flags["top1_on_background"]) if on and flags["masked_top1"][i]]
            detail = ""
            if moved:
                scores = [flags["masked_top1"][i][2] for i in moved]
                gaps = [flags["masked_top1_mask_distance_px"][i] for i in moved]
                detail = (f"; scores {min(scores):.2f}-{max(scores):.2f}, {min(gaps):g}-{max(gaps):g} px from the "
                          "mask")
            rescuable = sum(on and flags["first_correct_rank"][i] is not None
                            for i, on in enumerate(flags["top1_on_background"]))
            lines.append(f"- {checkpoint}, {name}: " + ", ".join(f"{k} {v}" for k, v in counts.items()) + detail
                         + f"; a correct grasp among the {CANDIDATES} peaks on {rescuable} of them")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """``{"checkpoints", "results": {checkpoint name: {dataset: per-image record}}}`` (module doc)."""
    return per_checkpoint_main(argv, "background_decode", __doc__.split("\n")[0], measure, markdown)


if __name__ == "__main__":
    main()
