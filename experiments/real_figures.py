"""Zero-shot figures of checkpoints on every image of real datasets, each with its count and a Wilson 95 %
interval — the way an unseen-image measurement scores a checkpoint (label-free crop, exact metric).

    .venv/bin/python -m experiments.real_figures weights/effgrasp_lite-d.ckpt [more.ckpt ...] \\
        --cornell ../shared/data/cornell --jacquard ../shared/data/jacquard --out outputs/real_figures

For each checkpoint: ``effgrasp-eval split=all`` on Cornell (its depth), Jacquard with the perfect depth and
Jacquard with the stereo depth (``data.dataset.depth=stereo``), and, with ``--synthetic DIR``, a folder of
synthetic scenes.  A dataset whose root is not given is left out.  Writes ``<out>/real_figures.{json,md}``.

The two Jacquard columns score the same scenes twice (one RGB image, two depth files each): they are two
measurements of the same images, not more images, so they are reported side by side and never pooled with
each other or with Cornell as independent views; :func:`markdown` says so and gives the count of distinct
real images (`distinct_real_images`).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from effgrasp.metrics import rate_with_interval


def datasets(args: argparse.Namespace, synthetic_name: str = "synthetic") -> dict[str, list[str]]:
    """``{column name: effgrasp-eval overrides}`` of the datasets given (``args.cornell``, ``.jacquard``,
    ``.synthetic``: roots or None; the synthetic column is called ``synthetic_name``)."""
    found: dict[str, list[str]] = {}
    if args.cornell:
        found["Cornell"] = ["data=cornell", f"data.root={args.cornell}"]
    if args.jacquard:
        found["Jacquard perfect"] = ["data=jacquard", f"data.root={args.jacquard}"]
        found["Jacquard stereo"] = ["data=jacquard", f"data.root={args.jacquard}", "data.dataset.depth=stereo"]
    if args.synthetic:
        found[synthetic_name] = ["data=synthetic", f"data.root={args.synthetic}", "data.test_root=null",
                              "data.dataset.depth=stereo"]
    return found


JACQUARD_DEPTHS = ("Jacquard perfect", "Jacquard stereo")  # the same scenes, read with either depth file


def distinct_real_images(row: dict[str, dict[str, Any]]) -> int:
    """How many different real images one checkpoint's ``row`` scored: Cornell's, plus Jacquard's scenes once
    however many of its depth columns there are."""
    jacquard = max((row[name]["n"] for name in JACQUARD_DEPTHS if name in row), default=0)
    return int(row["Cornell"]["n"] if "Cornell" in row else 0) + int(jacquard)


def markdown(results: dict[str, dict[str, dict[str, Any]]]) -> str:
    """One row per checkpoint, one column per dataset: top-1 with count and interval; with both Jacquard
    columns, a note that they are the same scenes and how many distinct real images there are."""
    names = sorted({name for row in results.values() for name in row})
    lines = ["| checkpoint | " + " | ".join(names) + " |", "| --- |" + " --- |" * len(names)]
    for checkpoint, row in results.items():
        cells = [rate_with_interval(row[n]["correct"], row[n]["n"]) if n in row else "" for n in names]
        lines.append(f"| `{checkpoint}` | " + " | ".join(cells) + " |")
    rows = list(results.values())
    if rows and all(name in rows[0] for name in JACQUARD_DEPTHS):
        scenes = rows[0][JACQUARD_DEPTHS[0]]["n"]
        lines += ["", f"Jacquard perfect and Jacquard stereo are the same {scenes} scenes, scored with each depth "
                  "file: not independent images, so not to be pooled with each other; distinct real images: "
                  f"{distinct_real_images(rows[0])}."]
    return "\n".join(lines) + "\n"


def add_dataset_arguments(parser: argparse.ArgumentParser,
                          synthetic_help: str = "a folder of synthetic scenes (stereo depth)") -> None:
    """``--cornell``, ``--jacquard`` and ``--synthetic``: the roots `datasets` reads (each optional)."""
    parser.add_argument("--cornell", type=Path, help="Cornell root (data.root)")
    parser.add_argument("--jacquard", type=Path, help="Jacquard root (data.root)")
    parser.add_argument("--synthetic", type=Path, help=synthetic_help)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoints", type=Path, nargs="+")
    add_dataset_arguments(parser)
    parser.add_argument("--out", type=Path, default=Path("outputs/real_figures"))
    parser.add_argument("--precision", default="32-true", help="Lightning precision of the evaluations")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> dict[str, dict[str, dict[str, Any]]]:
    from effgrasp.eval import evaluate_all

    args = parse_args(argv)
    results: dict[str, dict[str, dict[str, Any]]] = {}
    for checkpoint in args.checkpoints:
        row = results.setdefault(str(checkpoint), {})
        for name, overrides in datasets(args).items():
            run_dir = args.out / checkpoint.stem / name.replace(" ", "_")
            row[name] = evaluate_all(checkpoint, overrides, run_dir, args.precision)
            print(f"{checkpoint} {name}: {rate_with_interval(row[name]['correct'], row[name]['n'])}", flush=True)
    write_tables(args.out, "real_figures", results, markdown(results))
    return results


def per_checkpoint_main(argv: list[str] | None, stem: str, description: str,
                        measure: Callable[[Path, dict[str, list[str]]], dict[str, Any]],
                        markdown: Callable[[dict[str, Any]], str]) -> dict[str, Any]:
    """The command line of a per-image tool over checkpoints and datasets (``CKPT [CKPT ...] --cornell /
    --jacquard / --synthetic ROOT --out DIR``, default ``outputs/<stem>``): ``measure(checkpoint, {dataset:
    effgrasp-eval overrides})`` for each checkpoint, ``<out>/<stem>.{json,md}`` written (`write_tables`) and the
    record ``{"checkpoints", "results": {checkpoint name: measured}}`` returned."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("checkpoints", type=Path, nargs="+")
    add_dataset_arguments(parser)
    parser.add_argument("--out", type=Path, default=Path("outputs") / stem)
    args = parser.parse_args(argv)
    sets = datasets(args)
    if not sets:
        parser.error("give at least one of --cornell, --jacquard, --synthetic")
    results = {checkpoint.name: measure(checkpoint, sets) for checkpoint in args.checkpoints}
    record = {"checkpoints": [str(c) for c in args.checkpoints], "results": results}
    write_tables(args.out, stem, record, markdown(results))
    return record


def write_tables(out: Path, stem: str, record: dict[str, Any], text: str) -> None:
    """``<out>/<stem>.json`` (``record``) and ``<out>/<stem>.md`` (``text``, also printed)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{stem}.json").write_text(json.dumps(record, indent=1))
    (out / f"{stem}.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
