"""A run folder's record of the settings that made it, so that a finished run is reused only for those settings.

The tools that reuse finished runs (``make pretrain``: `effgrasp.pretrain`; `experiments.five_folds` and
`experiments.finetune_vs_scratch` through it) write, before a run starts, ``<run>/<record>`` (JSON
``{"overrides": [KEY=VALUE, ...]}``: the ``effgrasp-train`` / ``effgrasp-eval`` overrides, plus any setting of
the tool itself that shapes the run, e.g. ``five_folds.threads=1``), and before reusing a finished run compare
it with what is asked now: other settings are a one-line :class:`effgrasp.errors.RunDirError` naming each
``key: recorded -> now``.  A run of before the record existed is judged by its ``metrics.json``'s
``overrides`` (without ``ckpt_path``, which a resumed run adds); one with neither is refused, its settings
being unknown.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

RUN_RECORD = "run_record.json"  # the default name of the record in a run folder


def setting_map(settings: Sequence[str]) -> dict[str, str]:
    """``{key: value}`` of ``KEY=VALUE`` settings (Hydra's ``+`` / ``++`` prefixes dropped; a bare ``~key``
    maps to ``"(removed)"``)."""
    mapped = {}
    for item in settings:
        key, _, value = item.partition("=")
        mapped[key.lstrip("+")] = value if "=" in item else "(removed)"
    return mapped


def run_record_differences(recorded: Sequence[str], settings: Sequence[str]) -> list[str]:
    """``"key: recorded -> now"`` for each setting in which a run folder's record and ``settings`` differ
    (``(unset)`` on the side that lacks it), sorted by key."""
    old, new = setting_map(recorded), setting_map(settings)
    return [f"{key}: {old.get(key, '(unset)')} -> {new.get(key, '(unset)')}" for key in sorted(set(old) | set(new))
            if old.get(key) != new.get(key)]


def check_run_record(run_dir: Path, settings: Sequence[str], record: str = RUN_RECORD,
                     remedy: str = "remove it or pass another --runs-dir") -> None:
    """Refuse a run folder made with other settings (:class:`effgrasp.errors.RunDirError`, one line naming what
    differs and ending with ``remedy``).  The record is ``run_dir/record``; without it a finished run is judged
    by its ``metrics.json``'s ``overrides``, and a run with neither (a finished one, or a ``last.ckpt``) is
    refused too.  An empty or absent folder passes."""
    from effgrasp.checks import finished_metrics
    from effgrasp.errors import RunDirError

    path, metrics = Path(run_dir) / record, finished_metrics(Path(run_dir))
    if path.is_file():
        recorded = json.loads(path.read_text())["overrides"]
    elif metrics is not None and "overrides" in metrics:
        recorded = [item for item in metrics["overrides"] if not item.startswith("ckpt_path=")]
    elif metrics is not None or (Path(run_dir) / "checkpoints" / "last.ckpt").is_file():
        raise RunDirError(f"run folder {run_dir} holds a run whose settings are not recorded; {remedy}")
    else:
        return
    differences = run_record_differences(recorded, settings)
    if differences:
        raise RunDirError(f"run folder {run_dir} was made with other settings ({'; '.join(differences)}); {remedy}")


def write_run_record(run_dir: Path, settings: Sequence[str], record: str = RUN_RECORD) -> None:
    """Record ``settings`` in ``run_dir/record`` (the folder is created), before the run starts."""
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    (Path(run_dir) / record).write_text(json.dumps({"overrides": list(settings)}, indent=2) + "\n")
