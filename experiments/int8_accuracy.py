"""fp32 against static int8 (each int8 runtime effgrasp keeps, each calibration set asked for), image by image, on
the shared real images and on built-in synthetic test scenes: top-1 with counts and Wilson 95 % intervals, and
how often int8's top-1 grasp is fp32's.

    .venv/bin/python -m experiments.int8_accuracy weights/effgrasp_lite-d.ckpt \\
        --cornell ../shared/data/cornell --jacquard ../shared/data/jacquard [--synthetic DIR | --synthetic-scenes 200] \\
        [--runtimes onnxruntime,openvino] [--views tabletop,randomized] [--fp32-layers none] [--out DIR] [--regenerate]

Images: every one of each dataset read as ``effgrasp-eval split=all`` reads it (`eval_items`: the checkpoint's
input settings over ``data=<dataset>``, the eval crop, no augmentation): Cornell (its depth), Jacquard with the
perfect and with the stereo depth (reported apart: they are the same 23 scenes), and synthetic test scenes
(``--synthetic DIR``, default ``--synthetic-scenes`` randomised scenes of the unseen *test* object family,
seed `SYNTHETIC_SEED`, generated under ``<out>/synthetic-test`` and reused from there, stereo depth; a folder
there that holds other scenes is refused in one line, and replaced only with ``--regenerate``:
`effgrasp.synth.generate.ensure_scenes`).

Networks: ``fp32`` the eager net in fp32; ``<runtime> int8 (<view>)`` the checkpoint quantised as
`effgrasp.detector.GraspDetector` quantises it for ``precision="int8"`` (`effgrasp.runtime.net_session`; the
layers kept fp32: `effgrasp.runtime.FP32_LAYERS`, or ``--fp32-layers``) on the built-in calibration set of that view
(`effgrasp.runtime.synthetic_calibration`: `effgrasp.runtime.CALIBRATION_SCENES` scenes of the *train* object
family, seed `effgrasp.runtime.CALIBRATION_SEED`, rendered at the net's size) — none of the report's images.
Each is decoded with the checkpoint's decoder settings and scored with the rectangle metric, as effgrasp-eval
scores it.

Per image and network (the JSON's ``per_image``, one list per network in the order of ``paths``):
``correct`` (top-1 correct under the rectangle metric), and for int8 ``same_top1`` (its top-1 is fp32's top-1)
and ``in_fp32_top5`` (its top-1 is one of fp32's top 5, `in_top`). Two grasps are the same (`same_grasp`) when
their centres are at most `SAME_CENTRE_PX` network pixels apart (half the decoder's peak distance, 10 px) and
their angles within `SAME_ANGLE_DEG`; no grasp (no peak above the threshold) is the same only as no grasp.
``rows`` holds every network's decoded top-5 ``(cx, cy, angle, length, jaw, score)`` per image (network pixels),
so that other rules can be applied without running the nets again. Writes ``<out>/int8_accuracy.{json,md}``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from effgrasp.metrics import rate_with_interval, wilson_interval
from experiments.real_figures import add_dataset_arguments, write_tables
from experiments.real_figures import datasets as real_datasets

SYNTHETIC_SEED = 4_242
SAME_CENTRE_PX = 5.0
SAME_ANGLE_DEG = 15.0
TOP_K = 5


def eval_dataset(checkpoint: Path, overrides: list[str]) -> tuple[Any, list[int]]:
    """``(dataset, indices)``: one dataset as ``effgrasp-eval ckpt_path=checkpoint split=all <overrides>`` reads it
    (`effgrasp.eval.data_config_for`: the checkpoint's input settings, the eval crop; the datamodule's ``all``
    part); ``dataset[i]`` is the network's item and, for the readers' datasets (not ``data.shards``),
    ``dataset.eval_sample(i)`` the crop it was made from."""
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    from effgrasp.config import CONF_DIR, load_checkpoint
    from effgrasp.eval import data_config_for

    _, info = load_checkpoint(checkpoint)
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="eval", overrides=[f"ckpt_path={checkpoint}", "split=all", *overrides])
    datamodule = instantiate(data_config_for(cfg.data, info.get("data", {}), "all"),
                             representation=instantiate(info["representation"]))
    datamodule.setup("test")
    return datamodule.loader("all").dataset, list(datamodule.indices["all"])


def eval_items(checkpoint: Path, overrides: list[str]) -> list[dict[str, Any]]:
    """Every sample of one dataset as ``effgrasp-eval`` reads it (`eval_dataset`): ``image`` (C, S, S),
    ``polygons``, ``path``."""
    dataset, indices = eval_dataset(checkpoint, overrides)
    return [dataset[index] for index in indices]


def metric_settings(info: dict[str, Any]) -> dict[str, float]:
    """The rectangle metric's thresholds of a checkpoint's run (``angle_threshold_deg``, ``iou_threshold``)."""
    module = info.get("module", {})
    return {key: float(module.get(key, default))
            for key, default in (("angle_threshold_deg", 30.0), ("iou_threshold", 0.25))}


def same_grasp(a: list[float], b: list[float]) -> bool:
    """Whether two decoded rows ``(cx, cy, angle, length, jaw, score)`` are the same grasp (see the module doc)."""
    from effgrasp.geometry import angle_difference

    if a[5] <= 0 or b[5] <= 0:
        return a[5] <= 0 and b[5] <= 0
    near = math.hypot(a[0] - b[0], a[1] - b[1]) <= SAME_CENTRE_PX
    turned = float(angle_difference(torch.tensor(a[2]), torch.tensor(b[2])))
    return near and turned <= math.radians(SAME_ANGLE_DEG)


def decoded(run: Any, items: list[dict[str, Any]], settings: dict[str, Any]) -> torch.Tensor:
    """``(N, TOP_K, 6)`` decoded rows of ``run(image (1, C, S, S) float32 numpy) -> maps`` over ``items``."""
    from effgrasp.decoding import decode

    rows = []
    for item in items:
        maps = run(np.ascontiguousarray(item["image"][None].numpy(), np.float32))
        rows.append(decode({k: torch.as_tensor(np.asarray(v)) for k, v in maps.items()}, k=TOP_K, **settings)[0])
    return torch.stack(rows)


def per_image(rows: torch.Tensor, items: list[dict[str, Any]], metric: dict[str, float],
              fp32: torch.Tensor | None = None) -> dict[str, list[bool]]:
    """``correct`` of each image's top-1 (and, against the ``fp32`` rows, ``same_top1`` and ``in_fp32_top5``)."""
    from effgrasp.metrics import grasp_success

    found = {"correct": [bool(grasp_success(rows[i, :1], item["polygons"], **metric)[0])
                         for i, item in enumerate(items)]}
    if fp32 is not None:
        found["same_top1"] = [same_grasp(rows[i, 0].tolist(), fp32[i, 0].tolist()) for i in range(len(items))]
        found["in_fp32_top5"] = [in_top(rows[i, 0].tolist(), fp32[i].tolist()) for i in range(len(items))]
    return found


