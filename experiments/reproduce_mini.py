"""``make reproduce-mini``: the paper's ablation and T sweep, long enough to compare, in 41 min on 2 CPU cores.

    python -m experiments.reproduce_mini [--out outputs/reproduce-mini] [--cornell-root ../shared/data/cornell]
                                         [--sources synthetic,cornell] [--jobs 2]

The same ``conf/experiment/{ablation,scale_factor}.yaml`` sweeps as the full reproduction, with
command-line overrides only (:data:`MINI`, :data:`SOURCES`, :data:`REPLICATES`):

- model ``effgrasp_lite`` (EffGraspNet at width ¼, the same GGR / RFBM / MDAFN switches) at 96² input,
  batch 8, the default precision of the machine, a fixed number of epochs per source;
- ablation: the four settings × seeds 0, 1, 2 (12 runs per source, as the full sweep);
- T sweep: T ∈ {4, 8, 16, 32, 64} × both σ modes (the full grid) × seeds 0, 1 on one fold instead of five
  folds (20 runs per source; :func:`planned_jobs` gives the job list, and the tables must hold every job).

Data sources (each run selects its checkpoint on its val part and reports test top-1 of that checkpoint):

- ``synthetic``: built-in scenes rendered at 96 px (:data:`SYNTH_SCENES`), train objects for train/val and
  the unseen ``random_urdfs`` test objects for test;
- ``cornell``: the Cornell images at ``--cornell-root`` (the 50 shared ones here), split object-wise
  (fold 0 of 5 by object run: test objects are never trained on), label-free centre crop.

Jobs run in parallel through Hydra's joblib launcher (``--jobs`` processes, one thread each: on this 2-core
CPU two single-thread jobs train about 1.5× faster in total than one two-thread job).  A safety
``trainer.max_time`` per run (:data:`RUN_CAP`) keeps a pathologically slow machine inside the budget (a
capped run is still a run: it is selected on val and tested; the caption says so when it happens).

Writes ``<out>/{ablation,scale_factor}.{md,csv,tex}`` (one table per kind, a ``Data`` column for the
source), ``<out>/scale_factor.png`` (one panel per source), ``<out>/scale_factor_decision.md`` (the
default-σ rule of :func:`decide_scale_factor` applied to the T sweeps) and ``<out>/summary.json`` (wall time,
jobs planned and found per sweep).  Measured: 41 min for the 64 runs on the project's 2-core CPU
(docs/results/reproduce-mini.md).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from experiments.plot_scale_factor import plot_scale_factor
from experiments.reproduce_smoke import ensure_scenes, run_sweep
from experiments.tables import Cell, build_table, concat_tables, find_jobs, scale_factor_cells

if TYPE_CHECKING:
    from omegaconf import DictConfig

REPO = Path(__file__).resolve().parents[1]
RESOLUTION = 96
SYNTH_SCENES = {"train": 120, "test": 40}
EPOCHS = {"synthetic": 10, "cornell": 40}
RUN_CAP = "00:00:04:00"
MINI = ["model=effgrasp_lite", f"data.output_size={RESOLUTION}", "data.batch_size=8", "data.modality=rgbd",
        f"++trainer.max_time={RUN_CAP}", "trainer.enable_progress_bar=false", "~callbacks.progress_bar",
        "trainer.enable_model_summary=false", "logger=csv"]
# source -> (label in the tables, its budget in the caption, overrides; {out} and {cornell} are filled in)
SOURCES = {
    "synthetic": ("Synthetic (unseen test objects)",
                  f"{EPOCHS['synthetic']} epochs of {SYNTH_SCENES['train']} scenes (15 % val), "
                  f"{SYNTH_SCENES['test']} test scenes",
                  ["data=synthetic", "paths.data_dir={out}/data", "data.split=image",
                   f"trainer.max_epochs={EPOCHS['synthetic']}"]),
    "cornell": ("Cornell, object-wise (shared images)", f"{EPOCHS['cornell']} epochs",
                ["data=cornell", "data.root={cornell}", "data.split=object", f"trainer.max_epochs={EPOCHS['cornell']}"]),
}
# experiment -> the replicate overrides that replace the full sweep's (seeds; one fold instead of five)
REPLICATES = {"ablation": ["seed=0,1,2", "data.fold=0"], "scale_factor": ["seed=0,1", "data.fold=0"]}
EXPERIMENTS = tuple(REPLICATES)


def source_overrides(source: str, out: Path, cornell_root: Path) -> list[str]:
    """The data overrides of ``source`` with the output and Cornell folders filled in."""
    *_, overrides = SOURCES[source]
    return [o.format(out=out.resolve(), cornell=cornell_root.resolve()) for o in overrides]


def mini_overrides(experiment: str, source: str, out: Path, cornell_root: Path) -> list[str]:
    """Every command-line override of the ``experiment`` sweep on ``source`` (launcher excluded)."""
    return [*MINI, *source_overrides(source, out, cornell_root), *REPLICATES[experiment]]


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


def caption(sources: Sequence[str], minutes: float, jobs: int, capped: int) -> str:
    """The budget line of both tables."""
    parts = [f"{SOURCES[s][0]}: {SOURCES[s][1]}" for s in sources]
    text = (f"Budget: effgrasp_lite (EffGraspNet, width 0.25) at {RESOLUTION}², batch 8, default precision, "
            f"{jobs} single-thread jobs in parallel on a 2-core CPU; " + "; ".join(parts)
            + f"; whole target {minutes:.0f} min wall.")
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


def reproduce_mini(out: Path | str, cornell_root: Path | str, sources: Sequence[str] = tuple(SOURCES),
                   jobs: int = 2) -> dict[str, Path]:
    """Run both sweeps on every source into ``out``; returns the written files by name."""
    out, cornell_root = Path(out), Path(cornell_root)
    if "cornell" in sources:
        check_cornell_root(cornell_root)  # before any scene is generated or run started
    out.mkdir(parents=True, exist_ok=True)
    started = time.time()
    if "synthetic" in sources:
        ensure_scenes(out / "data", SYNTH_SCENES, RESOLUTION, label="reproduce-mini")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    launcher = ["launcher=joblib", f"hydra.launcher.n_jobs={jobs}"] if jobs > 1 else []
    sweeps: dict[str, dict[str, Path]] = {e: {} for e in EXPERIMENTS}
    counts: dict[str, dict[str, int]] = {}
    for source in sources:
        for experiment in EXPERIMENTS:
            overrides = mini_overrides(experiment, source, out, cornell_root)
            planned = len(planned_jobs(experiment, overrides))
            sweep_dir = run_sweep(experiment, out / "multirun" / source / experiment, [*overrides, *launcher],
                                  label="reproduce-mini", env=env, check=False)
            counts[f"{source}/{experiment}"] = {"planned": planned,
                                                "found": check_counts(experiment, sweep_dir, planned)}
            sweeps[experiment][source] = sweep_dir
    minutes = (time.time() - started) / 60
    all_dirs = [d for per_source in sweeps.values() for d in per_source.values()]
    note = caption(sources, minutes, jobs, capped_runs(all_dirs))
    written = write_tables(sweeps, out, note)
    summary = {"minutes": round(minutes, 1), "jobs": jobs, "sources": list(sources), "counts": counts,
               "commit": _commit(), "caption": note}
    written["summary.json"] = out / "summary.json"
    written["summary.json"].write_text(json.dumps(summary, indent=2) + "\n")
    return written


def write_tables(sweeps: Mapping[str, Mapping[str, Path]], out: Path, note: str) -> dict[str, Path]:
    """``<out>/{ablation,scale_factor}.{md,csv,tex}`` and ``scale_factor.png`` from the sweep directories
    ``{experiment: {source: dir}}`` (one ``Data`` row group per source); returns the files by name."""
    written: dict[str, Path] = {}
    for experiment, per_source in sweeps.items():
        tables = {SOURCES[s][0]: build_table(experiment, [d]) for s, d in per_source.items()}
        written.update({p.name: p for p in concat_tables(tables, "Data", extra_note=note).write(out, experiment)})
    if "scale_factor" in sweeps:
        per_source = sweeps["scale_factor"]
        written["scale_factor.png"] = plot_scale_factor(
            {SOURCES[s][0]: [d] for s, d in per_source.items()}, out / "scale_factor.png")
        cells = {SOURCES[s][0]: scale_factor_cells(find_jobs([d])) for s, d in per_source.items()}
        (t, sigma), lines = decide_scale_factor(cells)
        written["scale_factor_decision.md"] = out / "scale_factor_decision.md"
        written["scale_factor_decision.md"].write_text(
            f"# Default Gaussian setting from the T sweep: T = {t}, sigma = {sigma}\n\n"
            + "\n".join(f"- {line}" for line in lines) + "\n")
    return written


def decide_scale_factor(cells_by_source: Mapping[str, Mapping[tuple, Cell]]) -> tuple[tuple, list[str]]:
    """The default Gaussian setting ``(T, sigma)`` the T sweeps support, and the reasoning, one line each.

    Rule (issue 14): rank the settings by their mean test top-1 over the sources (each source's mean
    weighs the same); take the first that no other setting beats on any source by more than that
    setting's own std there.  Only settings with runs on every source compete.

    Args:
        cells_by_source: ``{source label: {(T, sigma): Cell}}`` (:func:`experiments.tables.scale_factor_cells`).
    Returns:
        ``((T, sigma), lines)``.
    """
    sources = list(cells_by_source)
    settings = [k for k in cells_by_source[sources[0]]
                if all(cells_by_source[s].get(k) and cells_by_source[s][k].mean is not None for s in sources)]
    if not settings:
        raise ValueError("no (T, sigma) setting has finished runs on every source")

    def overall(key: tuple) -> float:
        return statistics.fmean(cells_by_source[s][key].mean for s in sources)

    ranked = sorted(settings, key=lambda k: (-overall(k), k))
    lines = []
    for key in ranked:
        beaten = []
        for source in sources:
            cell = cells_by_source[source][key]
            best = max(settings, key=lambda k, s=source: cells_by_source[s][k].mean)
            margin = cells_by_source[source][best].mean - cell.mean
            if margin > (cell.std or 0.0):
                beaten.append(f"{source}: T = {best[0]}, {best[1]} is {margin:.1f} points better (std "
                              f"{cell.std or 0.0:.1f})")
        label = f"T = {key[0]}, sigma = {key[1]} (mean over sources {overall(key):.1f} %)"
        if not beaten:
            lines.append(f"chosen: {label}: not beaten by more than one std on any source")
            return key, lines
        lines.append(f"passed over: {label}: " + "; ".join(beaten))
    best = ranked[0]
    lines.append(f"every setting is beaten somewhere by more than its std: the best mean, T = {best[0]}, "
                 f"sigma = {best[1]}, is kept")
    return best, lines


def _commit() -> str:
    result = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return result.stdout.strip() or "unknown"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.reproduce_mini", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("outputs/reproduce-mini"))
    parser.add_argument("--cornell-root", type=Path,
                        default=Path(os.environ.get("EFFGRASP_DATA", REPO.parent / "shared" / "data")) / "cornell")
    parser.add_argument("--sources", default=",".join(SOURCES), help="comma-separated: " + ", ".join(SOURCES))
    parser.add_argument("--jobs", type=int, default=2, help="parallel single-thread jobs (joblib launcher)")
    args = parser.parse_args(argv)
    sources = [s for s in args.sources.split(",") if s]
    unknown = sorted(set(sources) - set(SOURCES))
    if unknown:
        parser.error(f"unknown sources {unknown}: expected some of {sorted(SOURCES)}")
    try:
        written = reproduce_mini(args.out, args.cornell_root, sources, args.jobs)
    except (FileNotFoundError, RuntimeError) as err:
        print(f"reproduce-mini: error: {err}", file=sys.stderr)
        return 2
    for name in ("ablation.md", "scale_factor.md"):
        print(written[name].read_text())
    print("reproduce-mini: wrote " + ", ".join(str(p) for p in written.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
