"""Does the detector's planned order cost rectangle top-1 on real images? The grasp `GraspDetector.detect`
puts first (the first of the top-k whose fingers reach their depth, `effgrasp.gripper.plan_grasps` with the
default gripper) against the decoder's top-1, image by image (issue 40, item 5).

    .venv/bin/python -m experiments.planned_real weights/effgrasp_lite-d.ckpt [more.ckpt ...] \\
        --cornell ../shared/data/cornell --jacquard ../shared/data/jacquard --out outputs/planned_real

Images: every one of each dataset as ``effgrasp-eval split=all`` reads it (fp32; its ``predictions_topk.csv``:
the decoder's top-k with the rectangle metric's decision on each), Jacquard with the perfect and with the stereo
depth (the same scenes, reported apart). The commands are planned on each image's depth as the reader decodes it
(metres, holes filled) with a camera the datasets do not ship, so each is tried at `SCALES` times its estimate:

- Cornell: a Kinect at 640 × 480, ``fx = fy = 585`` px, principal point the image centre (`CORNELL_FX`); its
  depth files hold the range of the point cloud, turned into z with that camera;
- Jacquard: ``fx = fy`` from its own grasp files: the jaw sizes of every image fall in five clusters in the
  ratio 1 : 2 : 3 : 4 : 6 (the simulated gripper's 1, 2, 3, 4 and 6 cm jaws), so the smallest jaw is 1 cm and
  ``fx = (smallest jaw px / 0.01 m) · median depth``; the median over the images is used (`jacquard_fx`).

Per image: ``top1`` and ``planned`` (the rectangle metric's decision on the decoder's top-1 and on the grasp the
detector puts first) and ``rank`` (1-based rank of that grasp). The Markdown gives both rates with counts and
Wilson intervals, the paired difference (Newcombe's interval, exact McNemar p) and how many images changed
grasp, per dataset and camera scale. Writes ``<out>/planned_real.{json,md}``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from effgrasp.compare import format_difference, format_p, paired_table, summarize
from effgrasp.gripper import Gripper, plan_grasps
from effgrasp.metrics import rate_with_interval
from experiments.int8_accuracy import eval_dataset
from experiments.real_figures import add_dataset_arguments, datasets, write_tables
from experiments.trial_study import read_topk

CORNELL_FX = 585.0  # pixels, 640 x 480 Kinect (the usual figure for its depth camera)
JACQUARD_JAWS_M = (0.01, 0.02, 0.03, 0.04, 0.06)
SCALES = (0.7, 1.0, 1.4)


def jacquard_fx(root: Path) -> float:
    """The focal length (pixels) of Jacquard's images from their grasp files and depths (see the module doc)."""
    import tifffile

    from effgrasp.data.labels import read_jacquard_grasps

    estimates = []
    for grasps_file in sorted(root.rglob("*_grasps.txt")):
        grasps, _ = read_jacquard_grasps(grasps_file)
        depth_file = grasps_file.with_name(grasps_file.name.replace("_grasps.txt", "_perfect_depth.tiff"))
        if not len(grasps) or not depth_file.is_file():
            continue
        depth = tifffile.imread(depth_file)
        smallest = float(np.min(grasps[:, 4]))
        estimates.append(smallest / JACQUARD_JAWS_M[0] * float(np.median(depth[depth > 0])))
    if not estimates:
        raise FileNotFoundError(f"{root}: no Jacquard grasp files with a perfect depth beside them")
    return float(np.median(estimates))


def z_depth(depth: np.ndarray, fx: float, fy: float, range_depth: bool) -> np.ndarray:
    """``depth`` (H, W) metres as camera z: divided by each pixel's ray length when it holds ranges."""
    if not range_depth:
        return depth
    h, w = depth.shape
    u = (np.arange(w) - (w - 1) / 2.0) / fx
    v = (np.arange(h) - (h - 1) / 2.0) / fy
    return depth / np.sqrt(1.0 + u[None, :] ** 2 + v[:, None] ** 2)


