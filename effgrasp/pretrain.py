"""``make pretrain``: sensor-realistic synthetic pretraining of EffGraspNet, written to ``outputs/pretrain/weights/``.

    python -m effgrasp.pretrain [--scenes 2000] [--test-scenes 200] [--budget-min 40] [--anneal-min 0]
                                [--model effgrasp_half] [--modalities d rgbd] [--output-size 224] [--out DIR]
                                [--train-override K=V ...]

1. Generates (or reuses, when its ``manifest.json`` records the same set: `effgrasp.synth.generate.ensure_scenes`)
   domain-randomised scenes (`effgrasp.synth.generate.generate_scenes` with ``randomize=True`` and the default
   `effgrasp.synth.randomize.Randomization` ranges, which the card quotes) under ``--data-dir``: ``train/`` of the
   training object families, ``test/`` of the unseen test families.  A folder that holds another set is refused
   in one line unless ``--regenerate``.
2. For each modality trains ``--model`` with `effgrasp.train.train` on ``data=synthetic`` reading the **noisy
   sensor depth** (``data.dataset.depth=stereo``, holes filled by the reader's inpainting as for real files),
   for at most ``--budget-min`` minutes of training each (Lightning ``max_time``) at the hardware's default
   precision; the checkpoint is chosen on val (held-out scenes of the training objects); test = the unseen
   objects' scenes, evaluated once.  With ``--anneal-min M`` a second run (``<run>-anneal``) starts from that
   checkpoint (``init_from``) and trains ``M`` minutes more at ``--anneal-lr`` (1e-4), selecting on val again:
   the shipped file's recipe (the constant 1e-3 of the first run leaves val swinging between epochs).
   With ``--select-root DIR`` the checkpoints are chosen on **real views** instead (issue 32: the synthetic val
   moves independently of real images): every epoch's checkpoint is kept, each is scored with ``effgrasp-eval
   split=all`` on the labelled views of ``DIR`` (``data=--select-data``, each depth file of ``--select-depths``,
   fp32), and the one with the most right top-1 grasps over them is the choice (ties: the later epoch) — of the
   first run (the anneal's start) and of the anneal (the file, unless its start has more right on the views:
   then the start is, and the anneal is only a record).  ``<run>/real_selection.json`` records every
   checkpoint's counts; the card names the set, so that its figures on those views are no longer zero-shot.
3. Writes ``<out>/<model>-<modality>.ckpt`` (the selected checkpoint's ``net.*`` weights as ``--weights-dtype``
   plus the run description: what `effgrasp.config.load_checkpoint`, ``effgrasp-eval`` / ``effgrasp-predict
   ckpt_path=`` and ``effgrasp-train init_from=`` read) and the model card ``<out>/README.md`` filled from each
   run's ``metrics.json`` (`effgrasp.pretrain_card`).  The training runs stay in ``--runs-dir``.

Each run folder records the overrides that made it (`RUN_RECORD`): a finished run is reused and an
interrupted one resumed only when they are the ones asked for now; other settings are a one-line
:class:`effgrasp.errors.RunDirError` naming what differs (another ``--runs-dir``, or remove the folder).
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import shlex
import sys
from pathlib import Path
from typing import Any

import torch

from effgrasp import run_record
from effgrasp.pretrain_card import model_card, percent, write_card_block
from effgrasp.synth.randomize import Randomization

log = logging.getLogger("effgrasp.pretrain")


def train_overrides(args: argparse.Namespace, modality: str, run_dir: Path, budget_min: float | None = None,
                    seed: int | None = None) -> list[str]:
    """The ``effgrasp-train`` overrides of one pretraining run: ``budget_min`` minutes (None: ``--budget-min``)
    with ``seed`` (None: ``--seed``)."""
    from effgrasp.train import trainer_max_time

    budget_min = args.budget_min if budget_min is None else budget_min
    seed = args.seed if seed is None else seed
    return [
        "data=synthetic", f"data.root={Path(args.data_dir) / 'train'}", f"data.test_root={Path(args.data_dir) / 'test'}",
        "data.dataset.depth=stereo", f"data.modality={modality}", f"data.output_size={args.output_size}",
        f"data.batch_size={args.batch_size}", f"model={args.model}", f"trainer.max_epochs={args.max_epochs}",
        *([f"++trainer.limit_train_batches={args.epoch_steps}"] if args.epoch_steps else []),
        f"++trainer.max_time={trainer_max_time(budget_min)}",
        f"seed={seed}", f"paths.output_dir={run_dir}", f"data.depth_norm={args.depth_norm}",
        *(["callbacks.model_checkpoint.save_top_k=-1"] if args.select_root else []), *args.train_override,
    ]


def slim_checkpoint(selected: Path, target: Path, dtype: torch.dtype, extra: dict[str, Any]) -> dict[str, Any]:
    """Write the ``net.*`` weights (floating tensors as ``dtype``) and the run description of checkpoint
    ``selected`` to ``target``; returns ``{"epoch", "global_step", "bytes"}``."""
    checkpoint = torch.load(selected, map_location="cpu", weights_only=True)
    weights = {key: (value.to(dtype) if value.is_floating_point() else value)
               for key, value in checkpoint["state_dict"].items() if key.startswith("net.")}
    target.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": weights, "effgrasp": checkpoint["effgrasp"], "epoch": checkpoint.get("epoch"),
                "global_step": checkpoint.get("global_step"), "pretrain": extra}, target)
    return {"epoch": checkpoint.get("epoch"), "global_step": checkpoint.get("global_step"),
            "bytes": target.stat().st_size}


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=2000, help="randomised training-family scenes (train + val)")
    parser.add_argument("--test-scenes", type=int, default=200, help="randomised scenes of the unseen test families")
    parser.add_argument("--budget-min", type=float, default=40.0, help="training minutes per modality")
    parser.add_argument("--anneal-min", type=float, default=0.0,
                        help="then this many minutes at --anneal-lr from the selected checkpoint (0: none; the "
                             "shipped file: 20)")
    parser.add_argument("--anneal-lr", type=float, default=1e-4, help="learning rate of the anneal run")
    parser.add_argument("--model", default="effgrasp_half",
                        help="a conf/model choice (effgrasp_half: width 0.5, the best of the widths measured at 30 "
                             "CPU-minutes, weights/README.md; effgrasp_lite, effgrasp, ...)")
    parser.add_argument("--modalities", nargs="+", default=["d", "rgbd"], choices=["d", "rgb", "rgbd"])
    parser.add_argument("--res", type=int, default=300, help="render size of the scenes (pixels)")
    parser.add_argument("--shape", default="urdf", choices=["urdf", "mixed"],
                        help="objects: random_urdfs only, or mixed with flat rods, cylinders and slabs")
    parser.add_argument("--output-size", type=int, default=224, help="network input side (pixels)")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--max-epochs", type=int, default=1000, help="epoch cap (the time budget usually ends first)")
    parser.add_argument("--epoch-steps", type=int, default=None,
                        help="cut each epoch at this many batches (trainer.limit_train_batches; each epoch draws "
                             "another shuffled part of the scenes): with more scenes than a run's budget shows, so "
                             "that its epochs end, validate and leave checkpoints to choose from (None: whole epochs)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--depth-norm", default="table", choices=["mean", "table", "table_bg"],
                        help="the depth input's normalisation (data.depth_norm; table: view-robust, the shipped file's)")
    parser.add_argument("--data-dir", default="data/synthetic-randomized", help="where the scenes are kept")
    parser.add_argument("--regenerate", action="store_true",
                        help="replace the scenes of another set found in --data-dir (never done without it)")
    parser.add_argument("--runs-dir", default="outputs/pretrain/runs",
                        help="where the training runs go; a run found there with the same settings is resumed (or "
                             "reused when finished), one with other settings refused")
    parser.add_argument("--out", default="outputs/pretrain/weights",
                        help="where the checkpoints and the model card go (copy a file to weights/ to ship it)")
    parser.add_argument("--weights-dtype", default="bfloat16", choices=["bfloat16", "float32"])
    parser.add_argument("--select-root", default=None,
                        help="choose each run's checkpoint on the labelled views of this folder (e.g. "
                             "../shared/data/jacquard) instead of the synthetic val; every epoch's checkpoint is kept")
    parser.add_argument("--select-data", default="jacquard", help="the data config that reads --select-root")
    parser.add_argument("--select-depths", nargs="+", default=["perfect", "stereo"],
                        help="the depth files of --select-root scored (data.dataset.depth), pooled")
    parser.add_argument("--train-override", action="append", default=[], metavar="KEY=VALUE",
                        help="extra effgrasp-train override (repeatable), e.g. trainer=gpu")
    return parser.parse_args(argv)


def pretrain(args: argparse.Namespace, command: str) -> list[dict[str, Any]]:
    """Generate, train each modality, write the weights and the card; returns one record per weights file."""
    from effgrasp.config import write_json
    from effgrasp.synth.generate import ensure_scenes

    data_dir, out = Path(args.data_dir), Path(args.out)
    ranges = Randomization()
    generation_s = 0.0
    for part, count, seed in (("train", args.scenes, args.seed), ("test", args.test_scenes, args.seed + 1)):
        generation_s += ensure_scenes(data_dir / part, count, regenerate=args.regenerate, res=args.res, seed=seed,
                                      objects=part, shape=args.shape, randomize=True, randomization=ranges,
                                      progress=False)
    planned = []
    for modality in args.modalities:  # every run's settings are checked before any of them trains
        run_dir = Path(args.runs_dir) / f"{args.model}-{modality}"
        overrides = train_overrides(args, modality, run_dir)
        check_run_record(run_dir, overrides)
        planned.append((modality, run_dir, overrides))
    if args.select_root:
        check_selection(args)
    runs = []
    for modality, run_dir, overrides in planned:
        train_or_reuse(run_dir, overrides)
        if args.select_root:
            select_on_views(run_dir, args)
        if args.anneal_min > 0:  # a second, low-learning-rate run from the first one's selected checkpoint
            first = (run_dir, overrides)
            start = selected_checkpoint(run_dir)
            run_dir = run_dir.with_name(f"{run_dir.name}-anneal")
            overrides = anneal_overrides(args, modality, run_dir, start)
            train_or_reuse(run_dir, overrides)
            if args.select_root:
                select_on_views(run_dir, args)
                kept, annealed = views_right(first[0]), views_right(run_dir)
                if kept > annealed:  # the anneal lost on the views: its start is the file
                    log.info("%s: its start %s has more right on the views (%d against %d): the file is the start",
                             run_dir.name, start.name, kept, annealed)
                    run_dir, overrides = first
        runs.append(finished_run(args, modality, run_dir, out, command, overrides))
    write_card_block(out / "README.md", model_card(args, runs, generation_s, command, ranges))
    write_json(Path(args.runs_dir) / "pretrain.json", {"runs": runs, "generation_s": generation_s})
    return runs


RUN_RECORD = "pretrain_run.json"  # in each run folder: the effgrasp-train overrides that made the run


def check_run_record(run_dir: Path, overrides: list[str]) -> None:
    """`effgrasp.run_record.check_run_record` with this tool's record name (`RUN_RECORD`)."""
    run_record.check_run_record(run_dir, overrides, record=RUN_RECORD)


