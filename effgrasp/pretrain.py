"""``make pretrain``: sensor-realistic synthetic pretraining of EffGraspNet, written to ``outputs/pretrain/weights/``.

    python -m effgrasp.pretrain [--scenes 2000] [--test-scenes 200] [--budget-min 40] [--anneal-min 0]
                                [--model effgrasp_half] [--modalities d rgbd] [--output-size 224] [--out DIR]
                                [--train-override K=V ...]

1. Generates (or reuses, when ``manifest.json`` matches) domain-randomised scenes
   (`effgrasp.synth.generate_scenes` with ``randomize=True``: camera scale / FOV / tilt / principal point, table
   height and tilt, 1-2 objects of 3-15 cm and flat clutter, lighting and colours, a depth-sensor model) under
   ``--data-dir``: ``train/`` of the training object families, ``test/`` of the unseen test families.
2. For each modality trains ``--model`` with `effgrasp.train.train` on ``data=synthetic`` reading the **noisy
   sensor depth** (``data.dataset.depth=stereo``, holes filled by the reader's inpainting as for real files),
   for at most ``--budget-min`` minutes of training each (Lightning ``max_time``) at the hardware's default
   precision; the checkpoint is chosen on val (held-out scenes of the training objects); test = the unseen
   objects' scenes, evaluated once.  With ``--anneal-min M`` a second run (``<run>-anneal``) starts from that
   checkpoint (``init_from``) and trains ``M`` minutes more at ``--anneal-lr`` (1e-4), selecting on val again:
   the shipped file's recipe (the constant 1e-3 of the first run leaves val swinging between epochs).
3. Writes ``<out>/<model>-<modality>.ckpt`` (the selected checkpoint's ``net.*`` weights as ``--weights-dtype``
   plus the run description: what `effgrasp.config.load_checkpoint`, ``effgrasp-eval`` / ``effgrasp-predict
   ckpt_path=`` and ``effgrasp-train init_from=`` read) and the model card ``<out>/README.md`` filled from each
   run's ``metrics.json``.  The training runs stay in ``--runs-dir``.
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
from pathlib import Path
from typing import Any

import torch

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
        f"++trainer.max_time={trainer_max_time(budget_min)}",
        f"seed={seed}", f"paths.output_dir={run_dir}", f"data.depth_norm={args.depth_norm}", *args.train_override,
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


def _percent(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.1f} %"


def model_card(args: argparse.Namespace, runs: list[dict[str, Any]], generation_s: float, command: str) -> str:
    """The Markdown model card ``weights/README.md`` from the runs' figures."""
    rows = ["| file | params | size | epochs / steps | train time | val top-1 | test top-1 (unseen objects) | test top-5 |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for run in runs:
        metrics = run["metrics"]
        rows.append(f"| `{run['file']}` | {metrics['params']:,} | {run['bytes'] / 1e6:.1f} MB | "
                    f"{run['epoch'] + 1} / {run['global_step']} | {metrics['seconds'] / 60:.1f} min | "
                    f"{_percent(metrics['val'].get('acc'))} | {_percent(metrics.get('test', {}).get('acc'))} | "
                    f"{_percent(metrics.get('test', {}).get('acc_topk'))} |")
    n = runs[0]["metrics"]["n"] if runs else {}
    anneal = (f", then {args.anneal_min:g} min at learning rate {args.anneal_lr:g} from the selected checkpoint "
              "(a second run, `<model>-<modality>-anneal`, whose own val choice is the file)" if args.anneal_min > 0 else "")
    mixed = " (half of the objects flat rods, cylinders and slabs: `--shape mixed`)" if args.shape == "mixed" else ""
    return f"""# Pretrained weights

EffGraspNet (`model={args.model}`) pretrained on domain-randomised synthetic scenes only (`make pretrain`,
`effgrasp/pretrain.py`); no real image was used.

## Data
- {args.scenes} randomised scenes of the training object families (`random_urdfs` ids not divisible by 5),
  split image-wise into train / val ({n.get('train')} / {n.get('val')}); {args.test_scenes} scenes of the unseen test
  families (ids divisible by 5) as the test part ({n.get('test')}); {args.res}² renders resized to
  {args.output_size}², seed {args.seed}; generation took {generation_s / 60:.1f} min (0 = reused).
- Randomised per scene (`effgrasp/synth/randomize.py`, values in each `scene.json`): image scale 200-1700 px/m at
  300², FOV 40-70°, camera tilt 0-50° at any azimuth, principal point ±6 px; a finite table over a floor with a
  wall and clutter beyond it in 70 % of the scenes (else the endless plane); 1-2 objects of 3-15 cm plus flat
  plates{mixed}, table colour / texture, lighting, white balance, gamma, noise.
- Depth input: the simulated **sensor** depth (`data.dataset.depth=stereo`: a stereo or structured-light model,
  or none, as z or Euclidean range; holes inpainted by the reader as real files are), normalised with
  `data.depth_norm={args.depth_norm}`; labels come from the perfect depth.

## Budget and figures
At most {args.budget_min:g} min of training per file on this machine's CPU at the default precision
(`effgrasp/precision.py`), batch {args.batch_size}{anneal}; checkpoint chosen on **val**, **test** evaluated once
on the unseen objects' synthetic scenes with the rectangle metric (top-1, angle < 30° and IoU > 0.25).

{chr(10).join(rows)}

Real-camera figures (zero-shot on Cornell / Jacquard, fine-tuned vs from scratch) are not produced by
`make pretrain`; they belong here with their split and budget when measured.

## Reproduce
```bash
{command}
```

## Use
```bash
.venv/bin/effgrasp-predict ckpt_path=weights/{args.model}-d.ckpt rgb=RGB.png depth=DEPTH.png depth_scale=0.001 out=preds/
.venv/bin/effgrasp-eval ckpt_path=weights/{args.model}-rgbd.ckpt data=cornell data.root=PATH split=test
.venv/bin/effgrasp-train init_from=weights/{args.model}-d.ckpt data=cornell data.root=PATH trainer.max_epochs=20
```
`init_from` takes the architecture and modality from the file (see `conf/train.yaml`), starts a new run with a
fresh optimiser and, with `freeze=encoder freeze_epochs=N`, keeps the encoder fixed for the first N epochs.

## Continue the pretraining on a GPU
More scenes and time, same script: `python -m effgrasp.pretrain --scenes 20000 --test-scenes 1000
--budget-min 120 --output-size 300 --train-override trainer=gpu` (scenes are generated on the CPU at
≥ 300/min; `--data-dir` keeps them for later runs), or continue these weights on new scenes with
`effgrasp-train init_from=weights/{args.model}-rgbd.ckpt data=synthetic data.root=... data.dataset.depth=stereo trainer=gpu`.
"""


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
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--depth-norm", default="table", choices=["mean", "table"],
                        help="the depth input's normalisation (data.depth_norm; table: view-robust, the shipped file's)")
    parser.add_argument("--data-dir", default="data/synthetic-randomized", help="where the scenes are kept")
    parser.add_argument("--runs-dir", default="outputs/pretrain/runs",
                        help="where the training runs go; a run found there is resumed (or reused when finished)")
    parser.add_argument("--out", default="outputs/pretrain/weights",
                        help="where the checkpoints and the model card go (copy a file to weights/ to ship it)")
    parser.add_argument("--weights-dtype", default="bfloat16", choices=["bfloat16", "float32"])
    parser.add_argument("--train-override", action="append", default=[], metavar="KEY=VALUE",
                        help="extra effgrasp-train override (repeatable), e.g. trainer=gpu")
    return parser.parse_args(argv)


