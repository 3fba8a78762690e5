"""The model card of ``make pretrain`` (`effgrasp.pretrain`): the Markdown block it writes into
``<out>/README.md`` (between :data:`CARD_BEGIN` and :data:`CARD_END`, the hand-written rest of the file kept),
filled from each run's ``metrics.json``, the randomisation ranges the scenes were drawn from
(`randomization_summary`), the checkpoints chosen on real views (`selection_lines`) and the commands that use
the written files (`use_lines`).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from effgrasp.synth.randomize import Randomization


def percent(value: float | None) -> str:
    """A fraction as ``"12.3 %"`` (``"n/a"`` for None)."""
    return "n/a" if value is None else f"{100 * value:.1f} %"


def _span(bounds: tuple[float, float], scale: float = 1.0, unit: str = "") -> str:
    low, high = (scale * v for v in bounds)
    return f"{low:g}{unit}" if low == high else f"{low:g}-{high:g}{unit}"


def _share(probability: float) -> str:
    return f"{100 * probability:.0f} %"


def randomization_summary(ranges: Randomization, mixed: bool = False) -> str:
    """The card's sentences on what each scene draws, written from ``ranges`` (the values
    `effgrasp.synth.randomize.draw` uses), with the shares of all scenes where one draw depends on another."""
    finite, wall = ranges.table_finite, ranges.table_finite * ranges.wall
    low, high = (int(v) for v in ranges.floor_clutter)
    clutter = finite * (1.0 - 1.0 / (high - low + 1)) if low == 0 else finite
    clean = ranges.clean_sensor
    kinect = (1.0 - clean) * ranges.kinect
    plates = "" if ranges.distractors[1] == 0 else f" plus {_span(ranges.distractors)} flat plates"
    meshes = 1.0 - ranges.tall_box - ranges.thin - ranges.long_middle
    flat = " (half of the meshes' share flat rods, cylinders and slabs: `--shape mixed`)" if mixed else ""
    families = (f": {_share(ranges.tall_box)} tall boxes ({_span(ranges.tall_height, 100.0)} cm), "
                f"{_share(ranges.thin)} thin things under 1.6 cm ({_span(ranges.thin_length, 100.0)} cm long: plates, "
                f"sticks, pens, cables, glasses, tools), {_share(ranges.long_middle)} long objects "
                f"({_span(ranges.long_length, 100.0)} cm, graspable in the middle) and {_share(meshes)} random_urdfs "
                f"meshes of {_span(ranges.extent, 100.0)} cm{flat}")
    looks = (f"textures on {_share(ranges.object_texture)} of the objects ({_share(ranges.dark_object)} dark, "
             f"{_share(ranges.shiny_object)} shiny), on {_share(ranges.table_texture)} of the tables and "
             f"{_share(ranges.background_texture)} of floors and walls; light from {_span(ranges.light_elevation_deg, unit='°')} "
             f"elevation at any azimuth with cast shadows in {_share(ranges.shadow)} of the scenes; white balance, "
             f"exposure {_span(ranges.exposure)}, gamma, blur in {_share(ranges.blur)}, noise")
    return (f"image scale {_span(ranges.px_per_m)} px/m at 300², FOV {_span(ranges.fov_deg, unit='°')}, camera "
            f"tilt {_span(ranges.tilt_deg, unit='°')} at any azimuth, principal point ±{ranges.principal_px[1]:g} px; "
            f"in {_share(finite)} of the scenes a finite table ({_span(ranges.table_size)} m sides) over a floor "
            f"{_span(ranges.floor_drop)} m below, with a wall beyond the far edge in {_share(ranges.wall)} of those "
            f"({_share(wall)} of all scenes) and {_span(ranges.floor_clutter)} boxes on the floor (at least one in "
            f"{_share(clutter)} of all scenes), else the endless plane; {_span(ranges.objects)} objects{families}"
            f"{plates}; {looks}.  Sensor depth: none (the perfect depth) in {_share(clean)} of the scenes, the "
            f"structured-light model in {_share(kinect)}, the stereo model in {_share(1.0 - clean - kinect)}; "
            f"written as Euclidean range instead of z in {_share(ranges.range_depth)}")


def use_lines(out: Path, runs: list[dict[str, Any]]) -> list[str]:
    """The card's example commands, one set per written file (the inputs its modality reads)."""
    lines = []
    for run in runs:
        path, modality = out / run["file"], run["modality"]
        inputs = " ".join([*(["rgb=RGB.png"] if "rgb" in modality else []),
                           *(["depth=DEPTH.png depth_scale=0.001"] if "d" in modality.replace("rgb", "") else [])])
        lines += [f".venv/bin/effgrasp-predict ckpt_path={path} {inputs} out=preds/",
                  f".venv/bin/effgrasp-eval ckpt_path={path} data=cornell data.root=PATH split=all",
                  f".venv/bin/effgrasp-train init_from={path} data=cornell data.root=PATH trainer.max_epochs=20"]
    return lines