def plan_images(dataset: Any, indices: list[int], topk: dict[str, np.ndarray], correct: dict[str, np.ndarray],
                fx: float, range_depth: bool, gripper: Gripper) -> list[dict[str, Any]]:
    """Per image: the decisions of the decoder's top-1 and of the planned first grasp, and its rank."""
    rows = []
    for index in indices:
        sample = dataset.read(index)
        path = str(sample.path)
        depth = z_depth(sample.depth.astype(np.float64), fx, fx, range_depth)
        order, _ = plan_grasps(topk[path], depth, fx, fx, gripper)
        rows.append({"path": path, "top1": int(correct[path][0]), "planned": int(correct[path][order[0]]),
                     "rank": order[0] + 1})
    return rows


def topk_decisions(run_dir: Path) -> dict[str, np.ndarray]:
    """``{path: (k,) 0/1}``: the rectangle metric's decision on each of an image's decoded grasps."""
    import csv

    found: dict[str, list[tuple[int, int]]] = {}
    with (run_dir / "predictions_topk.csv").open(newline="") as handle:
        for row in csv.DictReader(handle):
            found.setdefault(row["path"], []).append((int(row["rank"]), int(row["correct"])))
    return {path: np.array([c for _, c in sorted(ranks)]) for path, ranks in found.items()}


def measure(checkpoint: Path, sets: dict[str, list[str]], out: Path) -> dict[str, Any]:
    """Every dataset of ``sets`` (`experiments.real_figures.datasets`) at every camera scale; the evaluations
    are written under ``out/<checkpoint stem>/<dataset>``."""
    from effgrasp.eval import evaluate_all

    results: dict[str, Any] = {}
    for name, overrides in sets.items():
        run_dir = out / checkpoint.stem / name.replace(" ", "_")
        evaluate_all(checkpoint, overrides, run_dir)
        dataset, indices = eval_dataset(checkpoint, overrides)
        root = Path(next(o for o in overrides if o.startswith("data.root=")).split("=", 1)[1])
        cornell = name == "Cornell"
        estimate = CORNELL_FX if cornell else jacquard_fx(root)
        topk, correct = read_topk(run_dir), topk_decisions(run_dir)
        results[name] = {f"{scale:g}": {"fx": estimate * scale,
                                          "images": plan_images(dataset, indices, topk, correct, estimate * scale,
                                                                cornell, Gripper())}
                         for scale in SCALES}
    return results


def markdown(results: dict[str, Any]) -> str:
    lines = ["| checkpoint | images | camera fx (px) | decoder's top-1 | planned first grasp | changed grasp | "
             "planned − top-1 | exact McNemar |", "|---|---|---|---|---|---|---|---|"]
    for checkpoint, sets in results.items():
        for name, scales in sets.items():
            for scale, part in scales.items():
                images = part["images"]
                table = summarize(paired_table([r["planned"] for r in images], [r["top1"] for r in images]))
                changed = sum(r["rank"] != 1 for r in images)
                lines.append(f"| `{checkpoint}` {name} | {len(images)} | {part['fx']:.0f} (× {scale}) | "
                             f"{rate_with_interval(table['correct_b'], table['n'])} | "
                             f"{rate_with_interval(table['correct_a'], table['n'])} | {changed} | "
                             f"{format_difference(table)} | {format_p(table['p_value'])} |")
    lines += ["", "The decoder's top-1 is the paper's measure (what `effgrasp-eval` scores); the planned first grasp "
              "is what `GraspDetector.detect` returns first with depth and intrinsics. Jacquard perfect and stereo "
              "are the same scenes."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoints", type=Path, nargs="+")
    add_dataset_arguments(parser)
    parser.add_argument("--out", type=Path, default=Path("outputs/planned_real"))
    args = parser.parse_args(argv)
    sets = {name: o for name, o in datasets(args).items() if name != "synthetic"}
    if not sets:
        parser.error("give --cornell and/or --jacquard")
    results = {checkpoint.name: measure(checkpoint, sets, args.out) for checkpoint in args.checkpoints}
    record = {"checkpoints": [str(c) for c in args.checkpoints], "results": results}
    write_tables(args.out, "planned_real", record, markdown(results))
    return record


if __name__ == "__main__":
    main()
