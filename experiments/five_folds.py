"""Several training recipes ("arms") on the five object-wise folds of a dataset, compared image by image.

    .venv/bin/python -m experiments.five_folds --root ../shared/data/cornell --jacquard ../shared/data/jacquard \\
        --common data.depth_norm=table --arm d_scratch data.modality=d --arm rgbd_scratch data.modality=rgbd \\
        --compare rgbd_scratch:d_scratch --work outputs/five_folds/rgbd

Every (fold, arm) is one ``effgrasp-train`` run (``data.split=object data.fold=F``, the arm's and ``--common``
overrides, ``--budget-min`` minutes of wall clock: Lightning's ``max_time``), ``--parallel`` runs at a time with
``--threads`` intra-op threads each, fold by fold so that the arms of a fold run side by side under the same
load.  Each run selects its checkpoint on val and tests it once on its fold (``predictions.csv``); with
``--jacquard`` that checkpoint is then evaluated zero-shot on every Jacquard view with either depth file
(``effgrasp-eval split=all``, fp32).

Each run folder records the settings that made it before the run starts (`effgrasp.run_record`: the
``effgrasp-train`` overrides, which hold the arm's, ``--common``, ``--budget-min``, ``--output-size``, the fold
and the seed, plus ``--threads`` and ``--parallel``, which decide how many epochs the budget buys; each Jacquard
evaluation its ``effgrasp-eval`` overrides).  A finished run is reused only under the settings it was made with:
any other is refused before any job starts, in one line naming what differs (remove the folder, or pass another
``--work``).  A run without a finished ``metrics.json`` (interrupted, failed) is started again from nothing, so
that no run gets more than its budget.  The first job that fails ends the sweep: the jobs running beside it are
stopped (they start again from nothing next time) and no further job starts.

Writes ``<work>/five_folds.{md,json}``: per arm the pooled test top-1 over the folds (each image of the dataset is
a test image in exactly one fold) with its Wilson interval, the Jacquard figures pooled over the five checkpoints
(5 x the views: the same scenes each time, so an interval over them is narrower than the scenes warrant), the
epochs run, and for each ``--compare A:B`` the paired comparison on the same images (`effgrasp.compare`: the
2 x 2 table pooled over the folds, the difference A - B with Newcombe's 95 % interval, the exact McNemar p) with
each fold's test images that only A, or only B, gets right.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, NamedTuple

from effgrasp.run_record import check_run_record, write_run_record

JACQUARD_DEPTHS = {"perfect": [], "stereo": ["data.dataset.depth=stereo"]}  # the eval overrides of each
REMEDY = "remove it, or pass another --work"  # how a refused run folder is dealt with


class JobFailedError(RuntimeError):
    """A job of the sweep ended with a non-zero status; the message names it and its log."""


def run_dir(args: argparse.Namespace, arm: str, fold: int) -> Path:
    """Where the run of ``arm`` on ``fold`` lives: ``<work>/<arm>/fold<F>``."""
    return args.work / arm / f"fold{fold}"


def train_overrides(arm: list[str], fold: int, args: argparse.Namespace, folder: Path) -> list[str]:
    """The ``effgrasp-train`` overrides of one arm (its overrides) on one fold, into ``folder``."""
    from effgrasp.train import trainer_max_time

    return [f"data={args.data}", f"data.root={args.root}", "data.split=object", f"data.fold={fold}", f"model={args.model}", f"data.output_size={args.output_size}",
            f"trainer.max_epochs={args.max_epochs}", f"++trainer.max_time={trainer_max_time(args.budget_min)}",
            "trainer.enable_progress_bar=false", "~callbacks.progress_bar", "trainer.enable_model_summary=false",
            f"seed={args.seed}", f"paths.output_dir={folder}", *args.common, *arm]


def train_command(arm: list[str], fold: int, args: argparse.Namespace, folder: Path) -> list[str]:
    """The ``effgrasp-train`` command line of one arm (its overrides) on one fold."""
    return [sys.executable, "-m", "effgrasp.train", *train_overrides(arm, fold, args, folder)]


def run_settings(arm: list[str], fold: int, args: argparse.Namespace, folder: Path) -> list[str]:
    """What a training run records and is reused for: its overrides, and this tool's threads and runs at a time
    (with a wall-clock budget they decide how many epochs it trains)."""
    return [*train_overrides(arm, fold, args, folder), f"five_folds.threads={args.threads}",
            f"five_folds.parallel={args.parallel}"]


def eval_overrides(overrides: list[str], args: argparse.Namespace, out: Path) -> list[str]:
    """The ``effgrasp-eval`` overrides of a Jacquard column but the checkpoint (what its folder records: the
    checkpoint is the one the run it sits in chose, and a run trained again starts from an empty folder)."""
    return ["data=jacquard", f"data.root={args.jacquard}", "split=all", "trainer.precision=32-true",
            "trainer.enable_progress_bar=false", f"paths.output_dir={out}", *overrides]


def eval_command(checkpoint: str, overrides: list[str], args: argparse.Namespace, out: Path) -> list[str]:
    """``effgrasp-eval split=all`` of ``checkpoint`` on the Jacquard views (fp32)."""
    return [sys.executable, "-m", "effgrasp.eval", f"ckpt_path={checkpoint}", *eval_overrides(overrides, args, out)]


class Step(NamedTuple):
    """One step of a job: ``kind="train"`` with its command line, or ``kind="eval"`` with a Jacquard column's name
    (its command needs the checkpoint that the training selects, so it is made when the step starts)."""

    kind: str
    value: list[str] | str


def job_script(arm: list[str], fold: int, args: argparse.Namespace, folder: Path) -> list[Step]:
    """The steps of one job: the training run (unless finished), then its Jacquard evaluations (unless done, or
    the run is trained again).  A finished run or evaluation made with other settings than these is refused
    (`effgrasp.run_record.check_run_record`: one-line `effgrasp.errors.RunDirError`)."""
    from effgrasp.checks import finished_metrics

    steps = []
    if finished_metrics(folder) is None:
        steps.append(Step("train", train_command(arm, fold, args, folder)))
    else:
        check_run_record(folder, run_settings(arm, fold, args, folder), remedy=REMEDY)
    for name, overrides in jacquard_columns(args).items():
        if steps or finished_metrics(folder / name) is None:
            steps.append(Step("eval", name))
        else:
            check_run_record(folder / name, eval_overrides(overrides, args, folder / name), remedy=REMEDY)
    return steps


def jacquard_columns(args: argparse.Namespace) -> dict[str, list[str]]:
    """``{"jacquard_<depth>": eval overrides}`` of the depth files asked for (none without ``--jacquard``)."""
    if not args.jacquard:
        return {}
    return {f"jacquard_{depth}": JACQUARD_DEPTHS[depth] for depth in args.jacquard_depths}


def plan_jobs(args: argparse.Namespace) -> dict[tuple[int, str], list[Step]]:
    """``(fold, arm) -> steps`` of every job, fold-major; every finished run's settings are checked here, before
    any job starts (:func:`job_script`)."""
    return {(fold, name): job_script(args.arms[name], fold, args, run_dir(args, name, fold))
            for fold in args.folds for name in args.arms}


def stop(running: list[tuple[subprocess.Popen, Any, tuple[int, str], list[Step]]]) -> None:
    """End the running jobs (SIGTERM, SIGKILL after 30 s) and close their logs."""
    for process, *_ in running:
        if process.poll() is None:
            process.terminate()
    for process, log, *_ in running:
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        log.close()
    running.clear()


def run_jobs(args: argparse.Namespace) -> None:
    """Every (fold, arm) job, ``--parallel`` at a time, fold-major (see the module doc: the record of each run,
    the refusal of other settings, the end of the sweep at the first failed job)."""
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads), MKL_NUM_THREADS=str(args.threads),
               PYTHONWARNINGS="ignore")
    jobs = plan_jobs(args)
    pending = [key for key, steps in jobs.items() if steps]
    running: list[tuple[subprocess.Popen, Any, tuple[int, str], list[Step]]] = []

    def start(fold: int, name: str, commands: list[Step]) -> None:
        folder = run_dir(args, name, fold)
        step = commands.pop(0)
        command = step.value
        if step.kind == "train":  # an interrupted run starts again from nothing: no run exceeds its budget
            shutil.rmtree(folder, ignore_errors=True)
            write_run_record(folder, run_settings(args.arms[name], fold, args, folder))
        else:
            checkpoint = json.loads((folder / "metrics.json").read_text())["checkpoint"]
            overrides = jacquard_columns(args)[step.value]
            command = eval_command(checkpoint, overrides, args, folder / step.value)
            write_run_record(folder / step.value, eval_overrides(overrides, args, folder / step.value))
        folder.mkdir(parents=True, exist_ok=True)
        log = open(folder / "jobs.log", "a")  # noqa: SIM115 - closed when the process ends
        log.write(" ".join(command) + "\n")
        log.flush()
        running.append((subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT), log,
                        (fold, name), commands))

    try:
        while pending or running:
            while pending and len(running) < args.parallel:
                fold, name = pending.pop(0)
                start(fold, name, jobs[fold, name])
            time.sleep(2)
            for entry in list(running):
                process, log, (fold, name), commands = entry
                if process.poll() is None:
                    continue
                running.remove(entry)
                log.close()
                if process.returncode:
                    raise JobFailedError(f"{name} fold {fold}: rc {process.returncode}; see "
                                         f"{run_dir(args, name, fold) / 'jobs.log'} (the sweep stopped: "
                                         f"{len(running)} running job(s) ended, {len(pending)} not started)")
                if commands:
                    start(fold, name, commands)
    finally:
        stop(running)  # after a failed job, an interrupt or any error: no job is left running


def epochs_run(folder: Path) -> int | None:
    """Epochs the run trained (its ``last.ckpt``)."""
    import torch

    last = folder / "checkpoints" / "last.ckpt"
    if not last.is_file():
        return None
    return int(torch.load(last, map_location="cpu", weights_only=True).get("epoch", -1)) + 1


def arm_record(name: str, args: argparse.Namespace) -> dict[str, Any]:
    """Per fold: val and test counts, epochs; pooled: test and the Jacquard columns."""
    from effgrasp.predictions import PREDICTIONS_FILE, read_predictions

    folds, pooled = {}, {"test": [0, 0], **{key: [0, 0] for key in jacquard_columns(args)}}
    for fold in args.folds:
        folder = run_dir(args, name, fold)
        metrics = json.loads((folder / "metrics.json").read_text())
        n = metrics["n"]
        record = {"val": [round(metrics["val"]["acc"] * n["val"]), n["val"]],
                  "test": [round(metrics["test"]["acc"] * n["test"]), n["test"]], "epochs": epochs_run(folder),
                  "selected": Path(metrics.get("checkpoint") or "").name}
        for key in jacquard_columns(args):
            if (folder / key / PREDICTIONS_FILE).is_file():
                rows = read_predictions(folder / key / PREDICTIONS_FILE)
                record[key] = [sum(int(bool(r["top1_correct"])) for r in rows), len(rows)]
        for key in pooled:
            if key in record:
                pooled[key] = [pooled[key][0] + record[key][0], pooled[key][1] + record[key][1]]
        folds[fold] = record
    return {"folds": folds, "pooled": pooled}


def paired(a: str, b: str, args: argparse.Namespace) -> dict[str, Any]:
    """``A - B`` on the same images: each fold's test images, and the Jacquard views of each fold's checkpoint."""
    from effgrasp.compare import compare_runs

    result = {"test": compare_runs([run_dir(args, a, f) for f in args.folds],
                                   [run_dir(args, b, f) for f in args.folds], images=True)}
    for key in jacquard_columns(args):
        runs = [[run_dir(args, arm, f) / key for f in args.folds] for arm in (a, b)]
        if all((run / "predictions.csv").is_file() for side in runs for run in side):
            result[key] = compare_runs(*runs)
    return result


def markdown(records: dict[str, dict[str, Any]], comparisons: dict[tuple[str, str], dict[str, Any]],
             args: argparse.Namespace) -> str:
    """The report: one row per arm (pooled figures, per-fold val · test), then each comparison, keyed by its
    two arm names ``(A, B)``, as a paired table per image set and the test images only one arm gets right."""
    from effgrasp.compare import discordant_lines, format_difference, format_p
    from effgrasp.metrics import rate_with_interval

    columns = ["test", *jacquard_columns(args)]
    lines = [f"`data={args.data}` object-wise folds {args.folds}, `model={args.model}` at {args.output_size}², "
             f"{args.budget_min:g} min a run, {args.threads} thread(s) each, {args.parallel} at a time, seed "
             f"{args.seed}; common: `{' '.join(args.common) or '-'}`.", "",
             "| arm | overrides | " + " | ".join(columns) + " | per fold: val · test (epochs) |",
             "| --- | --- | " + " --- |" * len(columns) + " --- |"]
    for name, record in records.items():
        cells = [rate_with_interval(*record["pooled"][c]) if record["pooled"][c][1] else "–" for c in columns]
        folds = "; ".join(f"{r['val'][0]}/{r['val'][1]} · {r['test'][0]}/{r['test'][1]} ({r['epochs']})"
                          for r in record["folds"].values())
        lines.append(f"| {name} | `{' '.join(args.arms[name])}` | " + " | ".join(cells) + f" | {folds} |")
    if args.jacquard:
        lines += ["", "Jacquard columns: every view of each fold's checkpoint (one checkpoint a fold, the same scenes "
                  "each time)."]
    for names, result in comparisons.items():
        lines += ["", f"**{names[0]} vs {names[1]}** (paired, same images):", "", "| images | both right | only A | only B | both "
                  "wrong | A - B | exact McNemar |", "| --- | --- | --- | --- | --- | --- | --- |"]
        for key, value in result.items():
            pooled = value["pooled"]
            lines.append(f"| {key} ({pooled['n']}) | {pooled['both']} | {pooled['only_a']} | {pooled['only_b']} | "
                         f"{pooled['neither']} | {format_difference(pooled)} | {format_p(pooled['p_value'])} |")
        lines += ["", "Test images only one arm gets right, per fold:", ""]
        lines += [line for fold, pair in zip(args.folds, result["test"]["pairs"], strict=True)
                  for line in discordant_lines(pair, names, f"fold {fold}")]
    return "\n".join(lines) + "\n"


def report(args: argparse.Namespace) -> dict[str, Any]:
    records = {name: arm_record(name, args) for name in args.arms}
    comparisons = {(a, b): paired(a, b, args) for a, b in (pair.split(":") for pair in args.compare)}
    text = markdown(records, comparisons, args)
    payload = {"arms": records, "comparisons": {f"{a} vs {b}": value for (a, b), value in comparisons.items()},
               "settings": {k: (v if isinstance(v, (list, dict, int, float)) else str(v)) for k, v in vars(args).items()}}
    (args.work / "five_folds.md").write_text(text)
    (args.work / "five_folds.json").write_text(json.dumps(payload, indent=1, default=str))
    print(text, flush=True)
    return payload


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, required=True, help="the dataset's root (data.root)")
    parser.add_argument("--data", default="cornell", help="data config group (data=...)")
    parser.add_argument("--jacquard", type=Path, help="Jacquard root: evaluate every checkpoint on it, both depths")
    parser.add_argument("--jacquard-depths", nargs="+", default=["perfect", "stereo"], choices=sorted(JACQUARD_DEPTHS))
    parser.add_argument("--arm", nargs="+", action="append", required=True, metavar=("NAME", "OVERRIDE"),
                        help="an arm: its name, then its effgrasp-train overrides (repeat for more arms)")
    parser.add_argument("--common", nargs="*", default=[], help="overrides of every arm")
    parser.add_argument("--compare", action="append", default=[], metavar="A:B", help="a paired comparison")
    parser.add_argument("--folds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--budget-min", type=float, default=25.0)
    parser.add_argument("--model", default="effgrasp_lite")
    parser.add_argument("--output-size", type=int, default=224)
    parser.add_argument("--max-epochs", type=int, default=10000, help="a cap; the budget ends the runs first")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="intra-op threads of each run")
    parser.add_argument("--parallel", type=int, default=2, help="runs at a time")
    parser.add_argument("--work", type=Path, default=Path("outputs/five_folds"))
    parser.add_argument("--report-only", action="store_true", help="only write the report of finished runs")
    args = parser.parse_args(argv)
    names = [spec[0] for spec in args.arm]
    for name in names:
        if names.count(name) > 1:
            parser.error(f"--arm {name}: given twice; each arm needs its own name (its runs are --work/NAME)")
    args.arms = {spec[0]: spec[1:] for spec in args.arm}
    for pair in args.compare:
        if pair.count(":") != 1 or any(side not in args.arms for side in pair.split(":")):
            parser.error(f"--compare {pair}: expected A:B with A and B among the arms {sorted(args.arms)}")
    args.root, args.work = args.root.resolve(), args.work.resolve()
    args.jacquard = args.jacquard.resolve() if args.jacquard else None
    return args


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    if args.report_only:
        plan_jobs(args)  # refuses finished runs of other settings here too
    else:
        run_jobs(args)
    return report(args)


def cli(argv: list[str] | None = None) -> None:
    """``python -m experiments.five_folds``: a refused run folder, bad input or a failed job end with one line
    ``five_folds: error: ...`` and exit status 2."""
    from effgrasp.errors import USER_ERRORS

    try:
        main(argv)
    except (JobFailedError, *USER_ERRORS) as err:
        print(f"five_folds: error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    cli()
