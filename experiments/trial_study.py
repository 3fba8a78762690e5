"""Where simulated grasp trials fail and which command levers mend them, paired scene by scene.

    python -m experiments.trial_study --run EVAL_DIR --out DIR [--name NAME] [--labels 3] [--variants a,b]

``EVAL_DIR`` is an ``effgrasp-eval split=all`` run on a folder of ``effgrasp-synth`` scenes (its
``predictions.csv`` and ``predictions_topk.csv``: the decoder's top-k of every image in the scene's pixels).
Each image's grasp is tried in its scene under every variant of `VARIANTS` (`effgrasp.synth.trials`, a fresh
world per trial, so two variants differ by their command alone):

- ``literal``: the top-1 rectangle executed as it is (its length as the opening, its jaw as the finger width, at
  its centre): what the trials and the detector did before commands existed, the baseline of every comparison;
- ``opening ...``: the top-1 at its centre, the opening scaled and widened (``plan=False``, the gripper's 2 cm
  fingers): the margin alone;
- ``clearance`` / ``planned``: the command planned from the depth map (`effgrasp.gripper`): the opening widened
  until the fingers are free, without / with the recentring on the object run, for the top-1 (the default) or,
  with ``reorder``, the first reachable of the top-5;
- ``labels``: ``--labels`` random labelled grasps of each scene executed as they are (their own opening and
  finger width): what the scenes and the simulated gripper allow.

For the analysis of the literal trials, each image's top-1 is set against the labels: the angle error and the
centre distance of the rectangle metric's reference label (``angle_diff_deg``, ``gt_distance`` of
``predictions.csv``, the centre in mm at the centre's depth) and the opening ratio against the nearest-centred
label within 30° (predicted length / that label's length). Writes ``DIR/NAME.json`` (every image's outcome under
every variant), ``DIR/NAME.md`` (the tables: success with counts and Wilson intervals, exact McNemar against
``literal`` and against ``planned``, the causes, how the literal failures relate to the metric and to the three
errors) and ``DIR/NAME.svg`` (the literal outcomes by cause against the three errors; SVG, a text file the docs
can keep). docs/results/grasp-execution.md is made from these.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter, defaultdict
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from effgrasp.compare import mcnemar_exact, paired_table
from effgrasp.gripper import Gripper
from effgrasp.metrics import rate_with_interval
from effgrasp.predictions import PREDICTIONS_FILE, TOPK_FILE, read_predictions
from effgrasp.synth.grasp_files import read_grasps
from effgrasp.synth.trials import (
    CAUSES,
    NO_GRASP,
    TrialOutcome,
    execute,
    grasp_trial,
    literal_command,
    planned_trial,
)

GRASP = ("cx", "cy", "angle", "length", "jaw", "score")
# name -> (gripper: None = literal, candidates tried)
VARIANTS: dict[str, tuple[Gripper | None, int]] = {
    "literal": (None, 1),
    "opening x1.25": (Gripper(plan=False, opening_scale=1.25, opening_margin=0.0), 1),
    "opening x1.5": (Gripper(plan=False, opening_scale=1.5, opening_margin=0.0), 1),
    "opening x1.5 + 5 mm": (Gripper(plan=False), 1),
    "opening x2": (Gripper(plan=False, opening_scale=2.0, opening_margin=0.0), 1),
    "opening + 20 mm": (Gripper(plan=False, opening_scale=1.0, opening_margin=0.02), 1),
    "opening at max": (Gripper(plan=False, opening_scale=100.0), 1),
    "clearance": (Gripper(recentre=False), 1),
    "clearance + reorder top-5": (Gripper(recentre=False, reorder=True), 5),
    "planned (default)": (Gripper(), 1),
    "planned + reorder top-5": (Gripper(reorder=True), 5),
    "planned, fingers 1 cm deeper": (Gripper(finger_depth=0.03), 1),
}
BASELINE, DEFAULT = "literal", "planned (default)"
RATIO_BINS = (0.0, 0.8, 1.0, 1.25, math.inf)
ANGLE_BINS = (0.0, 5.0, 10.0, 20.0, 90.0)
CENTRE_BINS_MM = (0.0, 2.0, 4.0, 8.0, math.inf)


def read_topk(run_dir: Path) -> dict[str, np.ndarray]:
    """``{path: (k, 6)}`` decoded grasps per image (rank order) from a run's ``predictions_topk.csv``."""
    import csv

    grouped: dict[str, list] = defaultdict(list)
    with (run_dir / TOPK_FILE).open(newline="") as handle:
        for row in csv.DictReader(handle):
            grouped[row["path"]].append((int(row["rank"]), [float(row[name]) for name in GRASP]))
    return {path: np.array([g for _, g in sorted(rows)]) for path, rows in grouped.items()}


