"""The background rule at decode time: a net's quality map zeroed on the surfaces that do not rest on the table
before its grasps are decoded, against the same net decoded as trained, image by image (issue 32, item 2).

    .venv/bin/python -m experiments.background_decode weights/effgrasp_lite-d.ckpt [more.ckpt ...] \\
        --cornell ../shared/data/cornell --jacquard ../shared/data/jacquard --out outputs/background_decode

The network's input is left as the checkpoint was trained on it (``data.depth_norm`` of its run); only the
peak search changes: ``q`` is set to 0 on `effgrasp.data.depth_norm.background_mask` of the eval crop's depth
(holes filled along the table first, `without_holes`; the plane of `table_plane`) — a wall or stack at the
image border rising more than ``BACKGROUND_HEIGHT`` above the table, with its outline — and the checkpoint's
decoder settings run on the result.  Where a net puts its top-1 grasp on the wall behind Cornell's table, this
asks whether its next peak, off the wall, is right.

Images: every one of each dataset as ``effgrasp-eval split=all`` reads it (`experiments.int8_accuracy.
eval_dataset`): Cornell, Jacquard with the perfect and with the stereo depth (the same 23 scenes, reported
apart).  Per image (the JSON's ``per_image``, in the order of ``paths``): ``plain`` and ``masked`` (top-1
correct, rectangle metric), ``top1_on_background`` (the plain top-1's centre pixel is in the mask),
``masked_top1_height_m`` (metres above the table plane at the masked top-1's centre: ≈ 0 on the bare table,
negative beyond its edge; None where no peak is left) and ``background`` (the mask's share of the crop).  The Markdown gives each column's counts with Wilson 95 %
intervals and the paired table masked − plain (Newcombe's interval, exact McNemar p; `effgrasp.compare`).
Writes ``<out>/background_decode.{json,md}``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import torch

from effgrasp.metrics import rate_with_interval
from experiments.int8_accuracy import eval_dataset, metric_settings
from experiments.real_figures import add_dataset_arguments, write_tables
from experiments.real_figures import datasets as real_datasets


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


def masked_maps(maps: dict[str, torch.Tensor], mask: np.ndarray) -> dict[str, torch.Tensor]:
    """``maps`` (each ``(1, 1, S, S)``) with ``q`` set to 0 where ``mask`` ``(S, S)`` is True."""
    keep = torch.from_numpy(~mask).to(maps["q"].dtype)[None, None]
    return {**maps, "q": maps["q"] * keep}


def per_image(net: torch.nn.Module, info: dict[str, Any], overrides: list[str], checkpoint: Path) -> dict[str, Any]:
    """The per-image record of one dataset (``overrides``: its ``effgrasp-eval`` overrides); see the module doc."""
    from effgrasp.decoding import decode, decode_settings
    from effgrasp.metrics import grasp_success

    settings, metric = decode_settings(info.get("module", {})), metric_settings(info)
    dataset, indices = eval_dataset(checkpoint, overrides)
    found: dict[str, list] = {"plain": [], "masked": [], "top1_on_background": [], "masked_top1_height_m": [],
                              "background": []}
    paths = []
    for index in indices:
        item, crop = dataset[index], dataset.eval_sample(index)
        if crop.depth is None:
            raise ValueError(f"{item['path']}: the background rule needs the depth; this dataset reads none")
        mask, height = background_of(crop.depth)
        with torch.no_grad():
            maps = {key: value.float() for key, value in net(item["image"][None]).items()}
        plain = decode(maps, k=1, **settings)[0]
        masked = decode(masked_maps(maps, mask), k=1, **settings)[0]
        plain_at, masked_at = centre_pixel(plain[0], mask.shape[0]), centre_pixel(masked[0], mask.shape[0])
        found["plain"].append(bool(grasp_success(plain, item["polygons"], **metric)[0]))
        found["masked"].append(bool(grasp_success(masked, item["polygons"], **metric)[0]))
        found["top1_on_background"].append(plain_at is not None and bool(mask[plain_at]))
        found["masked_top1_height_m"].append(None if masked_at is None else round(float(height[masked_at]), 3))
        found["background"].append(round(float(mask.mean()), 4))
        paths.append(str(item["path"]))
    return {"paths": paths, "per_image": found}


ON_TABLE_M = 0.015  # |height| within this of the plane: the bare table (effgrasp.data.depth_norm.BACKGROUND_RISE)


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
    """One row per checkpoint and dataset: both top-1 figures, the top-1 grasps on the background, the paired
    table and difference masked − plain."""
    from effgrasp.compare import format_difference, format_p

    lines = ["| checkpoint | images | plain | masked | plain top-1 on the background | both right | only masked | "
             "only plain | masked − plain | exact McNemar |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for checkpoint, columns in results.items():
        for name, record in columns.items():
            flags, pair = record["per_image"], record["paired"]
            n = len(record["paths"])
            lines.append(f"| {checkpoint} | {name} ({n}) | {rate_with_interval(sum(flags['plain']), n)} | "
                         f"{rate_with_interval(sum(flags['masked']), n)} | {sum(flags['top1_on_background'])} | "
                         f"{pair['both']} | {pair['only_a']} | {pair['only_b']} | {format_difference(pair)} | "
                         f"{format_p(pair['p_value'])} |")
    lines += ["", "Jacquard perfect and stereo are the same scenes (two depth files each): never pooled.", "",
              "Where the masked top-1 went on the images whose plain top-1 lay on the background (its centre's height "
              f"above the table plane; within {ON_TABLE_M * 100:g} cm: the table):", ""]
    for checkpoint, columns in results.items():
        for name, record in columns.items():
            counts = moved_to(record)
            if sum(counts.values()):
                lines.append(f"- {checkpoint}, {name}: " + ", ".join(f"{key} {value}" for key, value in counts.items()))
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", type=Path, nargs="+")
    add_dataset_arguments(parser)
    parser.add_argument("--out", type=Path, default=Path("outputs/background_decode"))
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    sets = real_datasets(args)
    if not sets:
        raise SystemExit("background_decode: give at least one of --cornell, --jacquard, --synthetic")
    results = {checkpoint.name: measure(checkpoint, sets) for checkpoint in args.checkpoints}
    record = {"checkpoints": [str(c) for c in args.checkpoints], "results": results}
    write_tables(args.out, "background_decode", record, markdown(results))
    return record


if __name__ == "__main__":
    main()
