"""`experiments.finetune_vs_scratch` (two arms of `experiments.five_folds`): both arms of a fold run with the same
settings, and the table pools them."""

from __future__ import annotations

import json
from pathlib import Path

from effgrasp.compare import compare_runs
from experiments import finetune_vs_scratch

REPO = Path(__file__).resolve().parents[1]


def test_both_arms_differ_only_in_init_from(tmp_path):
    args = finetune_vs_scratch.parse_args(["--root", str(tmp_path), "--extra", "data.test_root=null"])
    finetune = finetune_vs_scratch.run_command("finetune", 3, args, tmp_path / "f")
    scratch = finetune_vs_scratch.run_command("scratch", 3, args, tmp_path / "s")
    assert [a for a in finetune if a not in scratch] == [f"paths.output_dir={tmp_path / 'f'}",
                                                         f"init_from={args.init}"]
    assert [a for a in scratch if a not in finetune] == [f"paths.output_dir={tmp_path / 's'}"]
    assert {"data.split=object", "data.fold=3", "++trainer.max_time=00:00:25:00", "seed=0",
            "data.test_root=null"} <= set(scratch)


def test_a_fold_runs_both_arms_and_pools_their_test_images(synthetic_root, tmp_path):
    work = tmp_path / "work"
    argv = ["--data", "synthetic", "--root", str(synthetic_root / "train"), "--init",
            str(REPO / "weights" / "effgrasp_lite-d.ckpt"), "--folds", "0", "--budget-min", "1", "--max-epochs", "1",
            "--output-size", "32", "--work", str(work), "--extra", "data.test_root=null",
            "++trainer.limit_train_batches=1"]
    payload = finetune_vs_scratch.main(argv)

    runs = {arm: json.loads((work / arm / "fold0" / "metrics.json").read_text()) for arm in ("finetune", "scratch")}
    assert any(o.startswith("init_from=") for o in runs["finetune"]["overrides"])
    assert not any(o.startswith("init_from=") for o in runs["scratch"]["overrides"])
    assert runs["finetune"]["n"] == runs["scratch"]["n"]
    test_n = runs["finetune"]["n"]["test"]
    assert test_n > 0
    for arm in ("finetune", "scratch"):
        fold = payload["folds"][0][arm]
        assert fold["test_n"] == test_n
        assert fold["test_correct"] == round(runs[arm]["test"]["acc"] * test_n)
        assert payload["pooled"][arm] == {"test_correct": fold["test_correct"], "test_n": test_n,
                                          "test_acc": fold["test_correct"] / test_n}
    text = (work / "finetune_vs_scratch.md").read_text()
    assert "| 0 |" in text and "| pooled test |" in text

    # the paired comparison: the fold's 2 x 2 table from both runs' predictions.csv, its margins the arms' counts
    fold = payload["paired"]["folds"][0]
    assert fold["n"] == test_n and payload["paired"]["unpaired"] == []
    assert fold["both"] + fold["only_a"] == payload["folds"][0]["finetune"]["test_correct"]
    assert fold["both"] + fold["only_b"] == payload["folds"][0]["scratch"]["test_correct"]
    pooled = payload["paired"]["pooled"]
    assert {k: pooled[k] for k in fold} == fold and "Fine-tuned − scratch: **" in text
    same = compare_runs([work / "finetune" / "fold0"], [work / "scratch" / "fold0"])["pooled"]
    assert same == pooled  # what effgrasp-compare says of the same two runs

    # finished runs are reused, not run again
    stamps = {arm: (work / arm / "fold0" / "metrics.json").stat().st_mtime_ns for arm in runs}
    assert finetune_vs_scratch.main(argv) == payload
    assert stamps == {arm: (work / arm / "fold0" / "metrics.json").stat().st_mtime_ns for arm in runs}
