"""`experiments.five_folds`: arms of a fold differ only in their overrides, run side by side, are evaluated on the
Jacquard-format views, and the report pools them and pairs them on the same images."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from effgrasp.compare import compare_runs, paired_table, summarize
from effgrasp.predictions import read_predictions
from experiments import five_folds


def test_arms_differ_only_in_their_overrides(tmp_path):
    args = five_folds.parse_args(["--root", str(tmp_path), "--common", "data.depth_norm=table",
                                  "--arm", "d", "data.modality=d", "--arm", "rgbd", "data.modality=rgbd",
                                  "--compare", "rgbd:d"])
    d = five_folds.train_command(args.arms["d"], 2, args, tmp_path / "a")
    rgbd = five_folds.train_command(args.arms["rgbd"], 2, args, tmp_path / "b")
    assert [x for x in d if x not in rgbd] == [f"paths.output_dir={tmp_path / 'a'}", "data.modality=d"]
    assert {"data.split=object", "data.fold=2", "++trainer.max_time=00:00:25:00", "data.depth_norm=table"} <= set(d)
    with pytest.raises(SystemExit):
        five_folds.parse_args(["--root", str(tmp_path), "--arm", "d", "--compare", "d:e"])


def test_two_arms_of_a_fold_are_trained_evaluated_and_paired(synthetic_root, tmp_path):
    work = tmp_path / "work"
    argv = ["--data", "synthetic", "--root", str(synthetic_root / "train"), "--jacquard", str(synthetic_root / "test"),
            "--jacquard-depths", "perfect", "--folds", "0", "--budget-min", "1", "--max-epochs", "1",
            "--output-size", "32", "--work", str(work),
            "--common", "data.test_root=null", "++trainer.limit_train_batches=1", "data.batch_size=4",
            "--arm", "d", "data.modality=d", "--arm", "rgbd", "data.modality=rgbd", "--compare", "rgbd:d"]
    payload = five_folds.main(argv)
    runs = {arm: json.loads((work / arm / "fold0" / "metrics.json").read_text()) for arm in ("d", "rgbd")}
    assert runs["d"]["n"] == runs["rgbd"]["n"] and runs["d"]["n"]["test"] > 0
    assert "data.modality=rgbd" in runs["rgbd"]["overrides"]
    for arm in ("d", "rgbd"):
        record = payload["arms"][arm]
        assert record["pooled"]["test"] == [round(runs[arm]["test"]["acc"] * runs[arm]["n"]["test"]),
                                            runs[arm]["n"]["test"]]
        assert record["pooled"]["jacquard_perfect"][1] == 6 and record["folds"][0]["epochs"] == 1
    expected = compare_runs([work / "rgbd" / "fold0"], [work / "d" / "fold0"])["pooled"]
    assert payload["comparisons"]["rgbd vs d"]["test"]["pooled"] == expected
    assert payload["comparisons"]["rgbd vs d"]["jacquard_perfect"]["pooled"]["n"] == 6
    text = (work / "five_folds.md").read_text()
    assert "**rgbd vs d**" in text and "jacquard_perfect" in text
    rows = {arm: {r["path"]: int(r["top1_correct"]) for r in read_predictions(work / arm / "fold0" / "predictions.csv")}
            for arm in ("d", "rgbd")}  # the discordant test images, from the two prediction files directly
    only = {side: sorted(Path(p).name for p in rows["rgbd"] if rows[side][p] and not rows[other][p])
            for side, other in (("rgbd", "d"), ("d", "rgbd"))}
    pair = payload["comparisons"]["rgbd vs d"]["test"]["pairs"][0]
    assert sorted(Path(p).name for p in pair["only_a_images"]) == only["rgbd"]
    assert sorted(Path(p).name for p in pair["only_b_images"]) == only["d"]
    assert f"- fold 0: only rgbd ({len(only['rgbd'])}): " in text and f"- fold 0: only d ({len(only['d'])}): " in text
    again = five_folds.main([*argv, "--report-only"])  # finished runs are reused, not run again
    assert again["arms"] == payload["arms"]


def test_report_names_each_comparisons_arms_without_parsing_a_label(tmp_path):
    """An arm whose name holds " vs " still labels its own lists: the comparison carries its two names."""
    args = five_folds.parse_args(["--root", str(tmp_path), "--folds", "0", "--arm", "rgbd vs x", "data.modality=rgbd",
                                  "--arm", "d", "data.modality=d", "--compare", "rgbd vs x:d"])
    record = {"folds": {0: {"val": [1, 2], "test": [1, 2], "epochs": 3}},
              "pooled": {"test": [1, 2]}}
    summary = summarize(paired_table([1, 0], [0, 1]))
    pair = {**summary, "only_a_images": ["/f/a.png"], "only_b_images": ["/f/b.png"]}
    comparisons = {("rgbd vs x", "d"): {"test": {"pairs": [pair], "pooled": summary}}}
    text = five_folds.markdown({"rgbd vs x": record, "d": record}, comparisons, args)
    assert "**rgbd vs x vs d** (paired, same images):" in text
    assert "- fold 0: only rgbd vs x (1): a.png" in text and "- fold 0: only d (1): b.png" in text


FAKE_RUN = ("import json, pathlib, sys; out = pathlib.Path(sys.argv[1]); out.mkdir(parents=True, exist_ok=True); "
            "(out / 'metrics.json').write_text(json.dumps({'checkpoint': str(out / 'best.ckpt')}))")


def _fake_runs(monkeypatch: pytest.MonkeyPatch) -> list[Path]:
    """Replace `effgrasp-train` and `effgrasp-eval` by a command that writes a finished ``metrics.json`` into
    its output folder; returns the folders it was started for, in order."""
    import sys

    started: list[Path] = []

    def command(folder: Path) -> list[str]:
        started.append(Path(folder))
        return [sys.executable, "-c", FAKE_RUN, str(folder)]

    monkeypatch.setattr(five_folds, "train_command", lambda arm, fold, args, folder: command(folder))
    monkeypatch.setattr(five_folds, "eval_command", lambda checkpoint, overrides, args, out: command(out))
    return started


CHANGES = [  # a setting changed after the runs finished, and what the refusal names
    (["--arm", "d", "data.modality=rgbd"], "data.modality: d -> rgbd"),
    (["--common", "data.depth_norm=table"], "data.depth_norm: (unset) -> table"),
    (["--budget-min", "2"], "trainer.max_time: 00:00:01:00 -> 00:00:02:00"),
    (["--output-size", "64"], "data.output_size: 32 -> 64"),
    (["--threads", "2"], "five_folds.threads: 1 -> 2"),
    (["--jacquard", "OTHER"], "/OTHER"),
]


def test_a_finished_run_is_reused_only_under_the_settings_it_was_made_with(tmp_path, monkeypatch):
    """Reused when nothing changed; refused in one line naming what differs (the arm's overrides, --common,
    --budget-min, --output-size, --threads; an evaluation's --jacquard) before any job starts, not silently
    reported beside runs of other settings."""
    from effgrasp.errors import RunDirError

    (tmp_path / "views").mkdir()
    (tmp_path / "OTHER").mkdir()
    started = _fake_runs(monkeypatch)
    base = ["--root", str(tmp_path), "--jacquard", str(tmp_path / "views"), "--jacquard-depths", "perfect",
            "--folds", "0", "--budget-min", "1", "--output-size", "32", "--work", str(tmp_path / "work"),
            "--arm", "rgbd", "data.modality=rgbd"]
    five_folds.run_jobs(five_folds.parse_args([*base, "--arm", "d", "data.modality=d"]))
    assert len(started) == 4  # two trainings, then the evaluation of each
    five_folds.run_jobs(five_folds.parse_args([*base, "--arm", "d", "data.modality=d"]))
    assert len(started) == 4  # all finished under these settings: reused
    for change, differs in CHANGES:
        if change[0] == "--arm":
            argv = [*base, *change]
        elif change[0] in base:  # replace the value given
            at = base.index(change[0])
            argv = [*base[:at], change[0], str(tmp_path / change[1]) if change[1] == "OTHER" else change[1],
                    *base[at + 2:], "--arm", "d", "data.modality=d"]
        else:
            argv = [*base, "--arm", "d", "data.modality=d", *change]
        with pytest.raises(RunDirError, match="made with other settings") as refused:
            five_folds.run_jobs(five_folds.parse_args(argv))
        message = str(refused.value)
        assert differs in message and message.endswith("pass another --work") and "\n" not in message, change
        assert len(started) == 4  # nothing started


def test_a_repeated_arm_name_is_an_error(tmp_path, capsys):
    with pytest.raises(SystemExit):
        five_folds.parse_args(["--root", str(tmp_path), "--arm", "d", "data.modality=d", "--arm", "d",
                               "data.modality=rgbd"])
    assert "--arm d: given twice" in capsys.readouterr().err


def test_a_failing_job_stops_the_others_and_starts_no_more(tmp_path, monkeypatch):
    """The first job that fails ends the sweep: the jobs running beside it are stopped (their folders, without
    metrics.json, start again from nothing next time) and no other job starts; one line names the failed one."""
    import subprocess
    import sys

    processes: list[subprocess.Popen] = []

    class Recorded(subprocess.Popen):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            processes.append(self)

    def command(arm, fold, args, folder):
        return [sys.executable, "-c", "import sys; sys.exit(3)" if "fail" in arm else "import time; time.sleep(60)"]

    monkeypatch.setattr(five_folds, "train_command", command)
    monkeypatch.setattr(five_folds.subprocess, "Popen", Recorded)
    args = five_folds.parse_args(["--root", str(tmp_path), "--folds", "0", "1", "--parallel", "2",
                                  "--work", str(tmp_path / "work"), "--arm", "slow", "a=1", "--arm", "bad", "fail"])
    try:
        with pytest.raises(RuntimeError, match=r"bad fold 0: rc 3; see .*jobs.log") as failed:
            five_folds.run_jobs(args)
        assert "\n" not in str(failed.value)
        assert len(processes) == 2  # fold 1 never started
        slow = processes[0]
        assert slow.poll() is not None and slow.returncode < 0  # stopped by a signal, not left running
        assert not (tmp_path / "work" / "slow" / "fold0" / "metrics.json").exists()
        assert not (tmp_path / "work" / "slow" / "fold1").exists()
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
                process.wait()


def test_a_run_of_before_the_record_is_judged_by_its_metrics_and_refused_in_one_line(tmp_path, capsys):
    """A finished run without ``run_record.json`` (made before it existed) is judged by its ``metrics.json``'s
    overrides, which lack --threads / --parallel: its settings are not all known, so it is refused; the command
    line says so in one line, exit status 2."""
    folder = tmp_path / "work" / "d" / "fold0"
    argv = ["--root", str(tmp_path), "--folds", "0", "--work", str(tmp_path / "work"), "--arm", "d", "data.modality=d"]
    args = five_folds.parse_args(argv)
    folder.mkdir(parents=True)
    (folder / "metrics.json").write_text(json.dumps(
        {"overrides": five_folds.train_overrides(args.arms["d"], 0, args, folder)}))
    with pytest.raises(SystemExit) as exited:
        five_folds.cli(argv)
    err = capsys.readouterr().err
    assert exited.value.code == 2 and err.count("\n") == 1
    assert err.startswith(f"five_folds: error: run folder {folder} was made with other settings ")
    assert "five_folds.threads: (unset) -> 1" in err and (folder / "metrics.json").is_file()