def train_or_reuse(run_dir: Path, overrides: list[str]) -> None:
    """Run ``effgrasp-train`` with ``overrides`` into ``run_dir``, unless it finished earlier with these very
    overrides (a finished ``metrics.json``: reused); an interrupted run (a ``last.ckpt``, no metrics) of
    the same overrides is resumed; a run of other overrides is refused (:func:`check_run_record`).  The
    overrides are recorded in ``run_dir/RUN_RECORD`` before training starts."""
    from hydra import compose, initialize_config_dir

    from effgrasp.checks import finished_metrics
    from effgrasp.config import CONF_DIR
    from effgrasp.train import train

    check_run_record(run_dir, overrides)
    if finished_metrics(run_dir) is not None:
        log.info("%s finished earlier with the same settings: reusing it", run_dir)
        return
    resume = (run_dir / "checkpoints" / "last.ckpt").is_file()
    run_record.write_run_record(run_dir, overrides, record=RUN_RECORD)
    if resume:  # interrupted: resume (ckpt_path=last semantics)
        log.info("resuming %s from its last checkpoint", run_dir)
        overrides = [*overrides, "ckpt_path=last"]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        train(compose(config_name="train", overrides=overrides), overrides=overrides)


def selected_checkpoint(run_dir: Path) -> Path:
    """The checkpoint a finished run chose: on real views when it was (``REAL_SELECTION``), else on val (its
    ``metrics.json``), else its ``last.ckpt``."""
    chosen = run_dir / REAL_SELECTION
    if chosen.is_file():
        return Path(json.loads(chosen.read_text())["chosen"])
    metrics = json.loads((run_dir / "metrics.json").read_text())
    return Path(metrics.get("checkpoint") or run_dir / "checkpoints" / "last.ckpt")


