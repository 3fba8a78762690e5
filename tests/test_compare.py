"""effgrasp.compare: the exact McNemar test against scipy's binomial test, Newcombe's paired interval against his
published examples, the 2 x 2 table and its pooling, and effgrasp-compare on prediction files (Markdown, JSON,
several pairs, a mismatched image set refused in one line)."""

from __future__ import annotations

import csv
import json
from fractions import Fraction
from math import comb
from pathlib import Path

import pytest
from scipy.stats import binomtest

from effgrasp.compare import (
    aligned_decisions,
    compare_runs,
    discordant_images,
    main,
    mcnemar_exact,
    paired_difference_interval,
    paired_table,
    pool_tables,
    short_names,
)
from effgrasp.errors import InputError
from effgrasp.predictions import PREDICTION_COLUMNS


@pytest.mark.parametrize("only_a,only_b", [(b, c) for b in range(0, 31, 3) for c in range(0, 31, 2) if b + c]
                         + [(30, 70), (412, 377), (900, 1000), (2500, 2604), (1, 0), (0, 1)])
def test_mcnemar_exact_is_scipys_two_sided_binomial_test(only_a, only_b):
    expected = binomtest(only_a, only_a + only_b, 0.5, alternative="two-sided").pvalue
    assert mcnemar_exact(only_a, only_b) == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_mcnemar_exact_hand_worked():
    """1 against 6 discordant images: 2 (C(7,0) + C(7,1)) / 2^7 = 16/128 = 0.125; none discordant: 1;
    equal splits: 1."""
    assert mcnemar_exact(1, 6) == mcnemar_exact(6, 1) == 0.125
    assert mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(7, 7) == 1.0
    exact = Fraction(2 * sum(comb(50, k) for k in range(12)), 2**50)  # 11 against 39
    assert mcnemar_exact(11, 39) == float(exact)


@pytest.mark.parametrize("table,low,high", [
    # Newcombe (1998), Statistics in Medicine 17:2635-2650, method 10 (e, f, g, h): his published limits
    ((36, 12, 2, 0), 0.0569, 0.3404),
    ((18, 12, 2, 18), 0.0562, 0.3290),
    ((53, 0, 0, 1), -0.0729, 0.0729),
    ((0, 30, 0, 0), 0.8395, 1.0),
])
def test_newcombe_paired_interval_reproduces_his_examples(table, low, high):
    cells = dict(zip(("both", "only_a", "only_b", "neither"), table, strict=True))
    got = paired_difference_interval(cells)
    assert got == pytest.approx((low, high), abs=6e-5)
    swapped = paired_difference_interval({**cells, "only_a": cells["only_b"], "only_b": cells["only_a"]})
    assert swapped == pytest.approx((-got[1], -got[0]), abs=1e-12)  # B − A is the mirror image


def test_paired_table_and_pooling():
    table = paired_table([1, 1, 0, 0, 1, 0], [1, 0, 1, 0, 0, 0])
    assert table == {"both": 1, "only_a": 2, "only_b": 1, "neither": 2, "n": 6}
    assert pool_tables([table, table]) == {"both": 2, "only_a": 4, "only_b": 2, "neither": 4, "n": 12}
    with pytest.raises(ValueError, match="same images"):
        paired_table([1, 0], [1])


