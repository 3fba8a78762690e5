"""Turn a Hydra multirun directory into one of the paper's tables (Markdown, CSV and LaTeX).

    python -m experiments.tables KIND SWEEP_DIR [SWEEP_DIR ...] [--out DIR] [--name NAME]

``KIND`` is ``cornell``, ``jacquard``, ``ablation``, ``scale_factor`` or ``model_size``. Every job
directory under the sweep dirs (one holding ``.hydra/overrides.yaml`` or ``metrics.json``) is one run
(`experiments.jobs`). A job's setting is read from its ``.hydra/config.yaml`` (values), ``.hydra/hydra.yaml``
(config-group choices) and its overrides, so a job that raised (no ``metrics.json``, or one with ``"failed":
true``) is still placed in its row and counted as failed, never dropped.

The figure reported is the **test** top-1 accuracy (%) of the val-selected checkpoint (``test.acc`` in
``metrics.json``), mean ± sample standard deviation over the runs of a setting (seeds, folds), then the test
images right over those runs with the Wilson 95 % interval of that pooled count (``n.test`` of each run;
over seeds on the same test images an image counts once per seed, so the interval is narrower than the
evidence). The ablation and scale-factor tables add each row's **paired comparison** against the full model
(ablation: ``all``; T sweep: the default ``T = 16``, ``σ = T px``): the runs of the row and of the reference
with the same seed and fold are paired image by image through their ``predictions.csv``
(`experiments.paired`, `effgrasp.compare`), the tables pooled over the pairs: the difference in points with
Newcombe's paired 95 % interval and the exact McNemar p, marked ``*`` when it is below 5 % after Holm's
correction over the table's comparisons.
Grouping: the swept override keys that vary between jobs, less the replicate keys (``seed``,
``data.fold``), define the rows; the keys a table kind already shows (e.g. ``data.modality``) become its
labelled columns, any other varying key is added as a leading column of its own.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from effgrasp.metrics import wilson_interval
from experiments import paper
from experiments.jobs import (
    MISSING,
    Cell,
    Job,
    collect,
    find_jobs,
    select,
    test_accuracy_percent,
    varying_keys,
)
from experiments.paired import PAIRED_NOTE, format_paired, paired_column, paired_record

MODALITY_LABELS = {"d": "D", "rgb": "RGB", "rgbd": "RGB-D"}
MODALITY_ORDER = ("d", "rgb", "rgbd")
SPLIT_LABELS = {"image": "Image-wise", "object": "Object-wise"}
SIGMA_LABELS = {"pixels": "σ = T px", "relative": "σ = size / T"}
ABLATION_LABELS = {(False, True, True): "no GGR", (True, False, True): "no RFBM",
                   (True, True, False): "no MDAFN", (True, True, True): "all"}


def format_paper(value: float | None) -> str:
    return MISSING if value is None else f"{value:.1f}"


# ----------------------------------------------------------------------------------------------- table
@dataclass
class Table:
    """A rendered table: header and rows of text, long-form records for the CSV, notes, failed jobs."""

    title: str
    header: list[str]
    rows: list[list[str]]
    records: list[dict[str, Any]]
    notes: list[str]
    failed: list[Job]

    def markdown(self) -> str:
        lines = [f"# {self.title}", "", "| " + " | ".join(self.header) + " |",
                 "|" + "|".join("---" for _ in self.header) + "|"]
        lines += ["| " + " | ".join(row) + " |" for row in self.rows]
        if self.notes:
            lines += [""] + [f"- {note}" for note in self.notes]
        if self.failed:
            lines += ["", f"Failed runs ({len(self.failed)}):"]
            for job in self.failed:
                setting = " ".join(f"{k}={v}" for k, v in job.overrides.items())
                lines.append(f"- `{job.name}` ({setting}): {job.error}")
        return "\n".join(lines) + "\n"

    def csv(self) -> str:
        buffer = io.StringIO()
        names: list[str] = []
        for record in self.records:
            names.extend(k for k in record if k not in names)
        writer = csv.DictWriter(buffer, fieldnames=names, lineterminator="\n")
        writer.writeheader()
        for record in self.records:
            writer.writerow({k: _csv_value(v) for k, v in record.items()})
        return buffer.getvalue()

    def latex(self) -> str:
        columns = "l|" + "|".join("c" for _ in self.header[1:])
        lines = ["\\begin{table}[htbp]", "\t\\caption{" + latex_escape(self.title) + "}", "\t\\begin{center}",
                 "\t\t\\begin{tabular}{" + columns + "}", "\t\t\t\\hline",
                 "\t\t\t" + " & ".join("\\textbf{" + latex_escape(h) + "}" for h in self.header) + "\\\\",
                 "\t\t\t\\hline"]
        lines += ["\t\t\t" + " & ".join(latex_escape(c) for c in row) + "\\\\" for row in self.rows]
        lines += ["\t\t\t\\hline", "\t\t\\end{tabular}", "\t\\end{center}", "\\end{table}"]
        return "\n".join(lines) + "\n"

    def write(self, out_dir: Path | str, name: str) -> list[Path]:
        """Write ``<name>.md``, ``<name>.csv`` and ``<name>.tex`` under ``out_dir``; returns the paths."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = [out / f"{name}.md", out / f"{name}.csv", out / f"{name}.tex"]
        for path, text in zip(paths, (self.markdown(), self.csv(), self.latex()), strict=True):
            path.write_text(text)
        return paths


