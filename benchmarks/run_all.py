"""``make bench``: run every benchmark's ``measure()`` and write ``benchmarks/RESULTS.md`` + ``results.json``.

    .venv/bin/python benchmarks/run_all.py [--only metric,data,shards,model,synth,core] [--out benchmarks]

Every bench script exposes ``measure() -> {name: figure}``, a figure being
``{"value", "unit", "spread", "reference_value", "ratio", "goal", "met", "runs", "note", ...}``: the median
over repeated runs, its spread (inter-quartile range unless the note says otherwise), the reference measured
in the same run and ``ratio`` against it (a speed-up reference / ours for times, ours / reference for rates).
This script only aggregates: it adds a header with the machine (CPU model from /proc/cpuinfo, cores, RAM,
load average before and after), the versions and the date, and writes both files (``results.json``:
``{figure name: figure, ..., "header": {...}, "errors": {suite: error}}``). A benchmark that raises is
recorded as failed (with its error) and the others still run.

Timings need a quiet machine (two cores are shared by everything that runs). Before each suite this script
waits (up to ``--max-wait`` seconds) for the 1-minute load average to fall below `QUIET_LOAD` (0.5) — the
previous suite's own load decays in a minute or two — and writes that load next to every figure of the
suite. A suite that starts above it has its figures marked ``valid: false`` (shown in RESULTS.md); when the
machine is busy at the very start the run is refused (exit 3) unless ``--allow-busy``. Run nothing else
(tests, other benchmarks, training) during ``make bench``.
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import json
import os
import platform
import re
import subprocess
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

QUIET_LOAD = 0.5  # 1-minute load average below which a timing is taken as valid

# name → (module, keyword arguments of its measure()) — sized so that the whole run stays under ~10 min.
SUITES: dict[str, tuple[str, dict]] = {
    "metric": ("bench_metric", {"rounds": 5}),
    "data": ("bench_data", {"passes": 3}),
    "shards": ("bench_shards", {"scenes": 60, "passes": 3}),
    "model": ("bench_model", {"threads": 2, "runs": 10}),
    "synth": ("bench_synth", {"scenes": 30, "trial_scenes": 8, "per_class": 5}),
    "core": ("bench_core", {}),
    "detector": ("bench_detector", {"threads": 2, "repeats": 20}),
    "int8": ("bench_int8", {"threads": 2, "runs": 10}),
    "detector-int8": ("bench_detector:measure_int8", {"threads": 2, "repeats": 20}),  # module:function when not measure()
    "gripper": ("bench_gripper", {"repeats": 200}),
    "app": ("bench_app", {"threads": 2, "repeats": 10}),
}
# EFFGRASP_BENCH_RUNS=N: every suite's runs / repeats / rounds / passes set to N (a check that the suites run,
# e.g. N=2; its figures are not timings to record).
REPEAT_KEYS = ("runs", "repeats", "rounds", "passes")

# What limits a figure when its goal is missed (from profiling this code base); printed in RESULTS.md next to
# a missed goal, followed by the top operators of a torch.profiler run made at bench time (`profile_top_ops`).
LIMITS = {
    "rectangle metric": (
        "`grasp_success` clips every prediction × ground-truth pair with `effgrasp.geometry.pairwise_polygon_iou`"
        ": hundreds of small ATen calls per image (sub, unsqueeze, select, where, mul: see the profile), i.e. "
        "per-op dispatch overhead (µs each) for ~25 polygon pairs, while the reference's raster work is small at "
        "300² (Cornell rectangles of a few hundred pixels, and its angle test skips most pairs); the metric calls "
        "it once per image. The fix lies in "
        "geometry/metrics (engineer \"core\"): clip all pairs of a batch in one call, or a NumPy path for small "
        "inputs."),
    "decode": (
        "`effgrasp.decoding.decode` (engineer \"core\"): per the profile below, the max-pool NMS "
        "(aten::maximum), the separable blur as matrix products (bmm) and the peak gathering (index, nonzero, "
        "copies) on full 300² maps; the reference is scipy's C gaussian_filter + peak_local_max on the same maps."),
    "EffGraspNet GFLOP/s": (
        "mkldnn convolutions with few channels on large maps, and the memory-bound ops between them "
        "(concatenation, PixelShuffle, attention multiplies, batch norm), whose arithmetic intensity is far "
        "below a 2048² matmul's."),
    "synthetic scenes": (
        "a scene costs several render floors: cProfile of `effgrasp.synth.generate_scenes` (below) puts most "
        "of the time in the analytic grasp labelling (`analytic_check`, `_sample_band`: NumPy), then the "
        "TinyRenderer frame and the physics settling. `effgrasp.synth` belongs to the synthetic-data engineer."),
    "simulated grasp trial": "pybullet stepping of the gripper closing and lifting (`effgrasp.synth.trials`).",
    "detector effgrasp_lite torch end to end": (
        "the network: eager PyTorch fp32 takes ~85 % of the frame (see its `net` row); on this CPU without "
        "bf16 units `runtime=onnxruntime` (its own row) runs the fp32 net 1.03-1.35× faster (hour to hour) and "
        "meets the budget. Preprocessing (5 ms: hole-aware resampling instead of inpainting the whole frame) "
        "and decoding (8 ms at batch 1) are the rest."),
    "detector EffGraspNet torch end to end": (
        "the network alone is ~2.5× the budget (its `net` row, 31 GMACs at ~100 GFLOP/s fp32 here): the 250 ms "
        "budget assumed bf16 matrix units (AMX), "
        "which a CPU like this one lacks (bf16 is emulated and 2.6× slower, see the model rows). Nothing outside the "
        "network costs more than 10 ms."),
    "detector EffGraspNet onnxruntime end to end": (
        "as for the torch runtime: the fp32 network is the frame's cost on a CPU without bf16 units."),
}
# The shard loader's rows (one per source kind): the item's own work, not the reading, limits them (read 0.35 ms
# of 7-12 ms, the stages row). The generated scenes carry ~300 labelled grasps each (real Jacquard tens), so the
# Gaussian encoder (one scatter per grasp's pixels) is half an item; the random affine + photometric
# augmentation (albumentations, rgb and depth at 300²) 3-5 ms on any source.
_SHARD_LIMIT = ("the item's work after the read (row 'shard item stages': read ~0.3 ms, augment 3-5 ms, network "
                "input ~0.5 ms, Gaussian targets 2.5 ms on real Jacquard and 4-6 ms on the generated scenes, whose "
                "~300 grasps a scene are ~10x Jacquard's; the range spans the two AMD EPYC hosts measured), plus "
                "~1 ms of litdata's per-item cost; the file reader's cached pass does the same work. More loader "
                "processes (`data.num_workers`, one a core) scale it; a faster augmentation is the next lever.")
for _source in ("synthetic 1024²", "real Jacquard"):
    for _row in ("shards, first epoch", "shards, later epochs"):
        LIMITS[f"loader {_source}: {_row}"] = _SHARD_LIMIT


def _profile_table(fn, calls: int = 3, rows: int = 6) -> str:
    from torch.profiler import profile

    fn()
    with profile() as prof:
        for _ in range(calls):
            fn()
    table = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)
    return "\n".join(line for line in table.splitlines() if line.strip() and not line.startswith("-"))


def profile_top_ops(name: str) -> str | None:
    """A torch.profiler table (top operators by self CPU time) of the code behind figure ``name``."""
    import torch

    torch.set_num_threads(1)
    if name == "rectangle metric":
        import bench_metric
        import numpy as np

        gts = bench_metric.cornell_polygons(bench_metric.DEFAULT_ROOT)[:10]
        rng = np.random.default_rng(0)
        preds = [bench_metric.perturbed_predictions(g, rng) for g in gts]
        from effgrasp.metrics import grasp_success

        return _profile_table(lambda: [grasp_success(p, g) for p, g in zip(preds, gts, strict=True)])
    if name == "decode":
        from effgrasp.decoding import decode

        maps = {k: torch.rand(8, 1, 300, 300, generator=torch.Generator().manual_seed(0))
                for k in ("q", "cos", "sin", "width")}
        return _profile_table(lambda: decode(maps, k=5))
    if name == "EffGraspNet GFLOP/s":
        from effgrasp.models.effgrasp import EffGraspNet

        torch.set_num_threads(2)
        net, x = EffGraspNet(in_channels=4).eval(), torch.randn(1, 4, 300, 300)

        def forward() -> None:
            with torch.inference_mode():
                net(x)

        return _profile_table(forward)
    if name == "synthetic scenes":
        import cProfile
        import io
        import pstats
        import tempfile

        from effgrasp.synth.generate import generate_scenes

        profiler = cProfile.Profile()
        with tempfile.TemporaryDirectory() as out:
            profiler.enable()
            generate_scenes(out, 4, res=300, seed=123, objects="test", progress=False)
            profiler.disable()
        text = io.StringIO()
        pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(6)
        return "\n".join(line for line in text.getvalue().splitlines() if line.strip()
                         and not line.startswith(("   Ordered", "   List reduced")))
    return None


def wait_for_quiet(max_wait: float, poll: float = 5.0) -> float:
    """Wait until the 1-minute load average is below `QUIET_LOAD` (at most ``max_wait`` s); return it."""
    deadline = time.monotonic() + max_wait
    load = round(os.getloadavg()[0], 2)  # rounded before the test: the figure written is the one compared
    while load >= QUIET_LOAD and time.monotonic() < deadline:
        time.sleep(poll)
        load = round(os.getloadavg()[0], 2)
    return load


def cpu_flags() -> str:
    """The CPU's vector/matrix extensions that matter for the precision policy (from /proc/cpuinfo)."""
    from effgrasp.precision import cpu_info

    flags = cpu_info().get("flags", "").split()
    if not flags:
        return ""
    wanted = [f for f in flags if f.startswith(("avx512", "amx")) or f in ("avx2", "avx_vnni")]
    return " ".join(wanted) + ("" if any("bf16" in f for f in flags) else " (no bf16 instructions)")


