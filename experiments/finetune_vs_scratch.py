"""Fine-tuned from pretraining vs trained from scratch on real Cornell images, object-wise folds (issue 11).

    .venv/bin/python -m experiments.finetune_vs_scratch --root ../shared/data/cornell --folds 0 1 2 3 4

Two arms of `experiments.five_folds` (which runs them): for each fold of the object-wise split
(``data.split=object``; an object's run of images never crosses parts), two ``effgrasp-train`` runs go side by
side, one intra-op thread each, with the same data, seed and wall-clock budget (``++trainer.max_time``): one with
``init_from=--init`` (the pretrained weights) and ``--finetune-extra``, one from random weights.  Each selects its
checkpoint on val and tests it once (what ``effgrasp-train`` does); the label-free centre crop and the exact
rectangle metric are the data config's defaults.

A finished run under ``--work/<arm>/fold<F>/`` is reused when it was made with the same settings, so an
interrupted sweep continues (an unfinished one starts again from nothing); one made with other settings is
refused in one line naming what differs, and the first failing run stops the sweep (`experiments.five_folds`).  Writes ``--work/finetune_vs_scratch.json`` and ``.md``: per fold
and arm val and test top-1 with their image counts, and the pooled test figure over the folds run (each image of
the dataset is a test image in exactly one fold, so all five folds test every image once).

With both arms, each fold's test images are also paired (every run's test stage writes ``predictions.csv``,
`effgrasp.predictions`): the 2 × 2 table of the fold (both right, only fine-tuned, only scratch, both wrong)
and, pooled over the folds, the difference fine-tuned − scratch with Newcombe's paired 95 % interval and the
exact McNemar p (`effgrasp.compare`); the same as ``effgrasp-compare --work/finetune/fold* --
--work/scratch/fold*``. A fold whose runs have no ``predictions.csv`` is left out of the paired figures and named.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from experiments import five_folds

ARMS = ("finetune", "scratch")
PAIRED_KEYS = ("both", "only_a", "only_b", "neither", "n")


def arm_overrides(arm: str, args: argparse.Namespace) -> list[str]:
    """The `five_folds` arm of ``arm``: the modality and ``--extra``, and for the fine-tune its init and recipe."""
    overrides = [f"data.modality={args.modality}", *args.extra]
    if arm == "finetune":
        overrides += [f"init_from={args.init}", *args.finetune_extra]
    return overrides


def folds_args(args: argparse.Namespace) -> argparse.Namespace:
    """The `experiments.five_folds` settings of this sweep (its arms: ``--arms``, side by side)."""
    argv = ["--root", str(args.root), "--data", args.data, "--folds", *map(str, args.folds),
            "--budget-min", str(args.budget_min), "--model", args.model, "--output-size", str(args.output_size),
            "--max-epochs", str(args.max_epochs), "--seed", str(args.seed), "--threads", str(args.threads),
            "--parallel", str(len(args.arms)), "--work", str(args.work)]
    for arm in args.arms:
        argv += ["--arm", arm, *arm_overrides(arm, args)]
    return five_folds.parse_args(argv)


def run_command(arm: str, fold: int, args: argparse.Namespace, out: Path) -> list[str]:
    """The ``effgrasp-train`` command line of one arm of one fold (`five_folds.train_command`)."""
    return five_folds.train_command(arm_overrides(arm, args), fold, folds_args(args), out)


def arm_figures(metrics: dict[str, Any]) -> dict[str, Any]:
    """Top-1 figures and image counts of one run's ``metrics.json``."""
    sizes = metrics["n"]
    val, test = metrics["val"]["acc"], metrics["test"]["acc"]
    checkpoint = Path(metrics.get("checkpoint") or "")
    return {
        "val_acc": val, "val_n": sizes["val"], "val_correct": round(val * sizes["val"]),
        "test_acc": test, "test_n": sizes["test"], "test_correct": round(test * sizes["test"]),
        "train_n": sizes["train"], "seconds": metrics["seconds"], "checkpoint": checkpoint.name,
    }


def pooled(results: dict[int, dict[str, dict[str, Any]]], arm: str) -> dict[str, Any]:
    """Test images right / tested over the folds run, for one arm."""
    correct = sum(fold[arm]["test_correct"] for fold in results.values())
    total = sum(fold[arm]["test_n"] for fold in results.values())
    return {"test_correct": correct, "test_n": total, "test_acc": correct / total if total else float("nan")}


def paired_folds(results: dict[int, dict[str, dict[str, Any]]], args: argparse.Namespace) -> dict[str, Any] | None:
    """Fine-tuned against scratch on each fold's test images (their ``predictions.csv``), pooled over the folds:
    ``{"folds": {fold: 2 x 2 table}, "pooled": effgrasp.compare.summarize(...), "unpaired": [fold, ...]}``;
    None unless both arms ran."""
    from effgrasp.compare import compare_runs
    from effgrasp.predictions import PREDICTIONS_FILE

    if not all(arm in next(iter(results.values()), {}) for arm in ARMS):
        return None
    paired = [f for f in sorted(results)
              if all((five_folds.run_dir(args, a, f) / PREDICTIONS_FILE).is_file() for a in ARMS)]
    unpaired = [f for f in sorted(results) if f not in paired]
    if not paired:
        return {"folds": {}, "pooled": None, "unpaired": unpaired}
    result = compare_runs(*([five_folds.run_dir(args, arm, f) for f in paired] for arm in ARMS))
    tables = {fold: {key: pair[key] for key in PAIRED_KEYS} for fold, pair in zip(paired, result["pairs"], strict=True)}
    return {"folds": tables, "pooled": result["pooled"], "unpaired": unpaired}


