"""Benchmark EffGraspNet against GR-ConvNet and GG-CNN2 on the CPU: size, MACs, latency, training speed.

Run: ``.venv/bin/python benchmarks/bench_model.py [--threads 2] [--runs 20] [--profile]``

Prints one Markdown table with, per network and input (1×4×300² RGB-D and 1×1×300² depth):
parameters, GMACs (``torch.utils.flop_counter.FlopCounterMode``; MACs = FLOPs / 2), eager latency in
NCHW and channels_last and ONNX Runtime latency (median and inter-quartile range over ``--runs`` runs
after warm-up, in ms), achieved GFLOP/s (2·MACs / median latency of the fastest backend) and that as a
fraction of a float32 2048×2048 matmul timed in the same interleaved rounds, and training images/s (batch 8, one
Adam step on a Smooth L1 loss, 300², 4 input channels). Then it states whether the issue's goals hold:
EffGraspNet ≥ 60 % of the matmul GFLOP/s, and EffGraspNet no slower than GR-ConvNet at the same input.
``--profile`` adds a torch.profiler table of EffGraspNet's most expensive operators.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F
from torch.utils.flop_counter import FlopCounterMode

from effgrasp.models.baselines import GGCNN2, GRConvNet
from effgrasp.models.effgrasp import EffGraspNet, count_parameters, effgrasp_lite
from effgrasp.representation import MAP_KEYS


def time_ms(fn: Callable[[], object], runs: int, warmup: int = 3) -> tuple[float, float]:
    """Median and inter-quartile range (ms) of ``runs`` calls of ``fn`` after ``warmup`` calls."""
    return interleaved_ms({"fn": fn}, runs, warmup)["fn"]


def interleaved_ms(
    fns: dict[str, Callable[[], object]], runs: int, warmup: int = 3
) -> dict[str, tuple[float, float]]:
    """Median and IQR (ms) per callable, timed in ``runs`` rounds that call each callable once.

    Interleaving makes the comparison fair when other processes share the cores: every candidate (and
    the matmul reference) sees the same background load.
    """
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    samples: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(runs):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            samples[name].append((time.perf_counter() - start) * 1e3)
    result = {}
    for name, values in samples.items():
        q1, _, q3 = statistics.quantiles(values, n=4)
        result[name] = (statistics.median(values), q3 - q1)
    return result


def matmul_fn(n: int) -> Callable[[], torch.Tensor]:
    """A float32 n×n @ n×n product (2 n³ FLOPs)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    return lambda: a @ b


def count_gmacs(model: nn.Module, x: torch.Tensor) -> float:
    """Multiply-accumulates of one forward pass, in units of 10⁹ (FlopCounterMode FLOPs / 2)."""
    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        model(x)
    return counter.get_total_flops() / 2e9


def eager_fn(model: nn.Module, x: torch.Tensor, channels_last: bool) -> Callable[[], object]:
    """Inference-mode forward of ``model`` (its own copy in the requested memory format)."""
    import copy

    fmt = torch.channels_last if channels_last else torch.contiguous_format
    model = copy.deepcopy(model).to(memory_format=fmt).eval()
    x = x.contiguous(memory_format=fmt)

    def run() -> object:
        with torch.inference_mode():
            return model(x)

    return run


def onnx_fn(model: nn.Module, x: torch.Tensor, threads: int) -> tuple[Callable[[], object], float]:
    """ONNX Runtime forward of ``model`` in the session the detector runs (`effgrasp.sessions.onnx_session`:
    the same export, options and no spinning threads), and its max |ort - eager| on ``x``."""
    from effgrasp.sessions import onnx_session

    session = onnx_session(model, x.shape[1], x.shape[-1], threads)
    feed = {"image": x.numpy()}
    ort_out = session.run(list(MAP_KEYS), feed)
    with torch.inference_mode():
        eager_out = model(x)
    error = max(float(np.abs(o - eager_out[k].numpy()).max()) for o, k in zip(ort_out, MAP_KEYS, strict=True))
    return (lambda: session.run(list(MAP_KEYS), feed)), error