def pretrain(args: argparse.Namespace, command: str) -> list[dict[str, Any]]:
    """Generate, train each modality, write the weights and the card; returns one record per weights file."""
    from effgrasp.config import write_json
    from effgrasp.synth.generate import ensure_scenes

    data_dir, out = Path(args.data_dir), Path(args.out)
    # the shape is recorded in the manifest only when it is not the default, so older sets stay reusable
    shape = {} if args.shape == "urdf" else {"shape": args.shape}
    generation_s = ensure_scenes(data_dir / "train", args.scenes, res=args.res, seed=args.seed, objects="train",
                                 randomize=True, progress=False, **shape)
    generation_s += ensure_scenes(data_dir / "test", args.test_scenes, res=args.res, seed=args.seed + 1,
                                  objects="test", randomize=True, progress=False, **shape)
    runs = []
    for modality in args.modalities:
        run_dir = Path(args.runs_dir) / f"{args.model}-{modality}"
        overrides = train_overrides(args, modality, run_dir)
        train_or_reuse(run_dir, overrides)
        if args.anneal_min > 0:  # a second, low-learning-rate run from the first one's selected checkpoint
            start = selected_checkpoint(run_dir)
            run_dir = run_dir.with_name(f"{run_dir.name}-anneal")
            overrides = anneal_overrides(args, modality, run_dir, start)
            train_or_reuse(run_dir, overrides)
        runs.append(finished_run(args, modality, run_dir, out, command, overrides))
    write_card_block(out / "README.md", model_card(args, runs, generation_s, command))
    write_json(Path(args.runs_dir) / "pretrain.json", {"runs": runs, "generation_s": generation_s})
    return runs


