"""The int8 table of `make bench` (issue 23): latency of EffGraspNet, GR-ConvNet, GG-CNN2 and effgrasp_lite at
1×4×300² in torch fp32 (eager NCHW, the reference) and in each runtime of `effgrasp.runtime.net_session`
(ONNX Runtime fp32 / int8; OpenVINO fp32 / int8 where the ``effgrasp[int8]`` extra is installed), all in the same
interleaved rounds.

Run: ``.venv/bin/python benchmarks/bench_int8.py [--threads 2] [--runs 10]``; ``measure()`` returns the figures for
``benchmarks/run_all.py``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable

import torch
from bench_model import RUN_ALL_MODELS, _figure, eager_fn, interleaved_ms
from torch import nn

from effgrasp.models.effgrasp import effgrasp_lite

# The runtimes of the int8 rows: (runtime, precision) as `effgrasp.runtime.net_session` takes them.
RUNTIME_ROWS = (("onnxruntime", "fp32"), ("onnxruntime", "int8"), ("openvino", "fp32"), ("openvino", "int8"))


def runtime_fns(model: nn.Module, x: torch.Tensor, threads: int, calibration: int = 8) -> dict[str, Callable[[], object]]:
    """``{"torch fp32": eager NCHW fp32, "<runtime> <precision>": its session's forward, ...}`` for ``model`` at
    ``x``'s shape, the int8 models calibrated on ``calibration`` random inputs (speed does not depend on the
    ranges); OpenVINO rows only where the ``effgrasp[int8]`` extra is installed."""
    import importlib.util

    from effgrasp.runtime import net_session

    fns = {"torch fp32": eager_fn(model, x, channels_last=False)}
    inputs = torch.randn(calibration, *x.shape[1:], generator=torch.Generator().manual_seed(0)).numpy()
    feed = x.numpy()
    for runtime, precision in RUNTIME_ROWS:
        if runtime == "openvino" and importlib.util.find_spec("openvino") is None:
            continue
        session = net_session(model, x.shape[1], x.shape[-1], runtime, precision, inputs, threads=threads)
        fns[f"{runtime} {precision}"] = lambda session=session: session(feed)
    return fns


def measure(threads: int = 2, runs: int = 10, size: int = 300) -> dict[str, dict]:
    """The int8 table of `make bench`: latency at 1×4×size² of each net (EffGraspNet, GR-ConvNet, GG-CNN2,
    effgrasp_lite) × `runtime_fns`' rows, all in the same interleaved rounds; ratio = torch fp32 (eager NCHW)
    median / the row's median (a speed-up). Goal (issue 23): EffGraspNet int8 ≥ 1.8× torch fp32."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    x = torch.randn(1, 4, size, size)
    nets = {**RUN_ALL_MODELS, "effgrasp_lite": lambda c: effgrasp_lite(in_channels=c)}
    fns: dict[str, Callable[[], object]] = {}
    for name, make in nets.items():
        fns.update({f"{name}/{row}": fn for row, fn in runtime_fns(make(4).eval(), x, threads).items()})
    runs = max(int(runs), 2)  # the IQR needs two samples
    times = interleaved_ms(fns, runs)
    figures: dict[str, dict] = {}
    for key, (median, iqr) in times.items():
        name, row = key.split("/")
        reference = None if row == "torch fp32" else times[f"{name}/torch fp32"][0]
        goal = met = None
        if name == "EffGraspNet" and row.endswith("int8"):
            goal, met = ">= 1.8x torch fp32", reference / median >= 1.8
        note = (f"1×4×{size}², {threads} threads, random weights; reference = torch fp32 eager NCHW of the same net, "
                "same rounds" + ("; int8 calibrated on 8 random inputs" if row.endswith("int8") else ""))
        figures[f"{name} latency {row}"] = _figure(median, "ms", note, runs, iqr, reference,
                                                   None if reference is None else reference / median, goal, met)
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--size", type=int, default=300)
    args = parser.parse_args()
    print(json.dumps(measure(args.threads, args.runs, args.size), indent=1))


if __name__ == "__main__":
    main()
