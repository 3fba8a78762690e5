"""The runs of a Hydra sweep as the table builders (`experiments.tables`) read them: every job directory (one
holding ``.hydra/overrides.yaml`` or ``metrics.json``) is a `Job`, its setting read from its
``.hydra/config.yaml`` (values), ``.hydra/hydra.yaml`` (config-group choices) and its overrides, so that a job
that raised (no ``metrics.json``, or one with ``"failed": true``) is still placed and counted as failed
(`job_error`); `varying_keys` are the swept keys that differ between jobs, less the replicate keys
(`REPLICATE_KEYS`: seeds, folds). `collect` groups the jobs into one `Cell` per setting: the finished runs'
values (mean ± sample std), their test counts pooled with the Wilson 95 % interval, the failed count.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from effgrasp.metrics import wilson_interval

REPLICATE_KEYS = frozenset({"seed", "data.fold"})
MISSING = "—"


# ----------------------------------------------------------------------------------------------- jobs
def strip_prefix(key: str) -> str:
    """``+a.b`` / ``++a.b`` / ``~a.b`` → ``a.b``."""
    return key.lstrip("+~")


def parse_overrides(lines: Iterable[str]) -> dict[str, str]:
    """``["a.b=1", "+g/x=y"]`` → ``{"a.b": "1", "g/x": "y"}`` (prefixes dropped, deletions skipped)."""
    parsed: dict[str, str] = {}
    for line in lines:
        if line.startswith("~") or "=" not in line:
            continue
        key, value = line.split("=", 1)
        parsed[strip_prefix(key)] = value
    return parsed


def read_yaml(path: Path) -> Any:
    """The YAML file's content, or None when it does not exist (interpolations are left as text)."""
    return yaml.safe_load(path.read_text()) if path.is_file() else None


def select(tree: Any, dotted: str) -> Any:
    """``select({"a": {"b": 1}}, "a.b")`` → 1; None when a key is missing."""
    node = tree
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


@dataclass
class Job:
    """One job directory of a sweep: its setting and, when it finished, its metrics.

    ``name`` is the directory relative to the sweep root (``<root name>/<job>``), for messages.
    """

    directory: Path
    name: str
    overrides: dict[str, str]
    config: dict[str, Any]
    choices: dict[str, str]
    metrics: dict[str, Any] | None
    error: str | None = None

    @property
    def failed(self) -> bool:
        return self.error is not None

    def value(self, key: str) -> Any:
        """A setting: an override if the job had one, else the config-group choice, else the config value."""
        if key in self.overrides:
            return yaml.safe_load(self.overrides[key]) if self.overrides[key] != "" else ""
        if key in self.choices:
            return self.choices[key]
        return select(self.config, key)


def job_error(metrics: dict[str, Any] | None, required: Sequence[str]) -> str | None:
    """Why a job counts as failed (None when it has every ``required`` dotted key)."""
    if metrics is None:
        return "no metrics.json (the job raised or did not finish)"
    if metrics.get("failed"):
        return f"failed: {str(metrics.get('error', 'no error message')).splitlines()[0]}"
    for key in required:
        if select(metrics, key) is None:
            return f"metrics.json has no {key}"
    return None


def _job_sort_key(path: Path) -> tuple:
    return tuple((0, int(p), "") if p.isdigit() else (1, 0, p) for p in path.parts)


def find_jobs(roots: Sequence[Path | str], required: Sequence[str] = ("test.acc",)) -> list[Job]:
    """Every job under the sweep directories ``roots``, in directory order (numeric job numbers)."""
    jobs: list[Job] = []
    for root in map(Path, roots):
        if not root.is_dir():
            raise FileNotFoundError(f"{root}: no such sweep directory")
        found = {p.parent.parent for p in root.rglob(".hydra/overrides.yaml")}
        found |= {p.parent for p in root.rglob("metrics.json")}
        for directory in sorted(found, key=lambda p: _job_sort_key(p.relative_to(root))):
            metrics_path = directory / "metrics.json"
            metrics = json.loads(metrics_path.read_text()) if metrics_path.is_file() else None
            override_lines = read_yaml(directory / ".hydra" / "overrides.yaml")
            if override_lines is None and metrics is not None:
                override_lines = metrics.get("overrides", [])
            hydra_cfg = read_yaml(directory / ".hydra" / "hydra.yaml") or {}
            jobs.append(Job(
                directory=directory,
                name=str(Path(root.name) / directory.relative_to(root)),
                overrides=parse_overrides(override_lines or []),
                config=read_yaml(directory / ".hydra" / "config.yaml") or {},
                choices=dict(select(hydra_cfg, "hydra.runtime.choices") or {}),
                metrics=metrics,
                error=job_error(metrics, required),
            ))
    return jobs