def cpu_generation() -> str:
    """``family F model M stepping S`` from /proc/cpuinfo: the model name alone ("AMD EPYC") hides which
    generation a cloud host is, and two of them differ by ~1.5× in these benchmarks."""
    from effgrasp.precision import cpu_info

    info = cpu_info()
    return " ".join(f"{k.replace('cpu ', '')} {info[k]}" for k in ("cpu family", "model", "stepping") if k in info)


def ram_gib() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                return round(int(line.split()[1]) / 2**20, 1)
    except OSError:
        pass
    return None


def versions() -> dict[str, str]:
    found = {"python": platform.python_version()}
    for name, module in (("torch", "torch"), ("numpy", "numpy"), ("opencv", "cv2"), ("onnxruntime", "onnxruntime"),
                         ("lightning", "lightning"), ("scipy", "scipy"), ("scikit-image", "skimage")):
        try:
            found[name] = importlib.import_module(module).__version__
        except Exception:  # noqa: BLE001 - a missing optional package is reported, not fatal
            found[name] = "not installed"
    try:
        from importlib.metadata import version

        found["pybullet"] = version("pybullet")
    except Exception:  # noqa: BLE001
        found["pybullet"] = "not installed"
    return found


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              timeout=10).stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def core_figures_from_cli() -> dict[str, dict]:
    """Fallback while ``bench_core.py`` has no ``measure()``: the rows its CLI prints (value, unit, note)."""
    done = subprocess.run([sys.executable, str(HERE / "bench_core.py")], capture_output=True, text=True,
                          timeout=600, cwd=REPO)
    lines = done.stdout.splitlines()
    start = next((k + 1 for k, line in enumerate(lines) if line.startswith("what ")), len(lines))
    figures = {}
    for line in lines[start:]:
        parts = re.split(r"\s{2,}", line.strip(), maxsplit=2)
        if len(parts) < 2:
            continue
        number = re.match(r"([-+\d.,eE]+)\s*(.*)", parts[1])
        value = float(number.group(1).replace(",", "")) if number else None
        note = parts[2] if len(parts) > 2 else ""
        figures[f"core: {parts[0]}"] = {
            "value": value, "unit": number.group(2) if number else parts[1], "spread": None, "reference_value": None,
            "ratio": None, "goal": goal.group(1) if (goal := re.search(r"goal ([^:]+)", note)) else None,
            "met": False if "MISSED" in note else (True if "met" in note else None),
            "runs": None, "note": "from the bench_core.py CLI (it has no measure() yet; median of its repeats)"
            + (f": {note}" if note else "")}
    return figures