def _csv_value(value: Any) -> Any:
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.6g}" if abs(value) < 1e-3 and value else f"{value:.4f}"
    return "" if value is None else value


LATEX_REPLACEMENTS = {"\\": "\\textbackslash{}", "%": "\\%", "_": "\\_", "&": "\\&", "#": "\\#",
                      "±": "$\\pm$", "σ": "$\\sigma$", "✓": "\\checkmark", "—": "--", "×": "$\\times$"}


def latex_escape(text: str) -> str:
    return "".join(LATEX_REPLACEMENTS.get(ch, ch) for ch in str(text))


# ----------------------------------------------------------------------------------------------- kinds
def extra_keys(jobs: Sequence[Job], shown: Iterable[str]) -> list[str]:
    """Varying override keys that the table kind does not already show (they get their own columns)."""
    shown = set(shown)
    return [k for k in varying_keys(jobs) if k not in shown]


def _extras(job: Job, keys: Sequence[str]) -> tuple:
    return tuple(str(job.overrides.get(k, MISSING)) for k in keys)


def _sort_value(value: Any, order: Sequence[Any] = ()) -> tuple:
    if value in order:
        return (0, order.index(value), "")
    return (1, 0, str(value))


def _record(extras: Sequence[str], extra_values: tuple, fields: dict[str, Any], cell: Cell,
            paper_value: Any) -> dict[str, Any]:
    pooled = cell.pooled
    low, high = wilson_interval(*pooled) if pooled and pooled[1] else (None, None)
    return {**dict(zip(extras, extra_values, strict=True)), **fields, "mean": cell.mean, "std": cell.std,
            "correct": pooled[0] if pooled else None, "images": pooled[1] if pooled else None,
            "ci_low": None if low is None else 100 * low, "ci_high": None if high is None else 100 * high,
            "runs": len(cell.values), "failed": cell.failed, "paper": paper_value}


def cornell_table(jobs: Sequence[Job]) -> Table:
    """Rows D / RGB / RGB-D; image-wise and object-wise columns, ours beside the paper's."""
    extras = extra_keys(jobs, {"data.modality", "data.split", "data", "experiment"})
    cells = collect(jobs, lambda j: (*_extras(j, extras), j.value("data.modality"), j.value("data.split")),
                    test_accuracy_percent)
    row_keys = sorted({k[:-1] for k in cells}, key=lambda k: (k[:-1], _sort_value(k[-1], MODALITY_ORDER)))
    header = [*extras, "Input"]
    for split in SPLIT_LABELS.values():
        header += [f"{split} (ours)", f"{split} (paper)", f"{split} runs"]
    rows, records = [], []
    for key in row_keys:
        modality = key[-1]
        row = [*key[:-1], MODALITY_LABELS.get(modality, str(modality))]
        for split in SPLIT_LABELS:
            cell = cells.get((*key, split), Cell())
            reported = paper.CORNELL.get((split, modality))
            row += [cell.format(), format_paper(reported), cell.format_runs()]
            if cell.runs:
                records.append(_record(extras, key[:-1], {"modality": modality, "split": split}, cell, reported))
        rows.append(row)
    notes = ["Test top-1 accuracy (%) of the val-selected checkpoint, mean ± std over folds/seeds; "
             "paper: Cao et al., Cornell table (Efficient Grasping-D / RGB / RGB-D)."]
    return Table("Detection accuracy (%) on Cornell", header, rows, records, notes, [j for j in jobs if j.failed])