def varying_keys(jobs: Sequence[Job], exclude: Iterable[str] = REPLICATE_KEYS) -> list[str]:
    """Override keys whose value differs between jobs (absent counts as a value), in first-seen order.

    ``hydra.*`` keys and the replicate keys (seeds, folds) are not setting keys.
    """
    excluded = set(exclude)
    keys: list[str] = []
    for job in jobs:
        keys.extend(k for k in job.overrides if k not in keys)
    return [k for k in keys if k not in excluded and not k.startswith("hydra.")
            and len({job.overrides.get(k) for job in jobs}) > 1]


# ----------------------------------------------------------------------------------------------- stats
@dataclass
class Cell:
    """The runs of one setting: values of the finished ones (with their test image counts, where their
    ``metrics.json`` has ``n.test``), the finished jobs themselves, and the count of the failed ones."""

    values: list[float] = field(default_factory=list)
    failed: int = 0
    counts: list[tuple[int, int] | None] = field(default_factory=list)
    jobs: list[Job] = field(default_factory=list)

    @property
    def runs(self) -> int:
        return len(self.values) + self.failed

    @property
    def mean(self) -> float | None:
        return statistics.fmean(self.values) if self.values else None

    @property
    def std(self) -> float | None:
        return statistics.stdev(self.values) if len(self.values) > 1 else None

    @property
    def pooled(self) -> tuple[int, int] | None:
        """``(right, images)`` summed over the finished runs; None unless every one has its count."""
        if not self.counts or any(c is None for c in self.counts):
            return None
        return sum(c[0] for c in self.counts), sum(c[1] for c in self.counts)

    def format(self, digits: int = 1) -> str:
        """``"97.2 ± 0.8 (35/36; 95 % CI 85.8-99.5)"`` (one run: no ``± std``; no counts: no parenthesis;
        none finished: ``"—"``)."""
        if self.mean is None:
            return MISSING
        text = f"{self.mean:.{digits}f}"
        text = text if self.std is None else f"{text} ± {self.std:.{digits}f}"
        if self.pooled is not None and self.pooled[1]:
            right, images = self.pooled
            low, high = wilson_interval(right, images)
            text += f" ({right}/{images}; 95 % CI {100 * low:.{digits}f}-{100 * high:.{digits}f})"
        return text

    def format_runs(self) -> str:
        """``"5"`` or ``"4 + 1 failed"``."""
        return str(len(self.values)) + (f" + {self.failed} failed" if self.failed else "")


def test_count(metrics: dict) -> tuple[int, int] | None:
    """``(test images right, test images)`` of a run (``test.acc`` × ``n.test``), None without ``n.test``."""
    n = select(metrics, "n.test")
    if n is None:
        return None
    return round(float(metrics["test"]["acc"]) * int(n)), int(n)


def collect(jobs: Sequence[Job], key: Callable[[Job], tuple], metric: Callable[[dict], float],
            count: Callable[[dict], tuple[int, int] | None] = test_count) -> dict[tuple, Cell]:
    """Group jobs by ``key(job)``; each cell holds ``metric(metrics)`` and ``count(metrics)`` of its finished
    jobs, and the jobs."""
    cells: dict[tuple, Cell] = {}
    for job in jobs:
        cell = cells.setdefault(key(job), Cell())
        if job.failed:
            cell.failed += 1
        else:
            cell.values.append(float(metric(job.metrics)))
            try:
                cell.counts.append(count(job.metrics))
            except (KeyError, TypeError, ValueError):
                cell.counts.append(None)
            cell.jobs.append(job)
    return cells


def test_accuracy_percent(metrics: dict) -> float:
    """``test.acc`` (a fraction) in percent."""
    return 100.0 * float(metrics["test"]["acc"])