def train_images_per_second(model: nn.Module, in_channels: int, batch: int, size: int, steps: int) -> float:
    """Images/s of full training steps (forward, Smooth L1 on the four maps, backward, Adam step)."""
    model.train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    x = torch.randn(batch, in_channels, size, size)
    targets = {k: torch.rand(batch, 1, size, size) for k in MAP_KEYS}

    def step() -> None:
        optimizer.zero_grad(set_to_none=True)
        out = model(x)
        loss = sum(F.smooth_l1_loss(out[k], targets[k]) for k in MAP_KEYS)
        loss.backward()
        optimizer.step()

    median, _ = time_ms(step, steps, warmup=1)
    model.eval()
    return batch / (median * 1e-3)


def profile_effgrasp(size: int) -> None:
    from torch.profiler import ProfilerActivity, profile

    model = EffGraspNet(in_channels=4).eval()
    x = torch.randn(1, 4, size, size)
    with torch.inference_mode():
        model(x)
        with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
            for _ in range(3):
                model(x)
    print(f"\n### torch.profiler: EffGraspNet 1×4×{size}², NCHW eager, 3 runs\n")
    print(prof.key_averages(group_by_input_shape=True).table(sort_by="self_cpu_time_total", row_limit=15))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--runs", type=int, default=20, help="timed runs per latency figure (>= 20)")
    parser.add_argument("--size", type=int, default=300)
    parser.add_argument("--train-batch", type=int, default=8)
    parser.add_argument("--train-steps", type=int, default=3)
    parser.add_argument("--no-onnx", action="store_true")
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    factories: dict[str, Callable[[int], nn.Module]] = {
        "EffGraspNet": lambda c: EffGraspNet(in_channels=c),
        "GR-ConvNet": lambda c: GRConvNet(in_channels=c),
        "GG-CNN2": lambda c: GGCNN2(in_channels=c),
        "EffGraspNet-lite (0.25)": lambda c: effgrasp_lite(in_channels=c),
    }
    print(f"torch {torch.__version__}, {args.threads} threads, input {args.size}²\n", flush=True)
    matmul = matmul_fn(2048)
    matmul_gflop = 2 * 2048**3 / 1e9

    rows, best_ms, references = [], {}, {}
    for in_channels in (4, 1):
        x = torch.randn(1, in_channels, args.size, args.size)
        models = {name: make(in_channels).eval() for name, make in factories.items()}
        fns: dict[str, Callable[[], object]] = {"matmul": matmul}
        ort_error = {}
        for name, model in models.items():
            fns[f"{name}/nchw"] = eager_fn(model, x, channels_last=False)
            fns[f"{name}/nhwc"] = eager_fn(model, x, channels_last=True)
            if not args.no_onnx:
                fns[f"{name}/ort"], ort_error[name] = onnx_fn(model, x, args.threads)
        times = interleaved_ms(fns, args.runs)
        reference = matmul_gflop / (times["matmul"][0] * 1e-3)
        references[in_channels] = reference
        nan = (float("nan"), float("nan"))
        for name, model in models.items():
            gmacs = count_gmacs(model, x)
            nchw, nhwc = times[f"{name}/nchw"], times[f"{name}/nhwc"]
            ort_ms = times.get(f"{name}/ort", nan)
            fastest = min(v for v in (nchw[0], nhwc[0], ort_ms[0]) if v == v)
            best_ms[(name, in_channels)] = {
                "nchw": nchw[0],
                "nhwc": nhwc[0],
                "ort": ort_ms[0],
                "best": fastest,
            }
            gflops = 2 * gmacs / (fastest * 1e-3)
            train = "–"
            if in_channels == 4:
                ips = train_images_per_second(
                    factories[name](4), 4, args.train_batch, args.size, args.train_steps
                )
                train = f"{ips:.1f}"
            rows.append(
                f"| {name} | 1×{in_channels}×{args.size}² | {count_parameters(model) / 1e6:.3f} M | {gmacs:.2f} "
                f"| {nchw[0]:.1f} ± {nchw[1]:.1f} | {nhwc[0]:.1f} ± {nhwc[1]:.1f} "
                f"| {ort_ms[0]:.1f} ± {ort_ms[1]:.1f} | {ort_error.get(name, float('nan')):.1e} "
                f"| {gflops:.1f} | {gflops / reference:.0%} | {train} |"
            )
        print(
            f"{in_channels}-channel input done; matmul {reference:.1f} GFLOP/s in the same rounds", flush=True
        )

    print(
        "\n| network | input | params | GMACs | eager NCHW ms (median ± IQR) | eager channels_last ms "
        "| ONNX Runtime ms | ORT max abs err | GFLOP/s (fastest) | of matmul | train img/s (b=8) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))

    print("\n### Goals")
    for in_channels in (4, 1):
        eff, gr = best_ms[("EffGraspNet", in_channels)], best_ms[("GR-ConvNet", in_channels)]
        x = torch.randn(1, in_channels, args.size, args.size)
        reference = references[in_channels]
        gflops = 2 * count_gmacs(EffGraspNet(in_channels=in_channels).eval(), x) / (eff["best"] * 1e-3)
        print(
            f"- 1×{in_channels}×{args.size}²: EffGraspNet {gflops:.1f} GFLOP/s = {gflops / reference:.0%} of "
            f"matmul (goal ≥ 60 %: {'met' if gflops >= 0.6 * reference else 'NOT met'}); fastest backend "
            f"{eff['best']:.1f} ms vs GR-ConvNet {gr['best']:.1f} ms, same-backend ratios "
            + ", ".join(f"{b} {eff[b] / gr[b]:.2f}×" for b in ("nchw", "nhwc", "ort") if eff[b] == eff[b])
            + f" (goal ≤ 1: {'met' if eff['best'] <= gr['best'] else 'NOT met'})"
        )
    if args.profile:
        profile_effgrasp(args.size)


if __name__ == "__main__":
    main()


# --- the run_all figures -------------------------------------------------------------------------------

RUN_ALL_MODELS: dict[str, Callable[[int], nn.Module]] = {
    "EffGraspNet": lambda c: EffGraspNet(in_channels=c),
    "GR-ConvNet": lambda c: GRConvNet(in_channels=c),
    "GG-CNN2": lambda c: GGCNN2(in_channels=c),
}
GOAL_MATMUL_FRACTION = 0.6
GOAL_TRAIN_SPEEDUP = 4.0


def default_fn(model: nn.Module, x: torch.Tensor, precision: str | None) -> Callable[[], object]:
    """Inference-mode forward the way effgrasp runs a net (`effgrasp.precision.run_net`: channels_last,
    ``precision``; None = this hardware's default), on the model's own copy."""
    import copy

    from effgrasp.precision import prepare_net, run_net

    model = prepare_net(copy.deepcopy(model).eval())

    def run() -> object:
        with torch.inference_mode():
            return run_net(model, x, precision)

    return run


def training_figures(name: str, precision: str, channels_last: bool, batch: int = 8, size: int = 300,
                     steps: int = 3, threads: int = 2) -> dict[str, float]:
    """Images/s and peak RSS of ``steps`` timed Lightning training steps (after 2 untimed) of
    ``GraspModule(net)`` at ``trainer.precision=precision`` on random batches (B, 4, size, size); run in a
    fresh process so that ``ru_maxrss`` is this loop's. This is `effgrasp-train`'s step: the module's
    forward, the Smooth L1 loss in fp32, backward and Adam, under Lightning's precision plugin."""
    import resource

    import lightning as L
    from torch.utils.data import DataLoader, Dataset

    from effgrasp.module import GraspModule

    torch.set_num_threads(threads)
    warmup = 2

    class RandomBatches(Dataset):
        def __len__(self) -> int:
            return batch * (steps + warmup)

        def __getitem__(self, index: int) -> dict:
            g = torch.Generator().manual_seed(index)
            item = {"image": torch.randn(4, size, size, generator=g)}
            item.update({k: torch.rand(1, size, size, generator=g) for k in MAP_KEYS})
            return item

    class StepTimer(L.Callback):
        def __init__(self) -> None:
            self.times: list[float] = []

        def on_train_batch_start(self, *args) -> None:
            self.start = time.perf_counter()

        def on_train_batch_end(self, *args) -> None:
            self.times.append(time.perf_counter() - self.start)

    torch.manual_seed(0)
    module = GraspModule(RUN_ALL_MODELS[name](4), optimizer=lambda params: torch.optim.Adam(params, lr=1e-3),
                         channels_last=channels_last)
    timer = StepTimer()
    trainer = L.Trainer(accelerator="cpu", devices=1, max_steps=steps + warmup, logger=False, precision=precision,
                        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                        limit_val_batches=0, callbacks=[timer])
    before_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    trainer.fit(module, DataLoader(RandomBatches(), batch_size=batch))
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    per_step = np.asarray(timer.times[warmup:])
    ips = batch / per_step
    return {"images_per_s": float(np.median(ips)), "spread": float(np.subtract(*np.percentile(ips, [75, 25]))),
            "runs": len(per_step), "peak_rss_mib": peak_kib / 1024, "before_fit_rss_mib": before_kib / 1024}


def _figure(value: float, unit: str, note: str, runs: int, spread: float | None = None,
            reference: float | None = None, ratio: float | None = None, goal: str | None = None,
            met: bool | None = None) -> dict:
    return {"value": value, "unit": unit, "spread": spread, "reference_value": reference, "ratio": ratio,
            "runs": runs, "goal": goal, "met": met, "note": note}


def measure(threads: int = 2, runs: int = 10, size: int = 300, train_steps: int = 3,
            bf16_train_steps: int = 2) -> dict[str, dict]:
    """The precision table of `make bench` for EffGraspNet, GR-ConvNet and GG-CNN2 at 4×size².

    - Inference latency at 1×4×size²: fp32 eager NCHW (the way GR-ConvNet and GG-CNN ship), effgrasp's
      default (`run_net`: channels_last + this hardware's default precision), bf16 autocast forced (when
      it is not the default, to show what it costs here) and ONNX Runtime (fp32), in interleaved rounds;
      GFLOP/s of the fastest backend against a 2048² fp32 matmul timed in the same rounds.
    - Training images/s at batch 8 (Lightning steps, each configuration in a fresh process): fp32 NCHW
      (before the precision policy), ``trainer.precision=32`` with channels_last, the default precision
      (skipped when it is 32-true: the same configuration), and bf16-mixed forced for EffGraspNet when it
      is not the default; ratios against fp32 NCHW of the same net.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from effgrasp.precision import cpu_has_bf16_matmul, default_precision

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    default = default_precision("cpu")
    hardware = ("CPU with bf16 matrix instructions" if cpu_has_bf16_matmul()
                else "CPU without bf16 matrix instructions")
    x = torch.randn(1, 4, size, size)
    models = {name: make(4).eval() for name, make in RUN_ALL_MODELS.items()}
    fns: dict[str, Callable[[], object]] = {"matmul": matmul_fn(2048)}
    ort_error = {}
    backends = [("fp32", "fp32 eager"), ("default", f"default eager ({default}, channels_last)")]
    if default != "bf16-mixed":
        backends.append(("bf16", "bf16-mixed eager (forced, channels_last)"))
    backends.append(("ort", "ONNX Runtime (fp32)"))
    for name, model in models.items():
        fns[f"{name}/fp32"] = eager_fn(model, x, channels_last=False)
        fns[f"{name}/default"] = default_fn(model, x, None)
        if default != "bf16-mixed":
            fns[f"{name}/bf16"] = default_fn(model, x, "bf16-mixed")
        fns[f"{name}/ort"], ort_error[name] = onnx_fn(model, x, threads)
    times = interleaved_ms(fns, runs)
    matmul_gflops = 2 * 2048**3 / 1e9 / (times["matmul"][0] * 1e-3)
    gr_fp32 = times["GR-ConvNet/fp32"][0]
    figures: dict[str, dict] = {}
    for name, model in models.items():
        gmacs = count_gmacs(model, x)
        fp32 = times[f"{name}/fp32"][0]
        for backend, label in backends:
            median, iqr = times[f"{name}/{backend}"]
            note = f"1×4×{size}², {threads} threads, {gmacs:.2f} GMACs, {hardware}"
            if backend != "fp32":
                note += "; reference = fp32 eager NCHW of the same net, same rounds"
            if backend == "ort":
                note += f"; ORT max |err| vs eager {ort_error[name]:.1e}"
            goal = met = None
            if name == "EffGraspNet" and backend == "default":
                goal, met = "<= GR-ConvNet fp32 eager", median <= gr_fp32
                note += f"; GR-ConvNet fp32 eager {gr_fp32:.0f} ms in the same rounds"
            figures[f"{name} latency {label}"] = _figure(
                median, "ms", note, runs, iqr, None if backend == "fp32" else fp32,
                None if backend == "fp32" else fp32 / median, goal, met)
        best = min((b for b, _ in backends), key=lambda b: times[f"{name}/{b}"][0])
        gflops = 2 * gmacs / (times[f"{name}/{best}"][0] * 1e-3)
        is_eff = name == "EffGraspNet"
        figures[f"{name} GFLOP/s"] = _figure(
            gflops, "GFLOP/s", f"fastest backend: {best}; reference = fp32 2048² matmul, same rounds", runs,
            reference=matmul_gflops, ratio=gflops / matmul_gflops,
            goal=">= 60 % of matmul" if is_eff else None,
            met=gflops / matmul_gflops >= GOAL_MATMUL_FRACTION if is_eff else None)

    configs = [("fp32 NCHW", "32-true", False), ("trainer.precision=32 (channels_last)", "32-true", True)]
    if default != "32-true":
        configs.append((f"default ({default}, channels_last)", default, True))
    context = multiprocessing.get_context("spawn")
    for name in models:
        rates = {}
        extra = [("bf16-mixed forced (channels_last)", "bf16-mixed", True)] if (
            name == "EffGraspNet" and default != "bf16-mixed") else []
        for label, precision, channels_last in configs + extra:
            steps = bf16_train_steps if label.startswith("bf16") else train_steps
            with ProcessPoolExecutor(1, mp_context=context) as pool:
                train = pool.submit(training_figures, name, precision, channels_last, 8, size, steps,
                                    threads).result()
            rates[label] = train["images_per_s"]
            base = rates["fp32 NCHW"]
            is_default = precision == default and channels_last
            goal = met = None
            if name == "EffGraspNet" and is_default:
                goal, met = f">= {GOAL_TRAIN_SPEEDUP:g}x trainer.precision=32", (
                    train["images_per_s"] / rates["trainer.precision=32 (channels_last)"] >= GOAL_TRAIN_SPEEDUP)
            figures[f"{name} training {label}"] = _figure(
                train["images_per_s"], "images/s", (
                    f"Lightning steps of GraspModule({name}), batch 8, 4×{size}², Adam, {threads} threads, "
                    f"{hardware}" + ("; this is the default here" if is_default else "")
                    + f"; peak RSS {train['peak_rss_mib']:.0f} MiB"),
                train["runs"], train["spread"], None if label == "fp32 NCHW" else base,
                None if label == "fp32 NCHW" else train["images_per_s"] / base, goal, met)
    return figures