def run_suite(name: str) -> tuple[dict[str, dict], float, str | None]:
    """``(figures, seconds, error)`` of one suite."""
    module_name, kwargs = SUITES[name]
    module_name, _, function = module_name.partition(":")
    if os.environ.get("EFFGRASP_BENCH_RUNS"):
        kwargs = {key: int(os.environ["EFFGRASP_BENCH_RUNS"]) if key in REPEAT_KEYS else value
                  for key, value in kwargs.items()}
    started = time.perf_counter()
    try:
        module = importlib.import_module(module_name)
        if function:
            figures = getattr(module, function)(**kwargs)
        elif hasattr(module, "measure"):
            figures = module.measure(**kwargs)
        elif name == "core":
            figures = core_figures_from_cli()
        else:
            raise AttributeError(f"{module_name}.py has no measure()")
        return figures, time.perf_counter() - started, None
    except Exception as err:  # noqa: BLE001 - one broken benchmark must not hide the others
        traceback.print_exc()
        return {}, time.perf_counter() - started, f"{type(err).__name__}: {err}"


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}g}" if abs(value) < 1e4 else f"{value:,.0f}"
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v, digits) for v in value) + "]"
    return str(value)


def markdown(results: dict) -> str:
    head = results["header"]
    invalid = [name for name, fig in results["figures"].items() if fig.get("valid") is False]
    lines = ["# Benchmark results", "",
             f"Written by `make bench` (`benchmarks/run_all.py`) on {head['date']}, commit `{head['commit'][:12]}`.", "",
             f"- machine: {head['cpu']}"
             + (f" ({head['cpu_generation']})" if head.get("cpu_generation") else "")
             + f", {head['cores']} cores, {head['ram_gib']} GiB RAM"
             + (f", CPU flags: {head['cpu_flags']}" if head.get("cpu_flags") else ""),
             f"- load average (1 / 5 / 15 min) before: {head['load_before']}, after: {head['load_after']}; each "
             f"suite started once the 1-minute load was below {QUIET_LOAD} (column `load`); "
             + (f"**{len(invalid)} figures were taken above it and are marked invalid**"
                if invalid else "every figure was taken on a quiet machine"),
             "- versions: " + ", ".join(f"{k} {v}" for k, v in head["versions"].items()),
             f"- total time: {head['seconds']:.0f} s ("
             + ", ".join(f"{k} {v:.0f} s" for k, v in head["suite_seconds"].items()) + ")",
             *([f"- {head['rerun']}"] if head.get("rerun") else []), "",
             "Value = median over the runs; spread = inter-quartile range of the runs (same unit); ratio = "
             "reference / ours for times (a speed-up), ours / reference for rates.", "",
             "| figure | value | unit | spread | reference | ratio | goal | met | runs | load |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, fig in results["figures"].items():
        load = _fmt(fig.get("load")) + ("" if fig.get("valid", True) else " (invalid)")
        lines.append(f"| {name} | {_fmt(fig.get('value'))} | {fig.get('unit', '')} | {_fmt(fig.get('spread'), 2)} "
                     f"| {_fmt(fig.get('reference_value'))} | {_fmt(fig.get('ratio'))} | {fig.get('goal') or '–'} "
                     f"| {_fmt(fig.get('met'))} | {_fmt(fig.get('runs'))} | {load} |")
    lines += ["", "## Notes", ""]
    for name, fig in results["figures"].items():
        if fig.get("note"):
            lines.append(f"- **{name}**: {fig['note']}")
    missed = [name for name, fig in results["figures"].items() if fig.get("met") is False]
    if missed:
        lines += ["", "## Goals missed and what limits them", ""]
        for name in missed:
            lines.append(f"- **{name}**: {LIMITS.get(name, 'not analysed yet')}")
            if results["profiles"].get(name):
                lines += ["", "  ```", *("  " + row for row in results["profiles"][name].splitlines()), "  ```"]
    compile_notes = HERE / "compile.md"
    if compile_notes.is_file():  # written by bench_compile.py (minutes of compilation: not part of make bench)
        lines += ["", compile_notes.read_text().strip()]
    if results["errors"]:
        lines += ["", "## Benchmarks that failed", ""]
        lines += [f"- `{suite}`: {error}" for suite, error in results["errors"].items()]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default=",".join(SUITES), help="comma-separated suites: " + ", ".join(SUITES))
    parser.add_argument("--out", type=Path, default=HERE)
    parser.add_argument("--max-wait", type=float, default=240.0,
                        help=f"seconds to wait before each suite for the 1-min load to fall below {QUIET_LOAD}")
    parser.add_argument("--allow-busy", action="store_true",
                        help="measure even when the machine is busy at the start (figures marked invalid)")
    parser.add_argument("--render-only", action="store_true",
                        help="rewrite RESULTS.md from the existing results.json without measuring")
    args = parser.parse_args()
    if args.render_only:
        flat = json.loads((args.out / "results.json").read_text())
        meta = ("header", "errors", "profiles")
        results = {key: flat.get(key, {}) for key in meta}
        results["figures"] = {key: value for key, value in flat.items() if key not in meta}
        (args.out / "RESULTS.md").write_text(markdown(results))
        return
    from effgrasp.precision import cpu_model

    started = time.perf_counter()
    start_load = wait_for_quiet(args.max_wait)
    if start_load >= QUIET_LOAD and not args.allow_busy:
        print(f"run_all: error: 1-minute load average {start_load} >= {QUIET_LOAD} after waiting "
              f"{args.max_wait:.0f} s: something else is running; stop it (or pass --allow-busy to mark the "
              "figures invalid)", file=sys.stderr)
        sys.exit(3)
    header = {"date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"), "commit": git_commit(),
              "cpu": cpu_model(), "cores": os.cpu_count(), "ram_gib": ram_gib(), "versions": versions(),
              "load_before": [round(v, 2) for v in os.getloadavg()], "suite_seconds": {},
              "cpu_flags": cpu_flags(), "cpu_generation": cpu_generation()}
    figures: dict[str, dict] = {}
    errors: dict[str, str] = {}
    for name in [n.strip() for n in args.only.split(",") if n.strip()]:
        load = wait_for_quiet(args.max_wait)
        print(f"== {name} (1-min load {load})", flush=True)
        suite, seconds, error = run_suite(name)
        header["suite_seconds"][name] = round(seconds, 1)
        for key, fig in suite.items():
            if key in figures:  # two suites measure a figure of the same name: keep both, apart
                key = f"{name}: {key}"
            figures[key] = {**fig, "suite": name, "load": load, "valid": load < QUIET_LOAD}
            print(f"   {key}: {_fmt(fig.get('value'))} {fig.get('unit', '')} (ratio {_fmt(fig.get('ratio'))}, "
                  f"goal {fig.get('goal') or '–'}, met {_fmt(fig.get('met'))})", flush=True)
        if error:
            errors[name] = error
    profiles = {}
    for name in [n for n, fig in figures.items() if fig.get("met") is False]:
        try:
            profiles[name] = profile_top_ops(name)
        except Exception as err:  # noqa: BLE001 - a profile is a note, not a figure
            profiles[name] = f"profiling failed: {type(err).__name__}: {err}"
    header["load_after"] = [round(v, 2) for v in os.getloadavg()]
    header["seconds"] = time.perf_counter() - started
    results = {"header": header, "figures": figures, "errors": errors, "profiles": profiles}
    args.out.mkdir(parents=True, exist_ok=True)
    # results.json: {figure name: figure, ...} plus the "header" and "errors" entries
    flat = {"header": header, "errors": errors, "profiles": profiles, **figures}
    (args.out / "results.json").write_text(json.dumps(flat, indent=2, default=float) + "\n")
    (args.out / "RESULTS.md").write_text(markdown(results))
    print(f"wrote {args.out / 'RESULTS.md'} and {args.out / 'results.json'} in {header['seconds']:.0f} s")


if __name__ == "__main__":
    main()
