"""Is ``torch.compile`` worth offering on this CPU? EffGraspNet, eager vs compiled, inference and training.

    .venv/bin/python benchmarks/bench_compile.py [--threads 2] [--size 300] [--train-size 160] [--runs 5]

Measures, in one process on a quiet machine (the 1-minute load average is printed before and after):
the first compiled call's time (compilation included) and the steady-state median of ``--runs`` interleaved
eager / compiled calls, for (a) inference at 1×4×size² in effgrasp's inference setting (`run_net`:
channels_last, this hardware's default precision) and (b) a training step at batch 8, 4×train_size²
(forward, fp32 Smooth L1 over the four maps, backward, Adam). Writes ``benchmarks/compile.md``, which
`run_all.py` appends to RESULTS.md. The project keeps ``torch.compile`` out unless it is at least
`KEEP_IF` faster (the speed issue's rule); the verdict is written with the figures.
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import time
from pathlib import Path

import torch
import torch.nn.functional as F

from effgrasp.models.effgrasp import EffGraspNet
from effgrasp.precision import autocast, default_precision, prepare_net, run_net, to_channels_last
from effgrasp.representation import MAP_KEYS

HERE = Path(__file__).resolve().parent
KEEP_IF = 1.2


def interleaved(eager, compiled, runs: int) -> tuple[float, float]:
    """Median seconds of ``runs`` alternating calls of each."""
    times_e, times_c = [], []
    for _ in range(runs):
        start = time.perf_counter()
        eager()
        times_e.append(time.perf_counter() - start)
        start = time.perf_counter()
        compiled()
        times_c.append(time.perf_counter() - start)
    return statistics.median(times_e), statistics.median(times_c)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--size", type=int, default=300)
    parser.add_argument("--train-size", type=int, default=160)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--out", type=Path, default=HERE / "compile.md")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    load_before = os.getloadavg()[0]
    precision = default_precision("cpu")

    net = prepare_net(EffGraspNet(in_channels=4).eval())
    compiled_net = torch.compile(copy.deepcopy(net))
    x = torch.randn(1, 4, args.size, args.size)
    with torch.inference_mode():
        run_net(net, x, precision)
        start = time.perf_counter()
        run_net(compiled_net, x, precision)
        infer_first = time.perf_counter() - start
        infer_eager, infer_compiled = interleaved(lambda: run_net(net, x, precision),
                                                  lambda: run_net(compiled_net, x, precision), args.runs)

    train_net = prepare_net(EffGraspNet(in_channels=4).train())
    other = copy.deepcopy(train_net)
    compiled_train = torch.compile(other)
    optimisers = {id(train_net): torch.optim.Adam(train_net.parameters()),
                  id(compiled_train): torch.optim.Adam(other.parameters())}
    xb = to_channels_last(torch.randn(8, 4, args.train_size, args.train_size))
    targets = {k: torch.rand(8, 1, args.train_size, args.train_size) for k in MAP_KEYS}

    def step(model) -> None:
        optimiser = optimisers[id(model)]
        optimiser.zero_grad(set_to_none=True)
        with autocast("cpu", precision):
            out = model(xb)
        loss = sum(F.smooth_l1_loss(out[k].float(), targets[k]) for k in MAP_KEYS)
        loss.backward()
        optimiser.step()

    step(train_net)
    start = time.perf_counter()
    step(compiled_train)
    train_first = time.perf_counter() - start
    train_eager, train_compiled = interleaved(lambda: step(train_net), lambda: step(compiled_train),
                                              max(3, args.runs // 2))
    load_after = os.getloadavg()[0]

    infer_ratio, train_ratio = infer_eager / infer_compiled, train_eager / train_compiled
    keep = infer_ratio >= KEEP_IF or train_ratio >= KEEP_IF
    lines = [
        "## torch.compile on this CPU (`benchmarks/bench_compile.py`, not part of `make bench`)", "",
        f"EffGraspNet, {args.threads} threads, precision {precision}, channels_last; 1-minute load "
        f"{load_before:.2f} before, {load_after:.2f} after; torch {torch.__version__}.", "",
        "| what | eager | compiled | speed-up | first compiled call (compilation included) |",
        "|---|---|---|---|---|",
        f"| inference 1×4×{args.size}² | {infer_eager * 1e3:.0f} ms | {infer_compiled * 1e3:.0f} ms | "
        f"{infer_ratio:.2f}× | {infer_first:.0f} s |",
        f"| training step, batch 8, 4×{args.train_size}² | {train_eager:.2f} s | {train_compiled:.2f} s | "
        f"{train_ratio:.2f}× | {train_first:.0f} s |", "",
        (f"Verdict: at least {KEEP_IF}× faster, worth an option." if keep else
         f"Verdict: below the {KEEP_IF}× bar in both, so effgrasp does not offer `torch.compile` (the compile "
         "time alone buys many eager steps on a CPU)."),
    ]
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