REAL_SELECTION = "real_selection.json"  # in a run folder chosen on real views: every checkpoint's counts


def views_right(run_dir: Path) -> int:
    """The right top-1 grasps on the selection views, pooled over their depth files, of the checkpoint that
    ``run_dir`` chose on them (its ``REAL_SELECTION`` record)."""
    record = json.loads((run_dir / REAL_SELECTION).read_text())
    return next(row["pooled"][0] for row in record["checkpoints"] if row["path"] == record["chosen"])


def selection_overrides(args: argparse.Namespace, depth: str) -> list[str]:
    """The ``effgrasp-eval`` overrides that read the selection views with one depth file."""
    overrides = [f"data={args.select_data}", f"data.root={args.select_root}", f"data.dataset.depth={depth}"]
    return [*overrides, "data.test_root=null"] if args.select_data == "synthetic" else overrides


_EPOCH_FILE = re.compile(r"^epoch(\d+)")  # conf/callbacks/default.yaml: "epoch{epoch:03d}-val_acc{...}"


def epoch_checkpoints(run_dir: Path) -> dict[int, Path]:
    """``{epoch: checkpoint}`` of every epoch a run kept (``checkpoints/epoch*.ckpt``, not ``last.ckpt``), the
    epoch read from the file name; where an epoch has two files (a run killed between its two checkpoint saves
    redoes the epoch and Lightning writes ``...-v1.ckpt``), the newer one, resolved paths."""
    found: dict[int, Path] = {}
    for path in sorted((run_dir / "checkpoints").glob("epoch*.ckpt")):
        epoch = int(_EPOCH_FILE.match(path.name).group(1))
        if epoch not in found or path.stat().st_mtime_ns > found[epoch].stat().st_mtime_ns:
            found[epoch] = path.resolve()
    return dict(sorted(found.items()))