def jacquard_table(jobs: Sequence[Job]) -> Table:
    """Rows D / RGB / RGB-D: ours beside the paper's Jacquard figures."""
    extras = extra_keys(jobs, {"data.modality", "data", "experiment"})
    cells = collect(jobs, lambda j: (*_extras(j, extras), j.value("data.modality")), test_accuracy_percent)
    rows, records = [], []
    for key in sorted(cells, key=lambda k: (k[:-1], _sort_value(k[-1], MODALITY_ORDER))):
        cell, modality = cells[key], key[-1]
        reported = paper.JACQUARD.get(modality)
        rows.append([*key[:-1], MODALITY_LABELS.get(modality, str(modality)), cell.format(),
                     format_paper(reported), cell.format_runs()])
        records.append(_record(extras, key[:-1], {"modality": modality}, cell, reported))
    notes = ["Test top-1 accuracy (%) of the val-selected checkpoint, mean ± std over seeds/folds; "
             "paper: Cao et al., Jacquard table."]
    return Table("Detection accuracy (%) on Jacquard", [*extras, "Input", "Ours", "Paper", "Runs"], rows, records,
                 notes, [j for j in jobs if j.failed])


def ablation_switches(job: Job) -> tuple[bool, bool, bool]:
    """(GGR, RFBM, MDAFN) of a job, from its resolved config: the encoder class and the model switches."""
    target = str(job.value("representation._target_") or "")
    ggr = target.endswith("GaussianEncoder")
    return ggr, bool(job.value("model.rfbm")), bool(job.value("model.mdafn"))


def ablation_table(jobs: Sequence[Job]) -> Table:
    """One row per setting (the paper's columns): no GGR, no RFBM, no MDAFN, all; each row paired with ``all``."""
    shown = {"experiment/ablation_setting", "representation", "model.rfbm", "model.mdafn", "experiment"}
    extras = extra_keys(jobs, shown)
    cells = collect(jobs, lambda j: (*_extras(j, extras), ablation_switches(j)), test_accuracy_percent)
    order = list(paper.ABLATION)
    keys = sorted(cells, key=lambda k: (k[:-1], _sort_value(k[-1], order)))
    full = (True, True, True)
    summaries, marks, unpaired = paired_column(cells, keys, lambda k: (*k[:-1], full))
    rows, records = [], []
    for key in keys:
        cell, switches = cells[key], key[-1]
        reported = paper.ABLATION.get(switches)
        label = ABLATION_LABELS.get(switches, "other")
        marks_row = ["✓" if on else "" for on in switches]
        rows.append([*key[:-1], label, *marks_row, cell.format(), format_paper(reported), cell.format_runs(),
                     format_paired(summaries[key], marks.get(key, False), "reference")])
        fields = {"setting": label, "ggr": switches[0], "rfbm": switches[1], "mdafn": switches[2]}
        records.append({**_record(extras, key[:-1], fields, cell, reported), **paired_record(summaries[key]),
                        "vs_ref_significant": marks.get(key)})
    notes = ["Test top-1 accuracy (%) of the val-selected checkpoint, mean ± std over seeds, then the test images "
             "right over the seeds with the Wilson 95 % interval of that count; paper: Cao et al., settings table "
             "(image-wise Cornell, RGB-D), whose columns are these rows.", PAIRED_NOTE.replace("the reference", "all"),
             *(f"Not paired: {note}" for note in unpaired)]
    header = [*extras, "Setting", "GGR", "RFBM", "MDAFN", "Ours", "Paper", "Runs", "vs all (paired)"]
    return Table("Impact of the network settings (ablation)", header, rows, records, notes,
                 [j for j in jobs if j.failed])


