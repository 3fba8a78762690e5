"""Top-1 of a checkpoint in fp32 and in static int8 (each int8 runtime effgrasp keeps), on the shared real
images and on built-in synthetic test scenes, with counts and Wilson 95 % intervals.

    .venv/bin/python -m experiments.int8_accuracy weights/effgrasp_lite-d.ckpt \\
        --cornell ../shared/data/cornell --jacquard ../shared/data/jacquard [--synthetic DIR] \\
        [--runtimes onnxruntime,openvino] [--out outputs/int8_accuracy]

Each column is ``effgrasp-eval split=all`` itself (`experiments.real_figures.evaluate_all`: the same crop,
decoder and rectangle metric, fp32 Lightning), with the network swapped for the runtime's session: fp32 is
the eager PyTorch net, ``<runtime> int8`` the checkpoint quantised by `effgrasp.detector.GraspDetector`
(``precision="int8"``, default calibration: `effgrasp.runtime.synthetic_calibration`). Datasets: Cornell (its
depth), Jacquard with perfect and with stereo depth, and synthetic test scenes (``--synthetic DIR``, default:
``--synthetic-scenes`` randomised scenes of the unseen test objects generated under ``<out>/synthetic-test``,
stereo depth). Writes ``<out>/int8_accuracy.{json,md}``.
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from effgrasp.metrics import rate_with_interval
from experiments.real_figures import datasets as real_datasets
from experiments.real_figures import evaluate_all, write_tables

SYNTHETIC_SEED = 4_242


class SessionNet(nn.Module):
    """A runtime session (`effgrasp.runtime`: ``session(image) -> {map: array}``) as a grasp net: (B, C, S, S)
    float32 tensor in, ``{"q", "cos", "sin", "width"}`` (B, 1, S, S) float32 tensors out."""

    def __init__(self, session: Any) -> None:
        super().__init__()
        self.session = session

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        maps = self.session(np.ascontiguousarray(image.detach().float().cpu().numpy()))
        return {name: torch.from_numpy(np.ascontiguousarray(value)) for name, value in maps.items()}


@contextlib.contextmanager
def evaluated_as(net: nn.Module) -> Iterator[None]:
    """Within the block ``effgrasp-eval`` (`effgrasp.eval.evaluate`) runs ``net`` with the checkpoint's own
    run description, instead of the checkpoint's weights."""
    import effgrasp.eval

    load = effgrasp.eval.load_checkpoint
    effgrasp.eval.load_checkpoint = lambda path: (net, load(path)[1])
    try:
        yield
    finally:
        effgrasp.eval.load_checkpoint = load


def datasets(args: argparse.Namespace, synthetic: Path) -> dict[str, list[str]]:
    """``{column: effgrasp-eval overrides}`` of the datasets given (real ones only when their root is), with the
    synthetic test scenes always (`experiments.real_figures.datasets`)."""
    return real_datasets(argparse.Namespace(cornell=args.cornell, jacquard=args.jacquard, synthetic=synthetic),
                         synthetic_name="synthetic test")


def networks(checkpoint: Path, runtimes: list[str]) -> dict[str, nn.Module]:
    """``{"fp32": eager net, "<runtime> int8": its session as a net, ...}``."""
    from effgrasp.config import load_checkpoint
    from effgrasp.detector import GraspDetector

    found: dict[str, nn.Module] = {"fp32": load_checkpoint(checkpoint)[0]}
    for runtime in runtimes:
        detector = GraspDetector.from_checkpoint(checkpoint, runtime=runtime, precision="int8")
        found[f"{runtime} int8"] = SessionNet(detector.session)
    return found


def markdown(results: dict[str, dict[str, dict[str, Any]]]) -> str:
    """One row per dataset, one column per network: top-1 with its count and interval."""
    columns = list(next(iter(results.values())))
    lines = ["| dataset | " + " | ".join(columns) + " |", "| --- |" + " --- |" * len(columns)]
    for dataset, row in results.items():
        lines.append(f"| {dataset} | " + " | ".join(rate_with_interval(row[c]["correct"], row[c]["n"])
                                                     for c in columns) + " |")
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--cornell", type=Path, help="Cornell root (data.root)")
    parser.add_argument("--jacquard", type=Path, help="Jacquard root (data.root)")
    parser.add_argument("--synthetic", type=Path, help="a folder of synthetic test scenes (default: generated)")
    parser.add_argument("--synthetic-scenes", type=int, default=200, help="how many to generate without --synthetic")
    parser.add_argument("--runtimes", default="onnxruntime,openvino", help="comma-separated int8 runtimes")
    parser.add_argument("--out", type=Path, default=Path("outputs/int8_accuracy"))
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> dict[str, dict[str, dict[str, Any]]]:
    args = parse_args(argv)
    synthetic = args.synthetic
    if synthetic is None:
        from effgrasp.synth.generate import ensure_scenes

        synthetic = args.out / "synthetic-test"
        ensure_scenes(synthetic, args.synthetic_scenes, res=300, seed=SYNTHETIC_SEED, objects="test",
                      randomize=True, progress=False)
    nets = networks(args.checkpoint, [r.strip() for r in args.runtimes.split(",") if r.strip()])
    results: dict[str, dict[str, dict[str, Any]]] = {}
    for dataset, overrides in datasets(args, synthetic).items():
        row = results.setdefault(dataset, {})
        for label, net in nets.items():
            with evaluated_as(net):
                run_dir = args.out / dataset.replace(" ", "_") / label.replace(" ", "_")
                row[label] = evaluate_all(args.checkpoint, overrides, run_dir)
            print(f"{dataset} {label}: {rate_with_interval(row[label]['correct'], row[label]['n'])}", flush=True)
    record = {"checkpoint": str(args.checkpoint), "synthetic": str(synthetic), "results": results}
    write_tables(args.out, "int8_accuracy", record, markdown(results))
    return results


if __name__ == "__main__":
    main()
