"""Test-time flips: a net's maps averaged over mirrored copies of its input, against its plain maps, image by
image (issue 32: a decode-side lever for the pretrained file's zero-shot figures, measured, not shipped).

    .venv/bin/python -m experiments.flip_average weights/effgrasp_lite-d.ckpt [more.ckpt ...] \\
        --cornell ../shared/data/cornell --jacquard ../shared/data/jacquard --out outputs/flip_average

Each flip of the input image (``(C, S, S)``, the network's item as ``effgrasp-eval`` reads it) is undone on
the predicted maps (`unflip_maps`): the maps are flipped back, and a mirror in one axis turns a grasp at angle
θ into one at −θ, so ``sin 2θ`` changes sign and ``cos 2θ`` and the width do not; a flip in both axes (a half
turn) keeps θ.  The variants (`VARIANTS`): ``plain``; ``h`` (the image and its left-right mirror);
``hv`` (those and the up-down mirror and the half turn: four).  Their ``q``, ``cos``, ``sin`` and ``width`` are
averaged and decoded with the checkpoint's settings.  Per image (the JSON's ``per_image``, in the order of
``paths``): each variant's top-1 decision under the rectangle metric; the Markdown gives each column's counts
with Wilson 95 % intervals and each variant paired against ``plain`` (Newcombe's interval, exact McNemar p).
Writes ``<out>/flip_average.{json,md}``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from effgrasp.metrics import rate_with_interval
from experiments.int8_accuracy import eval_items, metric_settings
from experiments.real_figures import per_checkpoint_main

# variant -> the flips averaged (tensor dims of a (B, C, H, W) batch: 3 = left-right, 2 = up-down)
VARIANTS: dict[str, tuple[tuple[int, ...], ...]] = {"plain": ((),), "h": ((), (3,)), "hv": ((), (3,), (2,), (2, 3))}


def unflip_maps(maps: dict[str, torch.Tensor], dims: tuple[int, ...]) -> dict[str, torch.Tensor]:
    """The maps ``(B, 1, H, W)`` a net predicted for an input flipped along ``dims``, in the unflipped image's
    frame: flipped back, ``sin`` negated after a mirror in one axis (θ → −θ), unchanged after a half turn."""
    if not dims:
        return dict(maps)
    back = {key: torch.flip(value, dims) for key, value in maps.items()}
    if len(dims) == 1:
        back["sin"] = -back["sin"]
    return back


def averaged_maps(net: torch.nn.Module, image: torch.Tensor, flips: tuple[tuple[int, ...], ...]
                  ) -> dict[str, torch.Tensor]:
    """The mean over ``flips`` of the net's unflipped maps of ``image`` ``(1, C, S, S)``."""
    total: dict[str, torch.Tensor] = {}
    for dims in flips:
        with torch.no_grad():
            maps = net(torch.flip(image, dims) if dims else image)
        for key, value in unflip_maps({key: value.float() for key, value in maps.items()}, dims).items():
            total[key] = total[key] + value if key in total else value
    return {key: value / len(flips) for key, value in total.items()}


def measure(checkpoint: Path, sets: dict[str, list[str]]) -> dict[str, Any]:
    """``{dataset: {"paths", "per_image": {variant: [bool]}, "paired": {variant: summary against plain}}}``."""
    from effgrasp.compare import paired_table, summarize
    from effgrasp.config import load_checkpoint
    from effgrasp.decoding import decode, decode_settings
    from effgrasp.metrics import grasp_success

    net, info = load_checkpoint(checkpoint)
    net.eval()
    settings, metric = decode_settings(info.get("module", {})), metric_settings(info)
    results = {}
    for name, overrides in sets.items():
        items = eval_items(checkpoint, overrides)
        found: dict[str, list[bool]] = {variant: [] for variant in VARIANTS}
        for item in items:
            for variant, flips in VARIANTS.items():
                top1 = decode(averaged_maps(net, item["image"][None], flips), k=1, **settings)[0]
                found[variant].append(bool(grasp_success(top1, item["polygons"], **metric)[0]))
        paired = {variant: summarize(paired_table(found[variant], found["plain"])) for variant in VARIANTS
                  if variant != "plain"}
        results[name] = {"paths": [str(item["path"]) for item in items], "per_image": found, "paired": paired}
        print(f"{checkpoint.name} {name}: " + ", ".join(f"{v} {sum(f)}/{len(f)}" for v, f in found.items()), flush=True)
    return results


def markdown(results: dict[str, dict[str, Any]]) -> str:
    """One row per checkpoint and dataset: each variant's top-1, and each variant against plain (paired)."""
    from effgrasp.compare import format_difference, format_p

    others = [variant for variant in VARIANTS if variant != "plain"]
    lines = ["| checkpoint | images | " + " | ".join(VARIANTS) + " | " +
             " | ".join(f"{v} − plain (only {v} / only plain, McNemar)" for v in others) + " |",
             "| --- | --- |" + " --- |" * (len(VARIANTS) + len(others))]
    for checkpoint, columns in results.items():
        for name, record in columns.items():
            n = len(record["paths"])
            cells = [rate_with_interval(sum(record["per_image"][v]), n) for v in VARIANTS]
            pairs = [f"{format_difference(p)} ({p['only_a']} / {p['only_b']}, {format_p(p['p_value'])})"
                     for p in (record["paired"][v] for v in others)]
            lines.append(f"| {checkpoint} | {name} ({n}) | " + " | ".join(cells + pairs) + " |")
    lines += ["", "Jacquard perfect and stereo are the same scenes (two depth files each): never pooled."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """``{"checkpoints", "results": {checkpoint name: {dataset: per-image record}}}`` (module doc)."""
    return per_checkpoint_main(argv, "flip_average", __doc__.split("\n")[0], measure, markdown)


if __name__ == "__main__":
    main()