def write_run(folder: Path, decisions: dict[str, int]) -> Path:
    """A run folder with a predictions.csv of the given top-1 decisions (other columns filled plausibly)."""
    folder.mkdir(parents=True, exist_ok=True)
    with (folder / "predictions.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=PREDICTION_COLUMNS)
        writer.writeheader()
        for index, (path, ok) in enumerate(decisions.items()):
            writer.writerow({"index": index, "path": path, "object_id": "o", "cx": 1, "cy": 2, "angle": 0.1,
                             "length": 30, "jaw": 15, "score": 0.5, "top1_correct": ok, "topk_correct": ok,
                             "best_iou": 0.5 if ok else 0.1, "angle_diff_deg": 3.0, "gt_distance": 1.0, "n_gt": 2})
    return folder


def test_mismatched_images_are_refused_naming_the_first_difference(tmp_path, capsys):
    a = write_run(tmp_path / "a", {"/d/x1.png": 1, "/d/x2.png": 0, "/d/x3.png": 1})
    b = write_run(tmp_path / "b", {"/d/x1.png": 1, "/d/x3.png": 0, "/d/x4.png": 1})
    with pytest.raises(InputError, match=r"^not the same images: /d/x2\.png is in .*a/predictions\.csv but not in "):
        compare_runs([a], [b])
    with pytest.raises(InputError, match="appears twice"):
        aligned_decisions([{"path": "p", "top1_correct": 1}] * 2, [{"path": "p", "top1_correct": 1}])
    assert main([str(a), str(b)]) == 2
    message = capsys.readouterr().err
    assert message.startswith("effgrasp-compare: error: not the same images: /d/x2.png") and message.count("\n") == 1


def test_cli_writes_markdown_and_json_and_pools_pairs(tmp_path, capsys):
    """Two folds: fold 0 A right on x1, x2, B on x1, x3; fold 1 A right on y1, y2, y3, B on y1. Pooled: both 2,
    only A 3 (x2, y2, y3), only B 1 (x3), neither 2 (x4, y4) — rows matched by path, whatever their order."""
    folds = {"fold0": ({"/x1": 1, "/x2": 1, "/x3": 0, "/x4": 0}, {"/x4": 0, "/x3": 1, "/x2": 0, "/x1": 1}),
             "fold1": ({"/y1": 1, "/y2": 1, "/y3": 1, "/y4": 0}, {"/y1": 1, "/y2": 0, "/y3": 0, "/y4": 0})}
    for fold, (a, b) in folds.items():
        write_run(tmp_path / "runs" / fold / "finetune", a)
        write_run(tmp_path / "runs" / fold / "scratch", b)
    out = tmp_path / "report"
    assert main([str(tmp_path / "runs" / "*" / "finetune"), "--names", "finetune", "scratch", "--",
                 str(tmp_path / "runs" / "*" / "scratch"), "--out", str(out)]) == 0  # options on either side
    text = capsys.readouterr().out
    record = json.loads((out / "compare.json").read_text())
    assert [Path(p["a"]).parent.parent.name for p in record["pairs"]] == ["fold0", "fold1"]
    pooled = record["pooled"]
    assert {k: pooled[k] for k in ("both", "only_a", "only_b", "neither", "n")} == {
        "both": 2, "only_a": 3, "only_b": 1, "neither": 2, "n": 8}
    assert pooled["difference"] == pytest.approx(2 / 8) and pooled["p_value"] == pytest.approx(mcnemar_exact(3, 1))
    assert pooled["ci95"] == pytest.approx(list(paired_difference_interval(pooled)))
    assert text == (out / "compare.md").read_text()
    assert "| `fold0/finetune` vs `fold0/scratch` | 4 | 1 | 1 | 1 | 1 |" in text
    assert "| **pooled (2 pairs)** | 8 | 2 | 3 | 1 | 2 | 62.5 % (5/8; 95 % CI 30.6-86.3) |" in text
    assert "+25.0 points" in text and "p = 0.625" in text and "finetune − scratch" in text

    assert main([str(tmp_path / "runs" / "fold0" / "finetune" / "predictions.csv"),
                 str(tmp_path / "runs" / "fold0" / "scratch"), "--json"]) == 0
    single = json.loads(capsys.readouterr().out)
    assert {**single["pooled"], "a": single["pairs"][0]["a"], "b": single["pairs"][0]["b"]} == single["pairs"][0]
    assert single["pooled"]["n"] == 4 and single["names"] == ["A", "B"]


def test_two_quoted_globs_pair_their_matches_like_the_separated_form(tmp_path, capsys):
    """``effgrasp-compare "runs/*/finetune" "runs/*/scratch"`` (each side a quoted glob) pairs the sorted matches,
    as ``A1 A2 -- B1 B2`` does; a side whose glob matches nothing is named in one line."""
    for fold, (a, b) in {"fold0": ({"/x1": 1, "/x2": 1}, {"/x1": 0, "/x2": 1}),
                         "fold1": ({"/y1": 1, "/y2": 0}, {"/y1": 0, "/y2": 0})}.items():
        write_run(tmp_path / "runs" / fold / "finetune", a)
        write_run(tmp_path / "runs" / fold / "scratch", b)
    globs = [str(tmp_path / "runs" / "*" / "finetune"), str(tmp_path / "runs" / "*" / "scratch")]
    assert main([*globs, "--json"]) == 0, capsys.readouterr().err
    quoted = json.loads(capsys.readouterr().out)
    assert main([globs[0], "--", globs[1], "--json"]) == 0
    assert quoted == json.loads(capsys.readouterr().out)
    assert [Path(p["a"]).parent.parent.name for p in quoted["pairs"]] == ["fold0", "fold1"]
    assert {k: quoted["pooled"][k] for k in ("both", "only_a", "only_b", "neither")} == {
        "both": 1, "only_a": 2, "only_b": 0, "neither": 1}
    assert main([globs[0], str(tmp_path / "runs" / "*" / "missing")]) == 2
    message = capsys.readouterr().err
    assert "missing" in message and message.count("\n") == 1


def test_short_names_drop_the_shared_folders():
    assert short_names(["o/ft/fold0/finetune/p.csv", "o/ft/fold1/finetune/p.csv"]) == ["fold0/finetune", "fold1/finetune"]
    assert short_names(["o/ft/fold0/finetune/p.csv"]) == ["finetune"]


def exact_mcnemar_power(pairs: int, only_a_rate: float, only_b_rate: float, alpha: float = 0.05) -> float:
    """The exact McNemar test's power (scipy's binomial distributions): the discordant count D ~ Bin(n, ψ), then
    only-A ~ Bin(D, p_A / ψ); the test rejects where 2 P(X <= min) < alpha."""
    import numpy as np
    from scipy.stats import binom

    psi = only_a_rate + only_b_rate
    power = 0.0
    for d in range(1, pairs + 1):
        weight = binom.pmf(d, pairs, psi)
        if weight < 1e-13:
            continue
        tails = 2 * binom.cdf(np.arange(d + 1), d, 0.5)
        c = int(np.flatnonzero(tails < alpha)[-1]) if (tails < alpha).any() else -1
        if c >= 0:
            q = only_a_rate / psi
            power += weight * (binom.cdf(c, d, q) + binom.sf(d - c - 1, d, q))
    return power


@pytest.mark.parametrize("difference,discordance", [(0.03, 0.12), (0.05, 0.2), (0.03, 0.06)])
def test_sample_size_gives_the_exact_tests_power(difference, discordance):
    """Connor's normal-approximation sample size against the exact test's power at that size: about 80 % (76 % at
    ψ = 0.06, where about 30 discordant images make the exact test conservative)."""
    from effgrasp.compare import mcnemar_detectable_difference, mcnemar_pairs_needed

    pairs = mcnemar_pairs_needed(difference, discordance)
    rate_a, rate_b = (discordance + difference) / 2, (discordance - difference) / 2
    assert 0.75 <= exact_mcnemar_power(pairs, rate_a, rate_b) <= 0.83
    detectable = mcnemar_detectable_difference(pairs, discordance)
    assert detectable == pytest.approx(difference, abs=2e-4)
    assert mcnemar_pairs_needed(detectable, discordance) <= pairs


def test_images_option_names_the_discordant_images_of_each_pair(tmp_path, capsys):
    """Fold 0: only A right on /d0/x2, only B on /d0/x3; fold 1: only A on /d1/y2 and /d1/y3, none only B. The
    lists are the 2 × 2 table's off-diagonal cells by name, worked out here by hand."""
    write_run(tmp_path / "fold0" / "a", {"/d0/x1": 1, "/d0/x2": 1, "/d0/x3": 0, "/d0/x4": 0})
    write_run(tmp_path / "fold0" / "b", {"/d0/x4": 0, "/d0/x3": 1, "/d0/x2": 0, "/d0/x1": 1})
    write_run(tmp_path / "fold1" / "a", {"/d1/y1": 1, "/d1/y2": 1, "/d1/y3": 1, "/d1/y4": 0})
    write_run(tmp_path / "fold1" / "b", {"/d1/y1": 1, "/d1/y2": 0, "/d1/y3": 0, "/d1/y4": 0})
    result = compare_runs([tmp_path / "fold0" / "a", tmp_path / "fold1" / "a"],
                          [tmp_path / "fold0" / "b", tmp_path / "fold1" / "b"], images=True)
    assert [(p["only_a_images"], p["only_b_images"]) for p in result["pairs"]] == [
        (["/d0/x2"], ["/d0/x3"]), (["/d1/y2", "/d1/y3"], [])]
    assert [len(p["only_a_images"]) for p in result["pairs"]] == [p["only_a"] for p in result["pairs"]]
    assert "only_a_images" not in compare_runs([tmp_path / "fold0" / "a"], [tmp_path / "fold0" / "b"])["pairs"][0]

    assert main([str(tmp_path / "*" / "a"), "--", str(tmp_path / "*" / "b"), "--images", "--names", "ft", "sc"]) == 0
    text = capsys.readouterr().out
    assert "## The images only one side gets right" in text
    assert "- `fold0/a` vs `fold0/b`: only ft (1): x2" in text and "- `fold0/a` vs `fold0/b`: only sc (1): x3" in text
    assert "- `fold1/a` vs `fold1/b`: only ft (2): y2, y3" in text and "only sc (0): -" in text
    assert main([str(tmp_path / "fold0" / "a"), str(tmp_path / "fold0" / "b")]) == 0
    assert "only one side" not in capsys.readouterr().out
    assert discordant_images(["p", "q", "r"], [1, 0, 0], [0, 1, 0]) == {"only_a": ["p"], "only_b": ["q"]}