def selection_lines(runs: list[dict[str, Any]]) -> list[str]:
    """The card's lines on the files chosen on real views (``--select-root``): the views, each candidate
    checkpoint's pooled count, the choice; none for files chosen on val."""
    lines = []
    for run in runs:
        real = run.get("real_selection")
        if not real:
            continue
        views = real["views"]
        counts = ", ".join(f"epoch {row['epoch']} {row['pooled'][0]}/{row['pooled'][1]}" for row in real["checkpoints"])
        chosen = next(row for row in real["checkpoints"] if row["path"] == real["chosen"])
        lines.append(f"- `{run['file']}` (run `{Path(run['run_dir']).name}`) was chosen on **real views**, not on val: "
                     f"`data={views['data']}` at "
                     f"`{views['root']}`, depth files {', '.join(views['depths'])}, top-1 right summed over them: "
                     f"{counts}; chosen epoch {chosen['epoch']} ({chosen['pooled'][0]}/{chosen['pooled'][1]}). Its "
                     "figures on those views are selection figures, not zero-shot ones; the val / test columns "
                     "above are the val-chosen checkpoint's (the run's metrics.json).")
    return lines


def model_card(args: argparse.Namespace, runs: list[dict[str, Any]], generation_s: float, command: str,
               ranges: Randomization | None = None) -> str:
    """The Markdown model card (``<out>/README.md``, between :data:`CARD_BEGIN` and :data:`CARD_END`) from the
    runs' figures and the randomisation ``ranges`` the scenes were drawn from (None: the defaults)."""
    ranges = ranges or Randomization()
    of_val = " of the val choice" if args.select_root else ""  # the run's metrics.json: its val-chosen checkpoint
    rows = [f"| file | params | size | epochs / steps | train time | val top-1{of_val} | test top-1{of_val} (unseen "
            f"objects) | test top-5{of_val} |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for run in runs:
        metrics = run["metrics"]
        rows.append(f"| `{run['file']}` | {metrics['params']:,} | {run['bytes'] / 1e6:.1f} MB | "
                    f"{run['epoch'] + 1} / {run['global_step']} | {metrics['seconds'] / 60:.1f} min | "
                    f"{percent(metrics['val'].get('acc'))} | {percent(metrics.get('test', {}).get('acc'))} | "
                    f"{percent(metrics.get('test', {}).get('acc_topk'))} |")
    n = runs[0]["metrics"]["n"] if runs else {}
    anneal = (f", then {args.anneal_min:g} min at learning rate {args.anneal_lr:g} from the selected checkpoint "
              + ("(a second run, `<model>-<modality>-anneal`, whose own real-view choice is the file unless its start "
                 "has more right on the views; the lines below name the run the file came from)" if args.select_root else
                 "(a second run, `<model>-<modality>-anneal`, whose own val choice is the file)")
              if args.anneal_min > 0 else "")
    chosen_on = "**real views** (below)" if args.select_root else "**val**"
    selected = selection_lines(runs)
    used = ("no real image was trained on; labelled real views chose the checkpoints (below)" if args.select_root
            else "no real image was used")
    real_figures = ("Other real-camera figures (Cornell, other cameras; fine-tuned vs from scratch)" if args.select_root
                    else "Real-camera figures (zero-shot on Cornell / Jacquard, fine-tuned vs from scratch)")
    out = Path(args.out)
    first = out / runs[0]["file"] if runs else out / f"{args.model}-{args.modalities[0]}.ckpt"
    return f"""# Pretrained weights

EffGraspNet (`model={args.model}`) pretrained on domain-randomised synthetic scenes only (`make pretrain`,
`effgrasp/pretrain.py`); {used}.

## Data
- {args.scenes} randomised scenes of the training object families (`random_urdfs` ids not divisible by 5),
  split image-wise into train / val ({n.get('train')} / {n.get('val')}); {args.test_scenes} scenes of the unseen test
  families (ids divisible by 5) as the test part ({n.get('test')}); {args.res}² renders resized to
  {args.output_size}², seed {args.seed}; generation took {generation_s / 60:.1f} min (0 = reused).
- Randomised per scene (`effgrasp/synth/randomize.py`, values in each `scene.json`): {randomization_summary(ranges, args.shape == "mixed")}.
- Depth input: the simulated **sensor** depth (`data.dataset.depth=stereo`; holes inpainted by the reader as
  real files are), normalised with `data.depth_norm={args.depth_norm}`; labels come from the perfect depth.

## Budget and figures
At most {args.budget_min:g} min of training per file on this machine's CPU at the default precision
(`effgrasp/precision.py`), batch {args.batch_size}{anneal}; checkpoint chosen on {chosen_on}, **test** evaluated once
(on the val choice) on the unseen objects' synthetic scenes with the rectangle metric (top-1, angle < 30° and IoU > 0.25).

{chr(10).join(rows)}
{chr(10) + chr(10).join(selected) + chr(10) if selected else ""}
{real_figures} are not produced by
`make pretrain`; they belong here with their split and budget when measured.

## Reproduce
```bash
{command}
```

## Use
Copy a file to `weights/` to ship it; as written:
```bash
{chr(10).join(use_lines(out, runs))}
```
`init_from` takes the architecture, the modality, `data.depth_norm` and `data.output_size` from the file unless
given (see `conf/train.yaml`), starts a new run with a fresh optimiser and, with `freeze=encoder
freeze_epochs=N`, keeps the encoder fixed for the first N epochs.

## Continue the pretraining on a GPU
More scenes and time, same script: `python -m effgrasp.pretrain --scenes 20000 --test-scenes 1000
--budget-min 120 --output-size 300 --train-override trainer=gpu` (scenes are generated on the CPU at
≥ 300/min; `--data-dir` keeps them for later runs), or continue these weights on new scenes with
`effgrasp-train init_from={first} data=synthetic data.root=... data.dataset.depth=stereo trainer=gpu`.
"""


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