def scale_factor_cells(jobs: Sequence[Job]) -> dict[tuple, Cell]:
    """``{(*extras, T, sigma): Cell}`` of test accuracies (%)."""
    extras = extra_keys(jobs, {"representation.T", "representation.sigma", "representation", "experiment"})
    return collect(jobs, lambda j: (*_extras(j, extras), int(j.value("representation.T")),
                                    str(j.value("representation.sigma"))), test_accuracy_percent)


SCALE_REFERENCE = (16, "pixels")  # the representation's default (conf/representation/gaussian.yaml), the paper's best T


def scale_factor_table(jobs: Sequence[Job]) -> Table:
    """Rows T; one column group per sigma mode (each cell paired with ``T = 16, σ = T px``); the paper's single
    reported point beside."""
    extras = extra_keys(jobs, {"representation.T", "representation.sigma", "representation", "experiment"})
    cells = scale_factor_cells(jobs)
    sigmas = sorted({k[-1] for k in cells}, key=lambda s: _sort_value(s, list(SIGMA_LABELS)))
    best_t, best_acc = paper.SCALE_FACTOR_BEST
    summaries, marks, unpaired = paired_column(cells, sorted(cells), lambda k: (*k[:-2], *SCALE_REFERENCE))
    reference = f"T = {SCALE_REFERENCE[0]}, {SIGMA_LABELS.get(SCALE_REFERENCE[1], SCALE_REFERENCE[1])}"
    header = [*extras, "T"]
    for sigma in sigmas:
        label = SIGMA_LABELS.get(sigma, sigma)
        header += [f"{label} (ours)", f"{label} runs", f"{label} vs T = {SCALE_REFERENCE[0]} px (paired)"]
    header.append("Paper")
    rows, records = [], []
    for key in sorted({k[:-1] for k in cells}):
        t = key[-1]
        reported = best_acc if t == best_t else None
        row = [*key[:-1], str(t)]
        for sigma in sigmas:
            cell = cells.get((*key, sigma), Cell())
            summary = summaries.get((*key, sigma))
            row += [cell.format(), cell.format_runs(), format_paired(summary, marks.get((*key, sigma), False),
                                                                     "reference")]
            if cell.runs:
                records.append({**_record(extras, key[:-1], {"T": t, "sigma": sigma}, cell, reported),
                                **paired_record(summary), "vs_ref_significant": marks.get((*key, sigma))})
        row.append(f"{best_acc:.1f} (best)" if t == best_t else "n/r")
        rows.append(row)
    notes = ["Test top-1 accuracy (%) of the val-selected checkpoint, mean ± std over folds/seeds, then the test "
             "images right over the runs with the Wilson 95 % interval of that count.",
             f"Paper: only the best point is given as a number ({best_acc} at T = {best_t}, object-wise "
             "Cornell); the others are only drawn in its figure (n/r: not reported numerically), and it "
             "does not say whether σ is T pixels or the rectangle size / T.",
             PAIRED_NOTE.replace("the reference", reference), *(f"Not paired: {note}" for note in unpaired)]
    return Table("Accuracy (%) against the Gaussian scale factor T", header, rows, records, notes,
                 [j for j in jobs if j.failed])


def format_parameters(count: float) -> str:
    """4672292 → ``"4.67 M"``; 66000 → ``"66.0 k"``."""
    if count >= 1e6:
        return f"{count / 1e6:.2f} M"
    if count >= 1e3:
        return f"{count / 1e3:.1f} k"
    return f"{count:.0f}"


def model_name(job: Job) -> str:
    """The model config-group choice (``effgrasp``, ``ggcnn2``…), else the class name of the model
    (``model._target_`` of the config, or ``model`` of ``metrics.json``)."""
    choice = job.value("model")
    if isinstance(choice, str):
        return choice
    target = job.value("model._target_") or select(job.metrics, "model") or MISSING
    return str(target).rsplit(".", 1)[-1]


