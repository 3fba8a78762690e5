"""`make reproduce-smoke` and `make reproduce-mini`: the smoke run writes the tables and figure; the mini sweeps
keep every setting of the full experiments, tabulate their runs, decide the Gaussian default only on a paired
win, and size the comparison with the compare arithmetic."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import matplotlib.image
import pytest
from compose import SWEEP_SIZES, TINY, compose_with_hydra


def test_reproduce_smoke_writes_the_tables_and_figure(tmp_path):
    from experiments.reproduce_smoke import reproduce_smoke

    written = reproduce_smoke(tmp_path, seeds="0", folds="0")
    assert {"ablation.md", "ablation.csv", "scale_factor.md", "scale_factor.csv", "scale_factor.png"} <= set(written)
    rows = [line for line in written["ablation.md"].read_text().splitlines() if line.startswith("| ")][1:]
    assert [row.split(" | ")[0].lstrip("| ") for row in rows] == ["no GGR", "no RFBM", "no MDAFN", "all"]
    scale_rows = [line for line in written["scale_factor.md"].read_text().splitlines() if line.startswith("| ")][1:]
    assert [row.split(" | ")[0].lstrip("| ") for row in scale_rows] == ["4", "8", "16", "32", "64"]


# ------------------------------------------------------------------------------------------ reproduce-mini
def _mini(experiment: str, source: str, tmp_path: Path) -> list[str]:
    from experiments.reproduce_mini import mini_overrides

    return mini_overrides(experiment, source, tmp_path, tmp_path / "cornell")


@pytest.mark.parametrize("source", ["synthetic", "cornell"])
def test_reproduce_mini_sweeps_keep_every_setting_of_the_full_experiments(source, tmp_path):
    """The mini sweeps are the full ones with overrides only: the same settings, each replicated as
    documented (4 seeds per ablation setting; 2 seeds × 1 fold per (T, σ) instead of 5 folds)."""
    from experiments.reproduce_mini import SEEDS, planned_jobs

    assert SEEDS == {"ablation": 4, "scale_factor": 2}
    from experiments.reproduce_mini import mini_overrides

    more = mini_overrides("ablation", source, tmp_path, tmp_path / "cornell", seeds=11)  # --ablation-seeds 11
    assert len(planned_jobs("ablation", more)) == 4 * 11
    for experiment, per_setting in (("ablation", 4), ("scale_factor", 2)):
        full = planned_jobs(experiment, TINY)
        mini = planned_jobs(experiment, _mini(experiment, source, tmp_path))
        assert len(full) == SWEEP_SIZES[experiment]
        full_settings = {tuple(o for o in job if o.startswith(("+experiment/", "representation."))) for job in full}
        mini_settings = [tuple(o for o in job if o.startswith(("+experiment/", "representation."))) for job in mini]
        assert set(mini_settings) == full_settings and len(full_settings) == {"ablation": 4, "scale_factor": 10}[experiment]
        assert len(mini) == len(full_settings) * per_setting, "a run was dropped or added"
        assert all(mini_settings.count(s) == per_setting for s in full_settings)
        assert len({tuple(job) for job in mini}) == len(mini)
        for job in mini[:2]:  # the mini overrides compose into the documented run
            cfg = compose_with_hydra([f"experiment={experiment}", *job])
            assert cfg.model.width == 0.25 and cfg.data.output_size == 96 and cfg.data.fold == 0
            assert cfg.data.split == ("image" if source == "synthetic" else "object")
            assert cfg.data.root.endswith("synthetic/train" if source == "synthetic" else "cornell")


def _fake_sweep(experiment: str, jobs: list[list[str]], root: Path, accuracy) -> Path:
    """A sweep directory as Hydra and train() write it (config, choices, overrides, metrics) for ``jobs``."""
    import yaml
    from omegaconf import OmegaConf

    for number, job in enumerate(jobs):
        cfg = compose_with_hydra([f"experiment={experiment}", *job])
        folder = root / str(number)
        (folder / ".hydra").mkdir(parents=True)
        choices = OmegaConf.to_container(cfg.hydra.runtime.choices)
        (folder / ".hydra" / "hydra.yaml").write_text(yaml.safe_dump({"hydra": {"runtime": {"choices": choices}}}))
        (folder / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(list(job)))
        config = {k: v for k, v in OmegaConf.to_container(cfg).items() if k != "hydra"}
        (folder / ".hydra" / "config.yaml").write_text(yaml.safe_dump(config))
        (folder / "metrics.json").write_text(json.dumps({"test": {"acc": accuracy(number)}}))
    return root


def test_reproduce_mini_tables_hold_four_runs_per_ablation_row_for_each_source(tmp_path):
    """Without predictions.csv (these fake runs have none) the tables say so and the σ default is kept."""
    from experiments.reproduce_mini import SOURCES, check_counts, planned_jobs, write_tables

    sweeps: dict[str, dict[str, Path]] = {"ablation": {}, "scale_factor": {}}
    for source in SOURCES:
        for experiment in sweeps:
            jobs = planned_jobs(experiment, _mini(experiment, source, tmp_path))
            sweep = _fake_sweep(experiment, jobs, tmp_path / "multirun" / source / experiment,
                                lambda n: 0.5 + 0.01 * n)
            assert check_counts(experiment, sweep, len(jobs)) == len(jobs)
            sweeps[experiment][source] = sweep
    written = write_tables(sweeps, tmp_path / "out", "Budget: test.")
    records = list(csv.DictReader(io.StringIO(written["ablation.csv"].read_text())))
    assert [(r["data"], r["setting"]) for r in records] == [
        (SOURCES[s][0], setting) for s in SOURCES for setting in ("no GGR", "no RFBM", "no MDAFN", "all")]
    assert all(r["runs"] == "4" and r["failed"] == "0" and float(r["mean"]) > 0 for r in records)
    assert all(r["vs_ref_p"] == "" for r in records)
    scale = list(csv.DictReader(io.StringIO(written["scale_factor.csv"].read_text())))
    assert len(scale) == 2 * 5 * 2 and all(r["runs"] == "2" for r in scale)
    assert "Budget: test." in written["ablation.md"].read_text()
    decision = written["scale_factor_decision.md"].read_text()
    assert decision.startswith("# Default Gaussian setting from the T sweep: T = 16, sigma = pixels")
    assert "no paired comparison" in decision
    assert matplotlib.image.imread(written["scale_factor.png"]).shape[1] > 1000  # one panel per source
    with pytest.raises(RuntimeError, match="20 planned"):
        check_counts("scale_factor", sweeps["ablation"]["cornell"], 20)


def test_scale_factor_decision_changes_the_default_only_on_a_significant_paired_win():
    """Two sources. B (8, relative) is significantly better than the default on both (+4 and +2 points) and in
    every run → chosen; C (4, pixels) has the best mean gain on source one (+6) but is not significant on source
    two → passed over; D (64, pixels) is significant on both but one of its runs is worse → passed over. Make
    B's second win not significant and no setting qualifies: the default (16, pixels) is kept, whatever the
    means say."""
    from experiments.reproduce_mini import decide_scale_factor
    from experiments.tables import Table

    def table(records: list[dict]) -> Table:
        return Table("t", [], [], records, [], [])

    def record(t: int, sigma: str, difference: float | None, significant: bool | None, runs: str = "+1.0 +2.0") -> dict:
        return {"T": t, "sigma": sigma, "vs_ref_difference": difference, "vs_ref_significant": significant,
                "vs_ref_p": None if difference is None else (0.001 if significant else 0.3), "vs_ref_per_run": runs}

    one = [record(16, "pixels", None, None), record(8, "relative", 4.0, True), record(4, "pixels", 6.0, True),
           record(32, "pixels", -9.0, True), record(64, "pixels", 8.0, True, "+17.0 -1.0")]
    two = [record(16, "pixels", None, None), record(8, "relative", 2.0, True), record(4, "pixels", 5.0, False),
           record(64, "pixels", 7.0, True)]
    chosen, lines = decide_scale_factor({"one": table(one), "two": table(two)})
    assert chosen == (8, "relative") and lines[-1].startswith("chosen: T = 8, sigma = relative")
    assert "significantly worse: T = 32, σ = T px (-9.0 points)" in lines[0]
    two[1] = record(8, "relative", 2.0, False)
    chosen, lines = decide_scale_factor({"one": table(one), "two": table(two)})
    assert chosen == (16, "pixels") and lines[-1].startswith("kept: T = 16, sigma = pixels")


def test_reproduce_mini_sizing_is_the_compare_arithmetic():
    from effgrasp.compare import mcnemar_detectable_difference, mcnemar_pairs_needed
    from experiments.reproduce_mini import sizing_lines

    text = "\n".join(sizing_lines())
    assert f"| 0.10 | {mcnemar_pairs_needed(0.03, 0.10):,} | {mcnemar_pairs_needed(0.03, 0.10, 0.05 / 3):,} |" in text
    resolves = 100 * mcnemar_detectable_difference(4000, 0.15, 0.05 / 3)
    assert "1000 test scenes × 4 seeds) | 1000 | 4 | 4,000 |" in text and f"{resolves:.1f} |" in text
    assert resolves < 3.0  # the ablation resolves 3 points even at 15 % discordant images


def test_reproduce_mini_without_cornell_says_how_to_pass_it_before_any_work(tmp_path, capsys):
    """A fresh clone has no ``../shared/data/cornell``: one line naming ``CORNELL=PATH``, exit 2, and no
    scene generated (the check comes first)."""
    from experiments.reproduce_mini import main as reproduce_mini_main

    missing = tmp_path / "no_cornell_here"
    assert reproduce_mini_main(["--out", str(tmp_path / "out"), "--sources", "synthetic,cornell",
                                "--cornell-root", str(missing)]) == 2
    message = capsys.readouterr().err.strip()
    assert len(message.splitlines()) == 1 and "CORNELL=PATH" in message and str(missing) in message
    assert not (tmp_path / "out" / "data").exists()
