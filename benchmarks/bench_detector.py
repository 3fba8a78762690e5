"""Latency of the detector API end to end on one 640×480 RGB-D frame, per stage (issue 13).

Usage: ``.venv/bin/python benchmarks/bench_detector.py [--threads 2] [--repeats 20]``; ``measure()`` returns the
figures for ``benchmarks/run_all.py``.
Goals (issue 13): `GraspDetector.detect` on one 640×480 RGB-D frame, end to end (arrays in: preprocess,
net, decode, back-projection), ≤ 100 ms with ``effgrasp_lite`` and ≤ 250 ms with EffGraspNet, 2 threads.
Each net runs with both detector runtimes, ``torch`` (eager, this hardware's default precision) and
``onnxruntime`` (fp32). ``with read`` adds the decoding of the two files, as ``effgrasp-predict`` does.

Stages, each the median over ``repeats`` frames after one warm-up frame (spread: inter-quartile range):

- ``read``: `effgrasp.predict_files.read_rgb_input` + `read_depth_input` of a 640×480 RGB PNG and a 16-bit
  millimetre depth PNG (with holes), as ``effgrasp-predict`` reads them;
- ``preprocess``: validation, the eval crop/resize to 300² (depth holes resampled from their valid
  neighbours, `effgrasp.data.depth.resample_depth`), input normalisation;
- ``net``: `effgrasp.precision.run_net` (channels_last, this hardware's default precision), or the ONNX
  Runtime session;
- ``decode``: `effgrasp.decoding.decode` (k = 5);
- ``backproject``: the metric fields of the 5 grasps;
- ``end to end``: the sum over each frame of the four after ``read`` (what one `detect` call costs);
- ``with read``: the sum of all five.

The networks have random weights (speed does not depend on them); the decoder threshold is lowered so that
all k grasps are back-projected. No reference implementation exists for the whole pipeline: ``reference_value``
and ``ratio`` are None, and the goal is the issue's budget.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from effgrasp.detector import GraspDetector
from effgrasp.models.effgrasp import EffGraspNet, effgrasp_lite
from effgrasp.precision import default_precision
from effgrasp.predict_files import read_depth_input, read_rgb_input

STAGES = ("read", "preprocess", "net", "decode", "backproject")
GOALS_MS = {"effgrasp_lite": 100.0, "EffGraspNet": 250.0}
INTRINSICS = {"fx": 615.0, "fy": 615.0, "cx": 319.5, "cy": 239.5}


def frame_files(folder: Path, seed: int = 0) -> tuple[Path, Path]:
    """A 640×480 RGB PNG and a uint16 mm depth PNG (a table at 0.6 m, a box on it, 2 % holes)."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    depth = np.full((480, 640), 600, np.uint16)
    depth[200:280, 280:360] = 560
    depth[rng.random((480, 640)) < 0.02] = 0
    rgb_path, depth_path = folder / "frame_rgb.png", folder / "frame_depth.png"
    cv2.imwrite(str(rgb_path), rgb)
    cv2.imwrite(str(depth_path), depth)
    return rgb_path, depth_path


def stage_times(detector: GraspDetector, rgb_path: Path, depth_path: Path, repeats: int) -> dict[str, np.ndarray]:
    """Per-stage wall times (ms) of ``repeats`` frames after one warm-up frame."""
    times: dict[str, list[float]] = {stage: [] for stage in STAGES}
    for index in range(repeats + 1):
        started = time.perf_counter()
        rgb = read_rgb_input(rgb_path, 50_000_000)
        depth = read_depth_input(depth_path, 0.001, 50_000_000)
        read_ms = (time.perf_counter() - started) * 1e3
        detector.infer_batch([rgb], [depth], k=5, intrinsics=INTRINSICS, depth_in_metres=True)
        if index == 0:
            continue
        times["read"].append(read_ms)
        for stage in STAGES[1:]:
            times[stage].append(detector.timings[stage])
    return {stage: np.asarray(values) for stage, values in times.items()}


def _figure(values: np.ndarray, note: str, goal: str | None = None, met: bool | None = None) -> dict:
    q1, q2, q3 = np.percentile(values, [25, 50, 75])
    return {"value": float(q2), "unit": "ms", "spread": float(q3 - q1), "reference_value": None, "ratio": None,
            "runs": int(len(values)), "goal": goal, "met": met, "note": note}