def _files_stamp(paths: list[Path]) -> list[list]:
    return [[str(path), path.stat().st_size, path.stat().st_mtime_ns] for path in paths]


def views_stamp(root: Path) -> list[int]:
    """``[files, bytes]`` under the selection views' folder: a record scored on another set of files is not
    reused."""
    files = [path for path in root.rglob("*") if path.is_file()]
    return [len(files), sum(path.stat().st_size for path in files)]


def check_selection(args: argparse.Namespace) -> None:
    """Before any training: the selection views' folder exists and each ``--select-depths`` reading of it composes
    (``effgrasp-eval``'s config; a data config without that depth key fails here, not after the first run)."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from effgrasp.config import CONF_DIR
    from effgrasp.errors import ConfigError

    if not Path(args.select_root).is_dir():
        raise ConfigError(f"--select-root {args.select_root}: no such folder")
    for depth in args.select_depths:
        try:
            with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
                compose(config_name="eval", overrides=["split=all", *selection_overrides(args, depth)])
        except (HydraException, OmegaConfBaseException) as err:
            raise ConfigError(f"--select-data {args.select_data} --select-depths {depth}: "
                              f"{str(err).splitlines()[0]}") from None


def select_on_views(run_dir: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Score each of ``run_dir``'s epoch checkpoints on the selection views (module doc) and write
    ``run_dir/REAL_SELECTION``: ``{"views": {"data", "root", "depths", "files"}, "checkpoints": [{"path", "epoch",
    "correct": {depth: k}, "n": {depth: n}, "pooled": [k, n]}], "stamp": [[path, bytes, mtime_ns], ...],
    "chosen": path}``.  A record of the same views (settings and files) and the same checkpoint files is reused
    (a finished run that is reused is not scored again); a new or rewritten checkpoint is scored anew."""
    from effgrasp.config import write_json
    from effgrasp.errors import RunDirError
    from effgrasp.eval import evaluate_all

    root = Path(args.select_root).resolve()
    views = {"data": args.select_data, "root": str(root), "depths": list(args.select_depths),
             "files": views_stamp(root)}
    checkpoints = epoch_checkpoints(run_dir)
    if not checkpoints:
        raise RunDirError(f"run folder {run_dir} has no epoch checkpoint (checkpoints/epoch*.ckpt) to choose on real "
                          "views from; remove it or pass another --runs-dir")
    stamp = _files_stamp(list(checkpoints.values()))
    record_path = run_dir / REAL_SELECTION
    if record_path.is_file():
        record = json.loads(record_path.read_text())
        if record.get("views") == views and record.get("stamp") == stamp:
            return record
    scored = []
    for epoch, checkpoint in checkpoints.items():
        row: dict[str, Any] = {"path": str(checkpoint), "epoch": epoch, "correct": {}, "n": {}}
        for depth in args.select_depths:
            figures = evaluate_all(checkpoint, selection_overrides(args, depth),
                                   run_dir / "real_selection" / checkpoint.stem / depth)
            row["correct"][depth], row["n"][depth] = figures["correct"], figures["n"]
        row["pooled"] = [sum(row["correct"].values()), sum(row["n"].values())]
        log.info("%s on %s: %s", checkpoint.name, views["root"], row["correct"])
        scored.append(row)
    best = max(scored, key=lambda row: (row["pooled"][0], row["epoch"]))
    record = {"views": views, "checkpoints": scored, "stamp": stamp, "chosen": best["path"]}
    write_json(record_path, record)
    return record