def in_top(row: list[float], reference: list[list[float]]) -> bool:
    """Whether ``row`` is one of the grasps of ``reference`` (an image's decoded rows, best first; empty rows
    are no grasps): an empty ``row`` only when ``reference`` is empty too."""
    if row[5] <= 0:
        return reference[0][5] <= 0
    return any(same_grasp(row, other) for other in reference if other[5] > 0)


def counted(flags: list[bool]) -> dict[str, Any]:
    """``{"count", "n", "rate", "ci95"}`` of a list of booleans."""
    count, n = int(sum(flags)), len(flags)
    return {"count": count, "n": n, "rate": count / n if n else 0.0, "ci95": wilson_interval(count, n)}


def networks(checkpoint: Path, runtimes: list[str], views: list[str], keep_fp32: tuple[str, ...] | None = None
             ) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    """``(fp32 eager net, {"<runtime> int8 (<view>)": session}, checkpoint info)``: each session
    `effgrasp.runtime.net_session` of the net, as `effgrasp.detector.GraspDetector` builds it for
    ``precision="int8"``, calibrated on that view's built-in set; ``keep_fp32`` the node patterns left fp32
    (None: `effgrasp.runtime.FP32_LAYERS`)."""
    from effgrasp import runtime as runtimes_module
    from effgrasp.config import load_checkpoint
    from effgrasp.data.sample import MODALITY_CHANNELS

    net, info = load_checkpoint(checkpoint)
    data = info.get("data", {})
    channels, size = MODALITY_CHANNELS[str(data.get("modality", "rgbd"))], int(data.get("output_size", 300))
    keep = runtimes_module.FP32_LAYERS if keep_fp32 is None else keep_fp32
    sessions = {}
    for view in views:
        inputs, _ = runtimes_module.synthetic_calibration(data, view=view)
        for runtime in runtimes:
            sessions[f"{runtime} int8 ({view})"] = runtimes_module.net_session(net.eval(), channels, size, runtime,
                                                                               "int8", inputs, keep_fp32=keep)
    return net.eval(), sessions, info