def paired_lines(paired: dict[str, Any] | None) -> list[str]:
    """The paired comparison as Markdown lines (empty without both arms)."""
    from effgrasp.compare import format_difference, format_p

    if paired is None:
        return []
    lines = ["", "Paired on each fold's test images (fine-tuned against scratch):", "",
             "| fold | both right | only fine-tuned | only scratch | both wrong |", "| --- | --- | --- | --- | --- |"]
    lines += [f"| {fold} | {t['both']} | {t['only_a']} | {t['only_b']} | {t['neither']} |"
              for fold, t in paired["folds"].items()]
    pooled = paired["pooled"]
    if pooled is not None:
        lines.append(f"| pooled ({len(paired['folds'])} folds, {pooled['n']} images) | {pooled['both']} | "
                     f"{pooled['only_a']} | {pooled['only_b']} | {pooled['neither']} |")
        lines += ["", f"Fine-tuned − scratch: **{format_difference(pooled)}**, exact McNemar {format_p(pooled['p_value'])} "
                  "(Newcombe's interval for paired proportions; the folds' images are disjoint)."]
    if paired["unpaired"]:
        lines.append(f"Folds without predictions.csv in both runs, not paired: {paired['unpaired']}.")
    return lines


def table(results: dict[int, dict[str, dict[str, Any]]], args: argparse.Namespace) -> str:
    """The markdown table of the sweep: per fold and arm val and test top-1 with counts; pooled test top-1
    with its Wilson 95 % interval."""
    from effgrasp.metrics import rate_with_interval

    recipe = f" with `{' '.join(args.finetune_extra)}`" if args.finetune_extra else ""
    lines = [f"`data={args.data}` object-wise folds, `{args.model}` `{args.modality}` at {args.output_size}², "
             f"{args.budget_min:g} min per run, {args.threads} thread(s), seed {args.seed}"
             f"{'; both arms: `' + ' '.join(args.extra) + '`' if args.extra else ''}; "
             f"fine-tuned from `{args.init}`{recipe}.", "",
             "| fold | train / val / test images | " + " | ".join(f"{a} val | {a} test" for a in args.arms) + " |",
             "| --- | --- |" + " --- | --- |" * len(args.arms)]

    def cell(figures: dict[str, Any], part: str) -> str:
        return f"{figures[part + '_acc']:.1%} ({figures[part + '_correct']}/{figures[part + '_n']})"

    for fold, arms in sorted(results.items()):
        first = arms[args.arms[0]]
        cells = " | ".join(f"{cell(arms[a], 'val')} | {cell(arms[a], 'test')}" for a in args.arms)
        lines.append(f"| {fold} | {first['train_n']} / {first['val_n']} / {first['test_n']} | {cells} |")
    pooled_cells = []
    for arm in args.arms:
        figures = pooled(results, arm)
        pooled_cells.append(f" | **{rate_with_interval(figures['test_correct'], figures['test_n'])}**")
    lines.append("| pooled test | |" + "".join(pooled_cells) + " |")
    lines += paired_lines(paired_folds(results, args))
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, required=True, help="the dataset's root (data.root)")
    parser.add_argument("--data", default="cornell", help="data config group (data=...)")
    parser.add_argument("--init", type=Path, default=Path("weights/effgrasp_lite-d.ckpt"))
    parser.add_argument("--folds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--budget-min", type=float, default=25.0)
    parser.add_argument("--model", default="effgrasp_lite")
    parser.add_argument("--modality", default="d")
    parser.add_argument("--output-size", type=int, default=224)
    parser.add_argument("--max-epochs", type=int, default=1000, help="a cap; the budget ends the runs first")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="intra-op threads of each run")
    parser.add_argument("--extra", nargs="*", default=[], help="more effgrasp-train overrides, both arms")
    parser.add_argument("--finetune-extra", nargs="*", default=[],
                        help="overrides of the fine-tune arm only (a recipe: data.mix_root=..., freeze=encoder ...)")
    parser.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS, help="which arms to run")
    parser.add_argument("--work", type=Path, default=Path("outputs/finetune_vs_scratch"))
    args = parser.parse_args(argv)
    args.root, args.init, args.work = args.root.resolve(), args.init.resolve(), args.work.resolve()
    return args


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    five_folds.run_jobs(folds_args(args))
    metrics = {(fold, arm): json.loads((five_folds.run_dir(args, arm, fold) / "metrics.json").read_text())
               for fold in args.folds for arm in args.arms}
    results = {fold: {arm: arm_figures(metrics[fold, arm]) for arm in args.arms} for fold in args.folds}
    text = table(results, args)
    (args.work / "finetune_vs_scratch.md").write_text(text)
    payload = {"folds": results, "pooled": {arm: pooled(results, arm) for arm in args.arms},
               "paired": paired_folds(results, args), "settings": {k: str(v) for k, v in vars(args).items()}}
    (args.work / "finetune_vs_scratch.json").write_text(json.dumps(payload, indent=2))
    print(text, flush=True)
    return payload


def cli(argv: list[str] | None = None) -> None:
    """``python -m experiments.finetune_vs_scratch``: a refused run folder, bad input or a failed run end with one
    line ``finetune_vs_scratch: error: ...`` and exit status 2."""
    import sys

    from effgrasp.errors import USER_ERRORS

    try:
        main(argv)
    except (five_folds.JobFailedError, *USER_ERRORS) as err:
        print(f"finetune_vs_scratch: error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    cli()
