"""The paired comparisons of the table builders (`experiments.tables`): each row's runs against a reference
row's, paired by replicate (the same seed and fold, so the same test images) image by image through their
``predictions.csv`` (`effgrasp.compare`), the 2 × 2 tables pooled over the pairs: the difference in points,
Newcombe's paired 95 % interval and the exact McNemar p (`paired_against`), marked significant by Holm's
step-down rule over a table's comparisons at `SIGNIFICANCE` (`holm_significant`, `paired_column`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from effgrasp.compare import aligned_decisions, paired_table, pool_tables, summarize
from effgrasp.errors import InputError
from effgrasp.predictions import PREDICTIONS_FILE, read_predictions
from experiments.jobs import MISSING, REPLICATE_KEYS, Cell, Job

SIGNIFICANCE = 0.05  # the family-wise level of the paired marks (Holm over a table's comparisons)


def replicate(job: Job) -> tuple:
    """The replicate a job is (its seed and fold): the runs of two settings with equal replicates saw the same
    test images and are paired."""
    return tuple(str(job.value(key)) for key in sorted(REPLICATE_KEYS))


def paired_against(cell: Cell, reference: Cell) -> dict[str, Any] | None:
    """The row's runs against the reference's, paired by replicate through their ``predictions.csv`` and pooled
    (`effgrasp.compare.summarize` of the summed 2 × 2 tables), plus ``pairs`` (runs paired), ``per_run`` (each
    pair's difference, a fraction, in replicate order: the spread over seeds that the pooled p leaves out) and
    ``skipped`` (why a run was not paired); None when no run pairs."""
    by_replicate = {replicate(job): job for job in reference.jobs}
    tables, per_run, skipped = [], [], []
    for job in sorted(cell.jobs, key=replicate):
        partner = by_replicate.get(replicate(job))
        if partner is None:
            skipped.append(f"`{job.name}`: no reference run of its seed and fold")
            continue
        files = [job.directory / PREDICTIONS_FILE, partner.directory / PREDICTIONS_FILE]
        missing = [f for f in files if not f.is_file()]
        if missing:
            skipped.append(f"`{job.name}`: no {PREDICTIONS_FILE} in {', '.join(str(f.parent) for f in missing)}")
            continue
        try:
            table = paired_table(*aligned_decisions(read_predictions(files[0]), read_predictions(files[1]),
                                                    job.name, partner.name))
        except InputError as err:
            skipped.append(f"`{job.name}`: {err}")
            continue
        tables.append(table)
        per_run.append((table["only_a"] - table["only_b"]) / table["n"] if table["n"] else math.nan)
    if not tables:
        return {"skipped": skipped} if skipped else None
    return {**summarize(pool_tables(tables)), "pairs": len(tables), "per_run": per_run, "skipped": skipped}


def holm_significant(p_values: Sequence[float], level: float = SIGNIFICANCE) -> list[bool]:
    """Holm's step-down rule: the i-th smallest of m p-values is significant when it and every smaller one lie
    below ``level / (m - rank)``; controls the chance of any false mark among the m at ``level``."""
    order = sorted(range(len(p_values)), key=lambda i: p_values[i])
    marks = [False] * len(p_values)
    for rank, i in enumerate(order):
        if p_values[i] >= level / (len(p_values) - rank):
            break
        marks[i] = True
    return marks


def format_paired(summary: dict[str, Any] | None, significant: bool, reference_label: str) -> str:
    """``"-30.0 (-44.1 to -14.4), p = 0.000488 *; per run -40.0, -20.0"``: the row minus the reference in points,
    Newcombe's 95 % interval, the exact McNemar p of the pooled pairs, each pair's own difference (with more than
    one); ``"reference"`` / ``"—"`` (not paired)."""
    if summary == "reference":
        return reference_label
    if not isinstance(summary, dict) or "p_value" not in summary:
        return MISSING
    low, high = summary["ci95"]
    mark = " *" if significant else ""
    text = f"{100 * summary['difference']:.1f} ({100 * low:.1f} to {100 * high:.1f}), p = {summary['p_value']:.3g}{mark}"
    if len(summary.get("per_run", [])) > 1:
        text += "; per run " + ", ".join(f"{100 * d:+.1f}" for d in summary["per_run"])
    return text


def paired_column(cells: dict[tuple, Cell], keys: Sequence[tuple], reference_of: Callable[[tuple], tuple | None]
                  ) -> tuple[dict[tuple, Any], dict[tuple, bool], list[str]]:
    """Each row key's paired comparison with its reference row (``reference_of(key)``; the reference itself gets
    ``"reference"``), Holm's marks over the comparisons made, and notes on the runs left unpaired."""
    summaries: dict[tuple, Any] = {}
    notes: list[str] = []
    for key in keys:
        ref_key = reference_of(key)
        if ref_key is None or ref_key not in cells or key not in cells:
            summaries[key] = None
        elif ref_key == key:
            summaries[key] = "reference"
        else:
            summaries[key] = paired_against(cells[key], cells[ref_key])
            notes.extend((summaries[key] or {}).get("skipped", []))
    tested = [k for k, v in summaries.items() if isinstance(v, dict) and "p_value" in v]
    marks = dict(zip(tested, holm_significant([summaries[k]["p_value"] for k in tested]), strict=True))
    return summaries, marks, notes


def paired_record(summary: Any, prefix: str = "vs_ref") -> dict[str, Any]:
    """The CSV fields of a paired comparison (empty when there is none)."""
    if not isinstance(summary, dict) or "p_value" not in summary:
        return {f"{prefix}_{k}": None for k in ("difference", "low", "high", "p", "only_row", "only_ref", "pairs",
                                                "per_run")}
    return {f"{prefix}_difference": 100 * summary["difference"], f"{prefix}_low": 100 * summary["ci95"][0],
            f"{prefix}_high": 100 * summary["ci95"][1], f"{prefix}_p": summary["p_value"],
            f"{prefix}_only_row": summary["only_a"], f"{prefix}_only_ref": summary["only_b"],
            f"{prefix}_pairs": summary["pairs"],
            f"{prefix}_per_run": " ".join(f"{100 * d:+.1f}" for d in summary["per_run"])}


PAIRED_NOTE = ("Paired: the row minus the reference in points on the same test images (its runs paired with the "
               "reference's of the same seed and fold through their predictions.csv, pooled over the pairs), "
               "Newcombe's 95 % interval for paired proportions, exact McNemar p; * below 5 % after Holm's "
               "correction over the table's comparisons. The pooled test compares these trained nets on these "
               "images: it leaves out how much a net varies with its training seed, which the per-run "
               "differences show.")