def model_size_table(jobs: Sequence[Job]) -> Table:
    """Rows per model: parameters and forward latency (``experiments/model_size.py``) beside the paper's."""
    extras = extra_keys(jobs, {"model", "experiment"})
    params = collect(jobs, lambda j: (*_extras(j, extras), model_name(j)), lambda m: m["params"])
    latency = collect(jobs, lambda j: (*_extras(j, extras), model_name(j)), lambda m: m["latency_ms"])
    devices = {(*_extras(j, extras), model_name(j)): str(select(j.metrics, "latency.device"))
               for j in jobs if not j.failed}
    order = list(paper.MODEL_SIZE)
    rows, records = [], []
    for key in sorted(params, key=lambda k: (k[:-1], _sort_value(k[-1], order))):
        count, time_ms = params[key], latency[key]
        reported = paper.MODEL_SIZE.get(key[-1], (MISSING, MISSING))
        rows.append([*key[:-1], key[-1], format_parameters(count.mean) if count.mean is not None else MISSING,
                     time_ms.format(2), devices.get(key, MISSING), *reported, time_ms.format_runs()])
        records.append({**dict(zip(extras, key[:-1], strict=True)), "model": key[-1], "params": count.mean,
                        "latency_ms": time_ms.mean, "latency_ms_std": time_ms.std, "device": devices.get(key),
                        "runs": len(time_ms.values), "failed": time_ms.failed,
                        "paper_params": reported[0], "paper_time": reported[1]})
    notes = ["Latency: median forward time of one run (experiments/model_size.py), mean ± std over runs; "
             "measured on the device shown, not the paper's GPU.",
             "Paper: Cao et al., network-size table; GR-ConvNet's count is from Kumra et al. (2020)."]
    header = [*extras, "Model", "Parameters", "Latency (ms)", "Device", "Paper parameters", "Paper time", "Runs"]
    return Table("Network size and inference time", header, rows, records, notes, [j for j in jobs if j.failed])


KINDS: dict[str, tuple[Callable[[Sequence[Job]], Table], tuple[str, ...]]] = {
    "cornell": (cornell_table, ("test.acc",)),
    "jacquard": (jacquard_table, ("test.acc",)),
    "ablation": (ablation_table, ("test.acc",)),
    "scale_factor": (scale_factor_table, ("test.acc",)),
    "model_size": (model_size_table, ("params", "latency_ms")),
}


def concat_tables(tables: dict[str, Table], column: str, extra_note: str | None = None) -> Table:
    """One table of the same kind from ``{label: table}``: a leading ``column`` holding each part's label
    (``column.lower()`` in the CSV records), the rows in order, the notes of the first part (plus
    ``extra_note``) and every part's failed jobs."""
    parts = list(tables.items())
    if not parts:
        raise ValueError("concat_tables needs at least one table")
    first = parts[0][1]
    if any(t.header != first.header for _, t in parts):
        raise ValueError(f"tables with different headers cannot be stacked: {[t.header for _, t in parts]}")
    rows = [[label, *row] for label, table in parts for row in table.rows]
    records = [{column.lower(): label, **record} for label, table in parts for record in table.records]
    notes = [*first.notes, *([extra_note] if extra_note else [])]
    failed = [job for _, table in parts for job in table.failed]
    return Table(first.title, [column, *first.header], rows, records, notes, failed)


def build_table(kind: str, roots: Sequence[Path | str]) -> Table:
    """The table ``kind`` of every job under the sweep directories ``roots``."""
    if kind not in KINDS:
        raise ValueError(f"unknown table kind {kind!r}: expected one of {sorted(KINDS)}")
    builder, required = KINDS[kind]
    jobs = find_jobs(roots, required)
    if not jobs:
        raise FileNotFoundError(f"no job directories (.hydra/overrides.yaml or metrics.json) under {list(roots)}")
    return builder(jobs)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.tables", description=__doc__.splitlines()[0])
    parser.add_argument("kind", choices=sorted(KINDS))
    parser.add_argument("sweep_dirs", nargs="+", type=Path, help="Hydra multirun directories")
    parser.add_argument("--out", type=Path, default=None, help="write <name>.md/.csv/.tex here")
    parser.add_argument("--name", default=None, help="file stem (default: the kind)")
    args = parser.parse_args(argv)
    try:
        table = build_table(args.kind, args.sweep_dirs)
    except (FileNotFoundError, ValueError) as err:
        print(f"tables: error: {err}", file=sys.stderr)
        return 2
    print(table.markdown(), end="")
    if args.out is not None:
        for path in table.write(args.out, args.name or args.kind):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