def label_reference(grasp: Sequence[float], labels: np.ndarray) -> tuple[float, float] | None:
    """``(opening ratio, the label's length px)``: the predicted length over the length of the nearest-centred
    label within 30° of the grasp's angle (of all labels when none is); None without labels."""
    if not len(labels):
        return None
    diff = np.abs((labels[:, 2] - grasp[2] + math.pi / 2) % math.pi - math.pi / 2)
    pool = np.flatnonzero(diff < math.radians(30.0))
    pool = pool if pool.size else np.arange(len(labels))
    distance = np.hypot(labels[pool, 0] - grasp[0], labels[pool, 1] - grasp[1])
    length = float(labels[pool[int(np.argmin(distance))], 3])
    return float(grasp[3]) / length, length


def try_variant(scene: Path, topk: np.ndarray, gripper: Gripper | None, candidates: int) -> TrialOutcome:
    """One image's trial under one variant (see the module doc)."""
    if not len(topk) or topk[0, 5] <= 0:
        return TrialOutcome(False, NO_GRASP, detail="the decoder found no grasp")
    if gripper is None:
        return grasp_trial(scene, topk[0, :5])
    return planned_trial(scene, topk[:candidates], gripper)


def label_trials(scenes: Sequence[Path], per_scene: int, seed: int = 0) -> list[TrialOutcome]:
    """``per_scene`` random labelled grasps of each scene executed as they are (`literal_command`)."""
    outcomes = []
    for index, scene in enumerate(scenes):
        labels = read_grasps(next(scene.glob("*_grasps.txt")))
        rng = np.random.default_rng([seed, index])
        for row in labels[rng.choice(len(labels), size=min(per_scene, len(labels)), replace=False)]:
            command, used, width = literal_command(scene, row)
            outcomes.append(execute(scene, command, used, width))
    return outcomes