def measure(checkpoint: Path, sets: dict[str, list[str]], runtimes: list[str], views: list[str],
            keep_fp32: tuple[str, ...] | None = None) -> dict[str, Any]:
    """The per-image record of every dataset (``sets``: ``{name: effgrasp-eval overrides}``) and network."""
    from effgrasp.decoding import decode_settings

    net, sessions, info = networks(checkpoint, runtimes, views, keep_fp32)
    settings = decode_settings(info.get("module", {}))
    metric = metric_settings(info)

    def eager(image: np.ndarray) -> dict[str, torch.Tensor]:
        with torch.no_grad():
            return net(torch.from_numpy(image))

    results: dict[str, Any] = {}
    for dataset, overrides in sets.items():
        items = eval_items(checkpoint, overrides)
        fp32 = decoded(eager, items, settings)
        flags, rows = {"fp32": per_image(fp32, items, metric)}, {"fp32": fp32}
        for label, session in sessions.items():
            rows[label] = decoded(session, items, settings)
            flags[label] = per_image(rows[label], items, metric, fp32)
        summary = {label: {key: counted(values) for key, values in found.items()} for label, found in flags.items()}
        results[dataset] = {"paths": [str(item["path"]) for item in items], "per_image": flags, "summary": summary,
                            "rows": {label: [[[round(v, 4) for v in row] for row in image] for image in found.tolist()]
                                     for label, found in rows.items()}}
        print(f"{dataset}: " + "; ".join(f"{label} {rate_with_interval(s['correct']['count'], s['correct']['n'])}"
                                         for label, s in summary.items()), flush=True)
    return results


def markdown(results: dict[str, Any]) -> str:
    """Top-1 per dataset and network; then, per dataset and int8 network, how often its top-1 is one of fp32's
    top 5 and how often fp32's top-1 (datasets apart: Jacquard perfect and stereo are the same scenes)."""
    labels = list(next(iter(results.values()))["per_image"])
    lines = ["| dataset | images | " + " | ".join(labels) + " |", "| --- | --- |" + " --- |" * len(labels)]
    for dataset, record in results.items():
        cells = [rate_with_interval(record["summary"][label]["correct"]["count"], len(record["paths"]))
                 for label in labels]
        lines.append(f"| {dataset} | {len(record['paths'])} | " + " | ".join(cells) + " |")
    int8 = [label for label in labels if label != "fp32"]
    lines += ["", "int8 top-1 among fp32's top 5 / equal to fp32's top-1:", "",
              "| dataset | " + " | ".join(int8) + " |", "| --- |" + " --- |" * len(int8)]
    for dataset, record in results.items():
        cells = []
        for label in int8:
            top5, same = record["summary"][label]["in_fp32_top5"], record["summary"][label]["same_top1"]
            cells.append(f"{rate_with_interval(top5['count'], top5['n'])} / {same['count']}")
        lines.append(f"| {dataset} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint", type=Path)
    add_dataset_arguments(parser, "a folder of synthetic test scenes (default: generated)")
    parser.add_argument("--synthetic-scenes", type=int, default=200, help="how many to generate without --synthetic")
    parser.add_argument("--runtimes", default="onnxruntime,openvino", help="comma-separated int8 runtimes")
    parser.add_argument("--views", default=None, help="comma-separated calibration views "
                                                       "(effgrasp.runtime.CALIBRATION_VIEWS; default: the default view)")
    parser.add_argument("--fp32-layers", default=None, help="comma-separated node-name patterns kept fp32, 'none' "
                                                             "for all int8 (default: effgrasp.runtime.FP32_LAYERS)")
    parser.add_argument("--out", type=Path, default=Path("outputs/int8_accuracy"))
    parser.add_argument("--regenerate", action="store_true",
                        help="replace the scenes of <out>/synthetic-test when they are not the built-in set")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    from effgrasp import runtime

    args = parse_args(argv)
    synthetic = args.synthetic
    if synthetic is None:
        from effgrasp.synth.generate import ensure_scenes

        synthetic = args.out / "synthetic-test"
        ensure_scenes(synthetic, args.synthetic_scenes, regenerate=args.regenerate, res=300, seed=SYNTHETIC_SEED,
                      objects="test", randomize=True, progress=False)
    views = [v.strip() for v in (args.views or runtime.CALIBRATION_VIEW).split(",") if v.strip()]
    runtimes = [r.strip() for r in args.runtimes.split(",") if r.strip()]
    sets = real_datasets(argparse.Namespace(cornell=args.cornell, jacquard=args.jacquard, synthetic=synthetic),
                         synthetic_name="synthetic test")
    keep = None if args.fp32_layers is None else tuple(p.strip() for p in args.fp32_layers.split(",")
                                                        if p.strip() and p.strip() != "none")
    results = measure(args.checkpoint, sets, runtimes, views, keep)
    record = {"checkpoint": str(args.checkpoint), "synthetic": str(synthetic), "views": views, "runtimes": runtimes,
              "fp32_layers": list(runtime.FP32_LAYERS if keep is None else keep),
              "calibration": {view: runtime.default_calibration(view=view) for view in views},
              "same_grasp": {"centre_px": SAME_CENTRE_PX, "angle_deg": SAME_ANGLE_DEG}, "results": results}
    write_tables(args.out, "int8_accuracy", record, markdown(results))
    return record


def cli(argv: list[str] | None = None) -> None:
    """``python -m experiments.int8_accuracy``: bad input (a scene folder of another set, a missing checkpoint)
    ends with one line ``int8_accuracy: error: ...`` and exit status 2."""
    import sys

    from effgrasp.errors import USER_ERRORS

    try:
        main(argv)
    except USER_ERRORS as err:
        print(f"int8_accuracy: error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    cli()
