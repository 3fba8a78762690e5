"""``make reproduce-mini``: the paper's ablation and T sweep on a CPU, sized so that paired tests resolve 3 points.

    python -m experiments.reproduce_mini [--out outputs/reproduce-mini] [--sources synthetic[,cornell]]
                                         [--cornell-root ../shared/data/cornell] [--jobs 2]
                                         [--experiments ablation,scale_factor] [--ablation-seeds 4]
                                         [--scale-seeds 2] [--test-scenes 1000]

The same ``conf/experiment/{ablation,scale_factor}.yaml`` sweeps as the full reproduction, with
command-line overrides only (:data:`MINI`, :data:`SOURCES`, :data:`SEEDS`):

- model ``effgrasp_lite`` (EffGraspNet at width ¼, the same GGR / RFBM / MDAFN switches) at 96² input,
  batch 8, the default precision of the machine, a fixed number of epochs per source;
- ablation: the four settings × seeds 0-3 (16 runs per source);
- T sweep: T ∈ {4, 8, 16, 32, 64} × both σ modes (the full grid) × seeds 0, 1 on one fold instead of five
  folds (20 runs per source; :func:`planned_jobs` gives the job list, and the tables must hold every job).

Data sources (each run selects its checkpoint on its val part and reports test top-1 of that checkpoint):

- ``synthetic`` (the default): built-in scenes rendered at 96 px (:data:`SYNTH_SCENES`), train objects for
  train/val and 1000 scenes of the unseen ``random_urdfs`` test objects for test, the same for every run;
- ``cornell`` (``--sources synthetic,cornell``): the Cornell images at ``--cornell-root`` (the 50 shared ones
  here), split object-wise (fold 0 of 5 by object run: test objects are never trained on), label-free crop.

Why these sizes (:func:`sizing_lines`, written to ``<out>/sizing.md``): every run writes ``predictions.csv``, so
each ablation setting is compared with ``all``, and each (T, σ) with T = 16 px, image by image on the same test
scenes (`experiments.tables`: exact McNemar test, Newcombe interval, Holm's correction). Such a test needs
about ``(z √ψ + z_β √(ψ − δ²))² / δ²`` image pairs to see a difference δ (Connor 1987), where ψ is the
fraction of images that only one of the two gets right; for δ = 3 points and ψ up to 0.15 that is 1300 pairs at
5 % and 2200 at 5 %/9 (Holm over the nine T settings). Test scenes are cheap (rendering and evaluating one
costs well under a second), training runs are not: 1000 test scenes × 4 seeds (ablation, 4000 pairs) and × 2
seeds (T sweep, 2000 pairs) resolve 2-3 points within the budget, where the former 40 scenes × 3 seeds (120
pairs) could not resolve 10. Cornell's 50 images cannot resolve less than about 10 points at any affordable
number of seeds, so it is off by default.

Jobs run in parallel through Hydra's joblib launcher (``--jobs`` processes, one thread each). A safety
``trainer.max_time`` per run (:data:`RUN_CAP`) keeps a pathologically slow machine inside the budget (a
capped run is still a run: it is selected on val and tested; the caption says so when it happens).

Writes ``<out>/{ablation,scale_factor}.{md,csv,tex}`` (one table per kind, a ``Data`` column for the
source, each cell with its count and Wilson interval and each row's paired comparison), ``<out>/scale_factor.png``,
``<out>/scale_factor_decision.md`` (:func:`decide_scale_factor`: the default σ changes only on a significant
paired difference), ``<out>/sizing.md`` and ``<out>/summary.json`` (wall time, jobs planned and found per
sweep). Measured: docs/results/reproduce-mini.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from effgrasp.compare import mcnemar_detectable_difference, mcnemar_pairs_needed
from experiments.jobs import find_jobs
from experiments.plot_scale_factor import plot_scale_factor
from experiments.reproduce_smoke import ensure_scenes, run_sweep
from experiments.tables import SCALE_REFERENCE, SIGMA_LABELS, Table, build_table, concat_tables

if TYPE_CHECKING:
    from omegaconf import DictConfig

REPO = Path(__file__).resolve().parents[1]
RESOLUTION = 96
SYNTH_SCENES = {"train": 120, "test": 1000}
EPOCHS = {"synthetic": 10, "cornell": 40}
RUN_CAP = "00:00:08:00"
MINI = ["model=effgrasp_lite", f"data.output_size={RESOLUTION}", "data.batch_size=8", "data.modality=rgbd",
        f"++trainer.max_time={RUN_CAP}", "trainer.enable_progress_bar=false", "~callbacks.progress_bar",
        "trainer.enable_model_summary=false", "logger=csv"]
# source -> (label in the tables, its budget in the caption, overrides; {out} and {cornell} are filled in)
SOURCES = {
    "synthetic": ("Synthetic (unseen test objects)",
                  f"{EPOCHS['synthetic']} epochs of {SYNTH_SCENES['train']} scenes (15 % val), {{test}} test scenes",
                  ["data=synthetic", "paths.data_dir={out}/data", "data.split=image",
                   f"trainer.max_epochs={EPOCHS['synthetic']}"]),
    "cornell": ("Cornell, object-wise (shared images)", f"{EPOCHS['cornell']} epochs",
                ["data=cornell", "data.root={cornell}", "data.split=object", f"trainer.max_epochs={EPOCHS['cornell']}"]),
}
DEFAULT_SOURCES = ("synthetic",)  # Cornell's 50 images cannot resolve a few points (sizing_lines)
# experiment -> its seeds 0..n-1, which replace the full sweep's replicates (on one fold instead of five)
SEEDS = {"ablation": 4, "scale_factor": 2}
EXPERIMENTS = tuple(SEEDS)
# The sizing: the difference to resolve, the discordance rates considered, the tests' level and power.
TARGET_DIFFERENCE = 0.03
DISCORDANCE = (0.06, 0.10, 0.15)
ALPHA, POWER = 0.05, 0.8
COMPARISONS = {"ablation": 3, "scale_factor": 9}  # paired comparisons per table (Holm's correction)


def source_overrides(source: str, out: Path, cornell_root: Path) -> list[str]:
    """The data overrides of ``source`` with the output and Cornell folders filled in."""
    *_, overrides = SOURCES[source]
    return [o.format(out=out.resolve(), cornell=cornell_root.resolve()) for o in overrides]


def mini_overrides(experiment: str, source: str, out: Path, cornell_root: Path, seeds: int | None = None) -> list[str]:
    """Every command-line override of the ``experiment`` sweep on ``source`` (launcher excluded): seeds
    ``0 .. seeds - 1`` (default `SEEDS`) on fold 0."""
    seeds = SEEDS[experiment] if seeds is None else int(seeds)
    return [*MINI, *source_overrides(source, out, cornell_root), "seed=" + ",".join(map(str, range(seeds))),
            "data.fold=0"]


def sweep_jobs(cfg: DictConfig, arguments: Sequence[str] = ()) -> list[list[str]]:
    """The jobs Hydra's basic sweeper launches for a composed train config (``return_hydra_config``): its
    ``hydra.sweeper.params`` with the command-line ``arguments``, a command-line key replacing the swept one."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    params = [f"{key}={value}" for key, value in (cfg.hydra.sweeper.params or {}).items()]
    return BasicSweeper.split_arguments(OverridesParser.create().parse_overrides([*params, *arguments]), None)[0]