def anneal_overrides(args: argparse.Namespace, modality: str, run_dir: Path, start: Path) -> list[str]:
    """The overrides of the anneal run: the same data and model as the first run, ``--anneal-min`` minutes at
    ``--anneal-lr`` from the first run's selected checkpoint ``start`` (``init_from``: weights only, a fresh
    optimiser), seed + 1 (another order of the same scenes). A ``--train-override init_from=...`` (the first run's
    start, e.g. the depth file) and its ``init_input`` are not passed on: the anneal starts from ``start``, whose
    input layer is already the run's."""
    first = train_overrides(args, modality, run_dir, budget_min=args.anneal_min, seed=args.seed + 1)
    kept = [o for o in first if not o.lstrip("+").startswith(("init_from=", "init_input="))]
    return [*kept, f"init_from={start}", f"module.optimizer.lr={args.anneal_lr}"]


def finished_run(args: argparse.Namespace, modality: str, run_dir: Path, out: Path, command: str,
                 overrides: list[str]) -> dict[str, Any]:
    """Write the weights file of a finished run (its ``metrics.json`` is there) and return its record."""
    metrics = json.loads((run_dir / "metrics.json").read_text())
    selected = selected_checkpoint(run_dir)
    name = f"{args.model}-{modality}.ckpt"
    real = json.loads((run_dir / REAL_SELECTION).read_text()) if (run_dir / REAL_SELECTION).is_file() else None
    extra = {"command": command, "overrides": overrides, "metrics": metrics, "real_selection": real}
    written = slim_checkpoint(selected, out / name, getattr(torch, args.weights_dtype), extra)
    log.info("wrote %s (%d bytes) from %s", out / name, written["bytes"], selected)
    return {"file": name, "modality": modality, "metrics": metrics, "run_dir": str(run_dir), "real_selection": real,
            **written}


def main(argv: list[str] | None = None) -> None:
    """``python -m effgrasp.pretrain``: bad input ends with one line ``effgrasp-pretrain: error: ...``."""
    from effgrasp.errors import USER_ERRORS

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    args = parse(argv)
    command = "python -m effgrasp.pretrain " + shlex.join(sys.argv[1:] if argv is None else argv)
    try:
        runs = pretrain(args, command)
    except USER_ERRORS as err:
        print(f"effgrasp-pretrain: error: {err}", file=sys.stderr)
        sys.exit(2)
    for run in runs:
        test = run["metrics"].get("test", {})
        print(f"{Path(args.out) / run['file']}: val top-1 {percent(run['metrics']['val'].get('acc'))}, "
              f"test top-1 {percent(test.get('acc'))} (unseen objects, synthetic)")
    print(f"model card: {Path(args.out) / 'README.md'}")


if __name__ == "__main__":
    main()