def measure(threads: int = 2, repeats: int = 20, size: int = 300) -> dict[str, dict]:
    """Per-stage and end-to-end latency of `GraspDetector` for effgrasp_lite and EffGraspNet (see module doc)."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    precision = default_precision("cpu")
    info = {"data": {"modality": "rgbd", "output_size": size}, "module": {"threshold": -10.0},
            "pixel_scale_m": None}
    figures: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        rgb_path, depth_path = frame_files(Path(tmp))
        for name, make in (("effgrasp_lite", effgrasp_lite), ("EffGraspNet", EffGraspNet)):
            net = make(in_channels=4)
            for runtime in ("torch", "onnxruntime"):
                detector = GraspDetector(net, info, threshold=-10.0, runtime=runtime)
                times = stage_times(detector, rgb_path, depth_path, repeats)
                used = precision if runtime == "torch" else "32-true"
                note = f"one 640×480 RGB-D frame → {size}², {threads} threads, runtime={runtime} {used}, k = 5"
                total = sum(times[stage] for stage in STAGES[1:])
                goal_ms = GOALS_MS[name]
                label = f"detector {name} {runtime}"
                figures[f"{label} end to end"] = _figure(
                    total, note + "; preprocess + net + decode + back-projection (one detect call)",
                    f"<= {goal_ms:.0f} ms", float(np.median(total)) <= goal_ms)
                figures[f"{label} with read"] = _figure(total + times["read"], note + "; + reading the two files")
                for stage in STAGES:
                    figures[f"{label} {stage}"] = _figure(times[stage], note)
    return figures


INT8_GOAL_MS = {"effgrasp_lite": 60.0}  # issue 23: effgrasp_lite int8 detect of a 640×480 frame


def measure_int8(threads: int = 2, repeats: int = 20, size: int = 300) -> dict[str, dict]:
    """End-to-end `detect` of one 640×480 RGB-D frame per net with torch fp32 (the reference) and each int8
    runtime (ONNX Runtime; OpenVINO where the ``effgrasp[int8]`` extra is installed), one after the other in
    this run; the fastest int8 runtime gets its own row. Ratio = torch fp32 median / the row's median. The int8
    models are calibrated on 8 random inputs (speed does not depend on the ranges)."""
    import importlib.util

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    info = {"data": {"modality": "rgbd", "output_size": size}, "module": {"threshold": -10.0},
            "pixel_scale_m": None}
    calibration = torch.randn(8, 4, size, size, generator=torch.Generator().manual_seed(0)).numpy()
    runtimes = ["onnxruntime"] + (["openvino"] if importlib.util.find_spec("openvino") else [])
    figures: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        rgb_path, depth_path = frame_files(Path(tmp))
        for name, make in (("effgrasp_lite", effgrasp_lite), ("EffGraspNet", EffGraspNet)):
            net = make(in_channels=4)
            totals = {}
            for runtime, precision in [("torch", "32-true"), *((r, "int8") for r in runtimes)]:
                detector = GraspDetector(net, info, threshold=-10.0, runtime=runtime, precision=precision,
                                         calibration=calibration if precision == "int8" else None)
                times = stage_times(detector, rgb_path, depth_path, repeats)
                totals[f"{runtime} {precision}"] = sum(times[stage] for stage in STAGES[1:])
            reference = float(np.median(totals["torch 32-true"]))
            fastest = min((key for key in totals if key.endswith("int8")), key=lambda k: np.median(totals[k]))
            for row, total in [*totals.items(), (f"fastest int8 ({fastest})", totals[fastest])]:
                note = (f"one 640×480 RGB-D frame → {size}², {threads} threads, {row}, k = 5; preprocess + net + "
                        "decode + back-projection; reference = torch fp32 end to end, same run")
                figure = _figure(total, note)
                if not row.startswith("torch"):
                    figure.update(reference_value=reference, ratio=reference / float(np.median(total)))
                if row.startswith("fastest") and name in INT8_GOAL_MS:
                    goal_ms = INT8_GOAL_MS[name]
                    figure.update(goal=f"<= {goal_ms:.0f} ms", met=float(np.median(total)) <= goal_ms)
                figures[f"detector {name} {row} end to end"] = figure
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    for name, figure in measure(args.threads, args.repeats).items():
        goal = f"  goal {figure['goal']}: {'met' if figure['met'] else 'MISSED'}" if figure["goal"] else ""
        print(f"{name:50s} {figure['value']:8.1f} ms  (IQR {figure['spread']:.1f}){goal}")


if __name__ == "__main__":
    main()