def study(run_dir: Path, variants: Mapping[str, tuple[Gripper | None, int]], labels_per_scene: int,
          progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Every image's errors and outcome under every variant, and the labels' own trials."""
    from effgrasp.synth.world import Camera, load_scene

    rows = read_predictions(run_dir / PREDICTIONS_FILE)
    topk = read_topk(run_dir)
    images = []
    for i, row in enumerate(rows):
        scene = Path(row["path"]).parent
        grasps = topk[row["path"]]
        fx = Camera.from_dict(load_scene(scene)["camera"]).fx
        outcomes = {name: try_variant(scene, grasps, gripper, k).to_dict() for name, (gripper, k) in variants.items()}
        depth = outcomes[BASELINE]["depth_m"]
        reference = label_reference(grasps[0], read_grasps(next(scene.glob("*_grasps.txt"))))
        images.append({"scene": scene.name, "path": row["path"], "rect_correct": int(row["top1_correct"]),
                       "angle_error_deg": row["angle_diff_deg"],
                       "centre_error_mm": 1000.0 * row["gt_distance"] * depth / fx if depth else math.nan,
                       "opening_ratio": reference[0] if reference else math.nan, "outcomes": outcomes})
        if progress:
            progress(i + 1, len(rows))
    scenes = sorted({Path(row["path"]).parent for row in rows})
    labelled = [o.to_dict() for o in label_trials(scenes, labels_per_scene)] if labels_per_scene else []
    return {"run": str(run_dir), "images": images, "labels": labelled, "variants": list(variants)}


def successes(result: Mapping[str, Any], name: str) -> list[bool]:
    return [image["outcomes"][name]["success"] for image in result["images"]]


def _binned(values: Sequence[float], edges: Sequence[float]) -> list[int]:
    return [int(np.searchsorted(edges, v, side="right") - 1) if math.isfinite(v) else -1 for v in values]


def _bin_label(edges: Sequence[float], i: int, unit: str) -> str:
    high = edges[i + 1]
    return f"{edges[i]:g}-{high:g}{unit}" if math.isfinite(high) else f"≥ {edges[i]:g}{unit}"


def error_table(result: Mapping[str, Any], key: str, edges: Sequence[float], unit: str, title: str) -> list[str]:
    """Markdown: images per bin of ``key`` and their outcomes (literal and planned) by cause."""
    images = result["images"]
    bins = _binned([image[key] for image in images], edges)
    shown = [c for c in CAUSES if c not in ("off_image", "no_depth")]
    lines = [f"| {title} | images | literal: " + " / ".join(shown) + " | planned: success |",
             "|---|---|---|---|"]
    for i in range(len(edges) - 1):
        members = [image for image, b in zip(images, bins, strict=True) if b == i]
        if not members:
            continue
        counts = Counter(image["outcomes"][BASELINE]["cause"] for image in members)
        planned = sum(image["outcomes"][DEFAULT]["success"] for image in members) if DEFAULT in images[0]["outcomes"] else 0
        lines.append(f"| {_bin_label(edges, i, unit)} | {len(members)} | " + " / ".join(str(counts[c]) for c in shown)
                     + f" | {rate_with_interval(planned, len(members))} |")
    return lines


def markdown(result: Mapping[str, Any], name: str) -> str:
    """The study's tables (see the module doc)."""
    images, names = result["images"], result["variants"]
    n = len(images)
    lines = [f"# Trial study: {name}", "", f"Run: `{result['run']}` ({n} images). Trials: `effgrasp.synth.trials`, a "
             "fresh world per trial; paired per image, exact McNemar.", "",
             "| variant | trial success | vs literal: only it / only literal, p | vs planned: only it / only planned, p |"
             " failed: " + " / ".join(c for c in CAUSES if c != "success") + " / no grasp |",
             "|---|---|---|---|---|"]
    base, default = successes(result, BASELINE), successes(result, DEFAULT) if DEFAULT in names else None
    for variant in names:
        ok = successes(result, variant)
        cells = []
        for other in (base, default):
            if other is None:
                cells.append("")
                continue
            table = paired_table(ok, other)
            cells.append(f"{table['only_a']} / {table['only_b']}, p = {mcnemar_exact(table['only_a'], table['only_b']):.2g}")
        causes = Counter(image["outcomes"][variant]["cause"] for image in images)
        lines.append(f"| {variant} | {rate_with_interval(sum(ok), n)} | {cells[0]} | {cells[1]} | "
                     + " / ".join(str(causes[c]) for c in (*CAUSES[1:], NO_GRASP)) + " |")
    if result["labels"]:
        labelled = result["labels"]
        causes = Counter(o["cause"] for o in labelled)
        lines += ["", f"Labelled grasps executed as they are: {rate_with_interval(causes['success'], len(labelled))} "
                  f"of {len(labelled)} trials ({len(labelled) // max(n, 1)} a scene); failed: "
                  + ", ".join(f"{c} {causes[c]}" for c in CAUSES[1:] if causes[c]) + "."]
    failing = [image for image in images if not image["outcomes"][BASELINE]["success"]]
    passing_metric = Counter(image["outcomes"][BASELINE]["cause"] for image in failing if image["rect_correct"])
    lines += ["", f"Literal top-1 failures: {len(failing)}, of which {sum(passing_metric.values())} pass the rectangle "
              "metric (" + ", ".join(f"{c} {k}" for c, k in sorted(passing_metric.items())) + ").", ""]
    lines += error_table(result, "opening_ratio", RATIO_BINS, "", "opening / label's") + [""]
    lines += error_table(result, "angle_error_deg", ANGLE_BINS, "°", "angle error") + [""]
    lines += error_table(result, "centre_error_mm", CENTRE_BINS_MM, " mm", "centre error") + [""]
    return "\n".join(lines)


def figure(result: Mapping[str, Any], path: Path) -> None:
    """Three panels: the literal trials' outcomes (stacked by cause) against the opening ratio, the angle error
    and the centre error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    images = result["images"]
    shown = [c for c in (*CAUSES, NO_GRASP) if any(i["outcomes"][BASELINE]["cause"] == c for i in images)]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for ax, (key, bins, label) in zip(axes, (("opening_ratio", np.linspace(0, 2.5, 26), "predicted / label opening"),
                                             ("angle_error_deg", np.linspace(0, 45, 19), "angle error (°)"),
                                             ("centre_error_mm", np.linspace(0, 20, 21), "centre error (mm)")),
                                      strict=True):
        data = [[min(i[key], bins[-1]) for i in images if i["outcomes"][BASELINE]["cause"] == c
                 and math.isfinite(i[key])] for c in shown]
        ax.hist(data, bins=bins, stacked=True, label=shown)
        ax.set_xlabel(label)
        ax.set_ylabel("images")
    axes[0].legend(fontsize=7)
    fig.suptitle("Literal top-1 trials by cause (the last bin holds everything beyond it)")
    fig.tight_layout()
    with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": "effgrasp"}):
        fig.savefig(path, dpi=90, metadata={"Date": None})  # .svg: text, reproducible byte for byte
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="trial_study", description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="an effgrasp-eval split=all run on synthetic scenes")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--name", default=None, help="file stem of the outputs (default: the run folder's name)")
    parser.add_argument("--labels", type=int, default=3, help="random labelled grasps tried per scene (0: none)")
    parser.add_argument("--variants", default=None, help="comma-separated subset of the variants (default: all)")
    args = parser.parse_args(argv)
    names = list(VARIANTS) if args.variants is None else [v.strip() for v in args.variants.split(",")]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown or BASELINE not in names:
        parser.error(f"variants {unknown or names}: choose among {list(VARIANTS)} (literal included)")
    for needed in (PREDICTIONS_FILE, TOPK_FILE):
        if not (args.run / needed).is_file():
            parser.error(f"{args.run / needed} is missing: give an effgrasp-eval run folder")
    name = args.name or args.run.name
    result = study(args.run, {v: VARIANTS[v] for v in names}, args.labels,
                   progress=lambda i, n: print(f"\r{i}/{n} images", end="", file=sys.stderr) if i % 25 == 0 else None)
    print(file=sys.stderr)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{name}.json").write_text(json.dumps(result, default=float) + "\n")
    text = markdown(result, name)
    (args.out / f"{name}.md").write_text(text)
    figure(result, args.out / f"{name}.svg")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