def train_or_reuse(run_dir: Path, overrides: list[str]) -> None:
    """Run ``effgrasp-train`` with ``overrides`` into ``run_dir``, unless it finished earlier (its
    ``metrics.json`` is there: reused); an interrupted run (a ``last.ckpt``, no metrics) is resumed."""
    from hydra import compose, initialize_config_dir

    from effgrasp.config import CONF_DIR
    from effgrasp.train import train

    if (run_dir / "metrics.json").is_file():
        log.info("%s finished earlier: reusing it", run_dir)
        return
    if (run_dir / "checkpoints" / "last.ckpt").is_file():  # interrupted: resume (ckpt_path=last semantics)
        log.info("resuming %s from its last checkpoint", run_dir)
        overrides = [*overrides, "ckpt_path=last"]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        train(compose(config_name="train", overrides=overrides), overrides=overrides)


def selected_checkpoint(run_dir: Path) -> Path:
    """The checkpoint a finished run selected on val (its ``metrics.json``), else its ``last.ckpt``."""
    metrics = json.loads((run_dir / "metrics.json").read_text())
    return Path(metrics.get("checkpoint") or run_dir / "checkpoints" / "last.ckpt")


def anneal_overrides(args: argparse.Namespace, modality: str, run_dir: Path, start: Path) -> list[str]:
    """The overrides of the anneal run: the same data and model as the first run, ``--anneal-min`` minutes at
    ``--anneal-lr`` from the first run's selected checkpoint ``start`` (``init_from``: weights only, a fresh
    optimiser), seed + 1 (another order of the same scenes)."""
    return [*train_overrides(args, modality, run_dir, budget_min=args.anneal_min, seed=args.seed + 1),
            f"init_from={start}", f"module.optimizer.lr={args.anneal_lr}"]


def finished_run(args: argparse.Namespace, modality: str, run_dir: Path, out: Path, command: str,
                 overrides: list[str]) -> dict[str, Any]:
    """Write the weights file of a finished run (its ``metrics.json`` is there) and return its record."""
    metrics = json.loads((run_dir / "metrics.json").read_text())
    selected = selected_checkpoint(run_dir)
    name = f"{args.model}-{modality}.ckpt"
    extra = {"command": command, "overrides": overrides, "metrics": metrics}
    written = slim_checkpoint(selected, out / name, getattr(torch, args.weights_dtype), extra)
    log.info("wrote %s (%d bytes) from %s", out / name, written["bytes"], selected)
    return {"file": name, "metrics": metrics, "run_dir": str(run_dir), **written}


CARD_BEGIN, CARD_END = "<!-- make pretrain: begin -->", "<!-- make pretrain: end -->"


def write_card_block(path: Path, card: str) -> None:
    """Write ``card`` into ``path`` between :data:`CARD_BEGIN` and :data:`CARD_END`, replacing only that
    block (appended when the file has none): the hand-written rest of the file stays as it is."""
    block = f"{CARD_BEGIN}\n{card.rstrip()}\n{CARD_END}\n"
    text = path.read_text() if path.is_file() else ""
    if CARD_BEGIN in text and CARD_END in text:
        head, rest = text.split(CARD_BEGIN, 1)
        text = head + block + rest.split(CARD_END, 1)[1].lstrip("\n")
    else:
        text = (text.rstrip() + "\n\n" if text.strip() else "") + block
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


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
        print(f"{Path(args.out) / run['file']}: val top-1 {_percent(run['metrics']['val'].get('acc'))}, "
              f"test top-1 {_percent(test.get('acc'))} (unseen objects, synthetic)")
    print(f"model card: {Path(args.out) / 'README.md'}")


if __name__ == "__main__":
    main()