def planned_jobs(experiment: str, overrides: Sequence[str]) -> list[list[str]]:
    """The jobs Hydra's basic sweeper launches for ``effgrasp-train -m experiment=<experiment> <overrides>``:
    the experiment's ``hydra.sweeper.params`` with the command-line sweeps, a command-line key replacing the
    swept one (`sweep_jobs`: Hydra's own parser and ``BasicSweeper.split_arguments``)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from effgrasp.config import CONF_DIR  # (importing it also registers the resolvers the config uses)

    parser = OverridesParser.create()
    plain = [o for o in overrides if not parser.parse_override(o).is_sweep_override()]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="train", overrides=[f"experiment={experiment}", *plain], return_hydra_config=True)
    return sweep_jobs(cfg, overrides)


def caption(sources: Sequence[str], minutes: float, jobs: int, capped: int,
            test_scenes: int = SYNTH_SCENES["test"]) -> str:
    """The budget line of both tables."""
    parts = [f"{SOURCES[s][0]}: {SOURCES[s][1].format(test=test_scenes)}" for s in sources]
    text = (f"Budget: effgrasp_lite (EffGraspNet, width 0.25) at {RESOLUTION}², batch 8, default precision, "
            f"{jobs} single-thread job{'s' if jobs > 1 else ''} at a time on a {os.cpu_count()}-core CPU; "
            + "; ".join(parts) + f"; whole target {minutes:.0f} min wall.")
    if capped:
        text += f" {capped} run(s) hit the {RUN_CAP} cap per run before their last epoch."
    return text


def capped_runs(sweep_dirs: Sequence[Path]) -> int:
    """Jobs that Lightning stopped at the ``trainer.max_time`` cap (its message is in the job's train.log)."""
    return sum("`max_time=" in path.read_text(errors="replace") for d in sweep_dirs for path in d.rglob("train.log"))


def check_counts(experiment: str, sweep_dir: Path, planned: int) -> int:
    """Number of job directories under ``sweep_dir``; raises when it differs from ``planned``."""
    found = len(find_jobs([sweep_dir]))
    if found != planned:
        raise RuntimeError(f"{sweep_dir}: {found} job directories for {planned} planned jobs of {experiment}")
    return found


def check_cornell_root(cornell_root: Path) -> None:
    """Raise a one-line `FileNotFoundError` naming ``CORNELL=PATH`` unless ``cornell_root`` holds Cornell's
    folders (``NN/pcdXXXXcpos.txt``): a fresh clone has no ``../shared/data/cornell``."""
    if not any(cornell_root.glob("*/pcd*cpos.txt")):
        raise FileNotFoundError(
            f"no Cornell images at {cornell_root} (folders NN/pcdXXXXcpos.txt): run `make reproduce-mini "
            "CORNELL=PATH` (--cornell-root PATH), or only the synthetic half: MINI_ARGS='--sources synthetic'")


def sizing_lines(seeds: Mapping[str, int] = SEEDS, test_scenes: int = SYNTH_SCENES["test"]) -> list[str]:
    """The sizing arithmetic of a mini design (``seeds`` per experiment, ``test_scenes``), as Markdown lines
    (also `<out>/sizing.md`)."""
    lines = [f"Paired image pairs a two-sided exact McNemar test needs to detect a true difference of "
             f"{100 * TARGET_DIFFERENCE:.0f} points with {100 * POWER:.0f} % power (Connor 1987: n = (z_(1-α/2) √ψ + "
             "z_power √(ψ − δ²))² / δ², ψ the fraction of images only one setting gets right; the exact test has "
             "about that power there, a little less where few images are discordant):", "",
             "| ψ (discordant) | at α = 5 % | α = 5 %/3 (Holm, ablation) | α = 5 %/9 (Holm, T sweep) |",
             "| --- | --- | --- | --- |"]
    for psi in DISCORDANCE:
        cells = [mcnemar_pairs_needed(TARGET_DIFFERENCE, psi, ALPHA / m, POWER) for m in (1, 3, 9)]
        lines.append(f"| {psi:.2f} | " + " | ".join(f"{n:,}" for n in cells) + " |")
    lines += ["", "What each design resolves (the smallest difference, in points, detected with "
              f"{100 * POWER:.0f} % power at the table's Holm level; ψ = {' / '.join(f'{p:.2f}' for p in DISCORDANCE)}):",
              "", "| design | test images per run | runs per setting | pairs | resolves (points) |", "| --- | --- | --- | --- | --- |"]
    designs = [("former mini, synthetic (40 test scenes × 3 seeds)", "ablation", 40, 3),
               ("former mini, Cornell object-wise (≈ 10 test images × 3 seeds)", "ablation", 10, 3),
               ("Cornell, all 50 images as 5 folds × 3 seeds", "ablation", 50, 3),
               *((f"this mini, synthetic {name} ({test_scenes} test scenes × {seeds[experiment]} seeds)", experiment,
                  test_scenes, seeds[experiment])
                 for experiment, name in (("ablation", "ablation"), ("scale_factor", "T sweep")) if experiment in seeds)]
    for label, experiment, images, runs in designs:
        alpha = ALPHA / COMPARISONS[experiment]
        found = [mcnemar_detectable_difference(images * runs, psi, alpha, POWER) for psi in DISCORDANCE]
        resolved = " / ".join("—" if math.isinf(d) else f"{100 * d:.1f}" for d in found)
        lines.append(f"| {label} | {images} | {runs} | {images * runs:,} | {resolved} |")
    return [*lines, "", "—: not even a difference of ψ itself (every discordant image going one way) is resolved."]


def reproduce_mini(out: Path | str, cornell_root: Path | str, sources: Sequence[str] = DEFAULT_SOURCES,
                   jobs: int = 2, seeds: Mapping[str, int] = SEEDS,
                   test_scenes: int = SYNTH_SCENES["test"]) -> dict[str, Path]:
    """Run the sweeps of ``seeds``' experiments (``{experiment: number of seeds}``) on every source into ``out``,
    the synthetic runs tested on ``test_scenes`` scenes; returns the written files by name."""
    out, cornell_root = Path(out), Path(cornell_root)
    if "cornell" in sources:
        check_cornell_root(cornell_root)  # before any scene is generated or run started
    out.mkdir(parents=True, exist_ok=True)
    started = time.time()
    if "synthetic" in sources:
        ensure_scenes(out / "data", {**SYNTH_SCENES, "test": test_scenes}, RESOLUTION, label="reproduce-mini")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    launcher = ["launcher=joblib", f"hydra.launcher.n_jobs={jobs}"] if jobs > 1 else []
    sweeps: dict[str, dict[str, Path]] = {e: {} for e in seeds}
    counts: dict[str, dict[str, int]] = {}
    for source in sources:
        for experiment in seeds:
            overrides = mini_overrides(experiment, source, out, cornell_root, seeds[experiment])
            planned = len(planned_jobs(experiment, overrides))
            sweep_dir = run_sweep(experiment, out / "multirun" / source / experiment, [*overrides, *launcher],
                                  label="reproduce-mini", env=env, check=False)
            counts[f"{source}/{experiment}"] = {"planned": planned,
                                                "found": check_counts(experiment, sweep_dir, planned)}
            sweeps[experiment][source] = sweep_dir
    minutes = (time.time() - started) / 60
    all_dirs = [d for per_source in sweeps.values() for d in per_source.values()]
    note = caption(sources, minutes, jobs, capped_runs(all_dirs), test_scenes)
    written = write_tables(sweeps, out, note)
    written["sizing.md"] = out / "sizing.md"
    written["sizing.md"].write_text("# Sizing of the mini experiment\n\n"
                                    + "\n".join(sizing_lines(seeds, test_scenes)) + "\n")
    summary = {"minutes": round(minutes, 1), "jobs": jobs, "sources": list(sources), "seeds": dict(seeds),
               "test_scenes": test_scenes, "counts": counts, "commit": _commit(), "caption": note}
    written["summary.json"] = out / "summary.json"
    written["summary.json"].write_text(json.dumps(summary, indent=2) + "\n")
    return written


def write_tables(sweeps: Mapping[str, Mapping[str, Path]], out: Path, note: str) -> dict[str, Path]:
    """``<out>/{ablation,scale_factor}.{md,csv,tex}`` and ``scale_factor.png`` from the sweep directories
    ``{experiment: {source: dir}}`` (one ``Data`` row group per source), and the σ decision of the T sweeps;
    returns the files by name."""
    written: dict[str, Path] = {}
    for experiment, per_source in sweeps.items():
        tables = {SOURCES[s][0]: build_table(experiment, [d]) for s, d in per_source.items()}
        written.update({p.name: p for p in concat_tables(tables, "Data", extra_note=note).write(out, experiment)})
        if experiment == "scale_factor":
            (t, sigma), lines = decide_scale_factor(tables)
            written["scale_factor_decision.md"] = out / "scale_factor_decision.md"
            written["scale_factor_decision.md"].write_text(
                f"# Default Gaussian setting from the T sweep: T = {t}, sigma = {sigma}\n\n"
                + "\n".join(f"- {line}" for line in lines) + "\n")
    if "scale_factor" in sweeps:
        per_source = sweeps["scale_factor"]
        written["scale_factor.png"] = plot_scale_factor(
            {SOURCES[s][0]: [d] for s, d in per_source.items()}, out / "scale_factor.png")
    return written


def setting_label(record: Mapping) -> str:
    """``"T = 8, σ = T px (+3.1 points)"``: a scale-factor record and its paired difference from the default."""
    sigma = SIGMA_LABELS.get(record["sigma"], record["sigma"])
    return f"T = {record['T']}, {sigma} ({record['vs_ref_difference']:+.1f} points)"


def decide_scale_factor(tables_by_source: Mapping[str, Table]) -> tuple[tuple, list[str]]:
    """The default Gaussian setting ``(T, sigma)`` the T sweeps support, and the reasoning, one line each.

    Rule: the default (`experiments.tables.SCALE_REFERENCE`, T = 16, σ = T px) stays unless another setting is
    **better on every source with a significant paired difference** (the table's Holm-marked exact McNemar test
    against the default on the same test images) **and better in every one of its runs** (each seed's own paired
    difference > 0, so that one lucky training run cannot carry it); of several such, the one with the largest
    smallest difference. A setting that wins only by its mean, within the noise of its test or of its seeds,
    changes nothing, so the rule gives the same answer wherever the tests do.

    Args:
        tables_by_source: ``{source label: the scale_factor Table}`` (`experiments.tables.scale_factor_table`).
    Returns:
        ``((T, sigma), lines)``.
    """
    reference = SCALE_REFERENCE
    better: dict[tuple, list[float]] = {}
    lines = []
    for source, table in tables_by_source.items():
        paired = [r for r in table.records if r.get("vs_ref_p") is not None]
        if not paired:
            lines.append(f"{source}: no paired comparison (no predictions.csv): the default is kept")
            better = {}
            break
        wins = {(r["T"], r["sigma"]): r for r in paired if r.get("vs_ref_significant") and r["vs_ref_difference"] > 0
                and all(float(d) > 0 for d in str(r.get("vs_ref_per_run") or "0").split())}
        losses = [r for r in paired if r.get("vs_ref_significant") and r["vs_ref_difference"] < 0]
        lines.append(f"{source}: significantly better than the default: "
                     f"{', '.join(map(setting_label, wins.values())) or 'none'}; significantly worse: "
                     f"{', '.join(map(setting_label, losses)) or 'none'}; the other "
                     f"{len(paired) - len(wins) - len(losses)} are not resolved")
        for key, record in wins.items():
            better.setdefault(key, []).append(record["vs_ref_difference"])
    winners = {k: min(v) for k, v in better.items() if len(v) == len(tables_by_source)}
    if not winners:
        lines.append(f"kept: T = {reference[0]}, sigma = {reference[1]}: no setting is significantly better on every source")
        return reference, lines
    chosen = max(winners, key=lambda k: (winners[k], -k[0]))
    lines.append(f"chosen: T = {chosen[0]}, sigma = {chosen[1]}: significantly better than the default on every source "
                 f"(by at least {winners[chosen]:.1f} points)")
    return chosen, lines


def _commit() -> str:
    result = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return result.stdout.strip() or "unknown"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.reproduce_mini", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("outputs/reproduce-mini"))
    parser.add_argument("--cornell-root", type=Path,
                        default=Path(os.environ.get("EFFGRASP_DATA", REPO.parent / "shared" / "data")) / "cornell")
    parser.add_argument("--sources", default=",".join(DEFAULT_SOURCES),
                        help="comma-separated: " + ", ".join(SOURCES) + " (default: synthetic)")
    parser.add_argument("--jobs", type=int, default=2, help="parallel single-thread jobs (joblib launcher)")
    parser.add_argument("--experiments", default=",".join(EXPERIMENTS), help="comma-separated: " + ", ".join(EXPERIMENTS))
    parser.add_argument("--ablation-seeds", type=int, default=SEEDS["ablation"], help="seeds per ablation setting")
    parser.add_argument("--scale-seeds", type=int, default=SEEDS["scale_factor"], help="seeds per (T, sigma)")
    parser.add_argument("--test-scenes", type=int, default=SYNTH_SCENES["test"], help="synthetic test scenes")
    args = parser.parse_args(argv)
    sources = [s for s in args.sources.split(",") if s]
    experiments = [e for e in args.experiments.split(",") if e]
    for name, given, known in (("sources", sources, SOURCES), ("experiments", experiments, EXPERIMENTS)):
        unknown = sorted(set(given) - set(known))
        if unknown:
            parser.error(f"unknown {name} {unknown}: expected some of {sorted(known)}")
    seeds = {e: {"ablation": args.ablation_seeds, "scale_factor": args.scale_seeds}[e] for e in experiments}
    try:
        written = reproduce_mini(args.out, args.cornell_root, sources, args.jobs, seeds, args.test_scenes)
    except (FileNotFoundError, RuntimeError) as err:
        print(f"reproduce-mini: error: {err}", file=sys.stderr)
        return 2
    for name in ("ablation.md", "scale_factor.md", "scale_factor_decision.md", "sizing.md"):
        if name in written:
            print(written[name].read_text())
    print("reproduce-mini: wrote " + ", ".join(str(p) for p in written.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
