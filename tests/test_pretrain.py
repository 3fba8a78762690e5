"""``make pretrain`` (effgrasp.pretrain): the model card block leaves the hand-written text alone and quotes
the randomisation it was drawn from, a finished run is reused only for the settings that made it (other
settings are refused in one line), every flag reaches the run, and nothing is written under ``weights/`` by
default."""

from __future__ import annotations

import csv
import json
import re
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from effgrasp import pretrain, pretrain_card
from effgrasp.synth.randomize import Randomization, draw


def test_card_block_replaces_only_itself(tmp_path: Path) -> None:
    card = tmp_path / "README.md"
    card.write_text("# Weights\n\nHand-written figures: 52 %.\n")
    pretrain_card.write_card_block(card, "generated A")
    pretrain_card.write_card_block(card, "generated B\nsecond line")
    text = card.read_text()
    assert text.startswith("# Weights\n\nHand-written figures: 52 %.\n")
    assert "generated A" not in text and text.count(pretrain_card.CARD_BEGIN) == 1
    assert f"{pretrain_card.CARD_BEGIN}\ngenerated B\nsecond line\n{pretrain_card.CARD_END}\n" in text
    (tmp_path / "new.md").unlink(missing_ok=True)
    pretrain_card.write_card_block(tmp_path / "new.md", "only")
    assert (tmp_path / "new.md").read_text() == f"{pretrain_card.CARD_BEGIN}\nonly\n{pretrain_card.CARD_END}\n"


def test_default_output_is_not_the_shipped_weights_folder() -> None:
    args = pretrain.parse([])
    assert not Path(args.out).resolve() == (Path(__file__).resolve().parents[1] / "weights")


def tiny_argv(tmp_path: Path, *extra: str) -> list[str]:
    """A pretraining of 6 + 2 scenes at 64², one epoch, everything under ``tmp_path``; ``extra`` arguments after."""
    return ["--scenes", "6", "--test-scenes", "2", "--res", "64", "--output-size", "64", "--budget-min", "1",
            "--model", "effgrasp_lite", "--modalities", "d", "--max-epochs", "1", "--batch-size", "2",
            "--data-dir", str(tmp_path / "scenes"), "--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path / "w"),
            "--train-override", "trainer.enable_progress_bar=false", "--train-override", "~callbacks.progress_bar",
            *extra]


def test_tiny_pretraining_writes_then_reuses_its_run_and_refuses_other_settings(tmp_path: Path, capsys) -> None:
    """``--depth-norm mean`` (not the default) reaches the checkpoint; the finished run is reused for the same
    arguments, and a run folder of other settings is refused in one line instead of being reused under them
    (a run at depth_norm=table, 224 px used to be reused for ``--depth-norm mean --output-size 300``, and the
    card then said mean / 300)."""
    from effgrasp.config import load_checkpoint
    from effgrasp.errors import RunDirError

    argv = tiny_argv(tmp_path, "--depth-norm", "mean")
    first = pretrain.pretrain(pretrain.parse(argv), "test")
    written = tmp_path / "w" / "effgrasp_lite-d.ckpt"
    run_dir = tmp_path / "runs" / "effgrasp_lite-d"
    assert written.is_file() and len(first) == 1
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["n"]["test"] == 2
    _, info = load_checkpoint(written)
    assert info["data"]["depth_norm"] == "mean" and info["data"]["output_size"] == 64
    assert "data.depth_norm=mean" in json.loads((run_dir / pretrain.RUN_RECORD).read_text())["overrides"]
    manifest = json.loads((tmp_path / "scenes" / "train" / "manifest.json").read_text())
    assert manifest["shape"] == "urdf" and manifest["randomization"] == Randomization().to_dict()
    stamp = (run_dir / "metrics.json").stat().st_mtime_ns
    again = pretrain.pretrain(pretrain.parse(argv), "test")  # finished: reused, not retrained
    assert (run_dir / "metrics.json").stat().st_mtime_ns == stamp
    assert again[0]["metrics"] == first[0]["metrics"]
    card = (tmp_path / "w" / "README.md").read_text()
    assert pretrain_card.CARD_BEGIN in card and "data.depth_norm=mean" in card
    assert "no real image was used" in card and "chosen on **val**" in card and "of the val choice" not in card
    outputs = {p: p.stat().st_mtime_ns for p in (tmp_path / "w").iterdir()}
    other = tiny_argv(tmp_path, "--depth-norm", "table", "--output-size", "72")
    with pytest.raises(RunDirError, match=r"made with other settings \(data.depth_norm: mean -> table; "
                                          r"data.output_size: 64 -> 72\)"):
        pretrain.pretrain(pretrain.parse(other), "test")
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "w").iterdir()} == outputs  # card and file untouched
    with pytest.raises(SystemExit) as exit_code:
        pretrain.main(other)
    lines = capsys.readouterr().err.strip().splitlines()
    assert exit_code.value.code == 2 and lines[-1].startswith("effgrasp-pretrain: error: run folder ")


def test_anneal_run_starts_from_the_selected_checkpoint_at_its_own_rate(tmp_path: Path) -> None:
    argv = tiny_argv(tmp_path, "--anneal-min", "1", "--anneal-lr", "0.0005", "--epoch-steps", "2")
    runs = pretrain.pretrain(pretrain.parse(argv), "test")
    first = json.loads((tmp_path / "runs" / "effgrasp_lite-d" / "metrics.json").read_text())
    for checkpoint in (first["checkpoint"], json.loads((tmp_path / "runs" / "effgrasp_lite-d-anneal" /
                                                        "metrics.json").read_text())["checkpoint"]):
        # --epoch-steps 2: the one epoch of each run ends after 2 of its 3 batches (5 train scenes, 2 a batch)
        assert torch.load(checkpoint, map_location="cpu", weights_only=False)["global_step"] == 2
    anneal_dir = tmp_path / "runs" / "effgrasp_lite-d-anneal"
    anneal = json.loads((anneal_dir / "metrics.json").read_text())
    assert f"init_from={first['checkpoint']}" in anneal["overrides"]
    assert "seed=1" in anneal["overrides"] and "module.optimizer.lr=0.0005" in anneal["overrides"]
    log_rows = csv.DictReader((anneal_dir / "csv" / "metrics.csv").read_text().splitlines())
    rates = {float(row["lr-Adam"]) for row in log_rows if row.get("lr-Adam")}
    assert rates == {0.0005}
    # the shipped file is the anneal run's own val choice
    assert runs[0]["metrics"] == anneal and runs[0]["run_dir"] == str(anneal_dir)
    written = torch.load(tmp_path / "w" / "effgrasp_lite-d.ckpt", map_location="cpu", weights_only=True)
    chosen = torch.load(anneal["checkpoint"], map_location="cpu", weights_only=True)["state_dict"]
    for key, value in written["state_dict"].items():
        assert torch.equal(value, chosen[key].to(value.dtype)), key


def test_an_anneal_starts_from_its_first_run_not_from_that_runs_own_start(tmp_path: Path) -> None:
    """``--train-override init_from=FILE init_input=adapt`` starts the first run from FILE; the anneal's overrides
    name its start once (a second ``init_from`` would be ambiguous) and keep every other extra override."""
    argv = ["--train-override", "init_from=weights/effgrasp_lite-d.ckpt", "--train-override", "init_input=adapt",
            "--train-override", "data.cache_max_gb=2", "--anneal-min", "5", "--anneal-lr", "0.0002"]
    args = pretrain.parse(argv)
    first = pretrain.train_overrides(args, "rgbd", tmp_path / "run")
    assert "init_from=weights/effgrasp_lite-d.ckpt" in first and "init_input=adapt" in first
    start = tmp_path / "run" / "epoch003.ckpt"
    anneal = pretrain.anneal_overrides(args, "rgbd", tmp_path / "anneal", start)
    assert [o for o in anneal if o.startswith("init_from=")] == [f"init_from={start}"]
    assert not any(o.startswith("init_input=") for o in anneal)
    assert "data.cache_max_gb=2" in anneal and "module.optimizer.lr=0.0002" in anneal


def test_epoch_steps_cut_the_epochs_of_both_runs(tmp_path: Path) -> None:
    """``--epoch-steps N``: both the first run and its anneal end an epoch (validate, keep a checkpoint) every N
    batches; without it no epoch is cut."""
    args = pretrain.parse(["--epoch-steps", "213", "--anneal-min", "20"])
    first = pretrain.train_overrides(args, "rgbd", tmp_path / "run")
    anneal = pretrain.anneal_overrides(args, "rgbd", tmp_path / "anneal", tmp_path / "run" / "epoch000.ckpt")
    assert "++trainer.limit_train_batches=213" in first and "++trainer.limit_train_batches=213" in anneal
    plain = pretrain.train_overrides(pretrain.parse([]), "rgbd", tmp_path / "run")
    assert not any("limit_train_batches" in override for override in plain)


def test_mixed_shape_scenes_are_recorded_in_their_manifests(tmp_path: Path) -> None:
    pretrain.pretrain(pretrain.parse(tiny_argv(tmp_path, "--shape", "mixed")), "test")
    for part, family in (("train", "train"), ("test", "test")):
        manifest = json.loads((tmp_path / "scenes" / part / "manifest.json").read_text())
        assert manifest["shape"] == "mixed" and manifest["objects"] == family
        assert all(p.name.startswith(f"{family}mixed") for p in (tmp_path / "scenes" / part).iterdir() if p.is_dir())
    assert "--shape mixed" in (tmp_path / "w" / "README.md").read_text()


def _drawn_shares(ranges: Randomization, count: int = 4000) -> dict[str, float]:
    """Shares of ``count`` scenes drawn by `effgrasp.synth.randomize.draw` (the oracle of the card's figures)."""
    tallies = dict.fromkeys(("finite", "wall", "clutter", "clean", "kinect", "stereo", "range"), 0)
    for index in range(count):
        values = draw(np.random.default_rng([7, index]), ranges, 300)
        background = values["table"].get("background", [])
        walls = sum(box["half_extents"][0] == 0.025 for box in background)  # the wall's thickness
        tallies["finite"] += "size" in values["table"]
        tallies["wall"] += walls > 0
        tallies["clutter"] += len(background) - walls > 0
        tallies[values["sensor"]["kind"]] += 1
        tallies["range"] += values["sensor"]["depth_as"] == "range"
    return {key: value / count for key, value in tallies.items()}


@pytest.mark.parametrize("ranges", [Randomization(), replace(Randomization(), table_finite=0.5, wall=0.4,
                                                              floor_clutter=(1, 3), clean_sensor=0.1,
                                                              kinect=0.5, range_depth=0.3)],
                         ids=["defaults", "other"])
def test_the_card_quotes_the_randomisation_it_was_drawn_from(ranges: Randomization) -> None:
    """The card's shares are the ranges' own, and agree with 4,000 draws: by default a finite table in 70 % of
    the scenes, a wall in 49 % and floor clutter in 56 % of all (the card used to say 70 % for all three)."""
    text = pretrain_card.randomization_summary(ranges)
    shares = _drawn_shares(ranges)

    def quoted(pattern: str) -> list[float]:
        match = re.search(pattern, text)
        assert match, (pattern, text)
        return [float(value) / 100 for value in match.groups()]

    (finite,) = quoted(r"in (\d+) % of the scenes a finite table")
    wall_of_finite, wall = quoted(r"wall beyond the far edge in (\d+) % of those \((\d+) % of all scenes\)")
    (clutter,) = quoted(r"at least one in (\d+) % of all scenes")
    clean, kinect, stereo = quoted(r"none \(the perfect depth\) in (\d+) % of the scenes, the structured-light "
                                   r"model in (\d+) %, the stereo model in (\d+) %")
    (range_depth,) = quoted(r"Euclidean range instead of z in (\d+) %")
    assert wall_of_finite == pytest.approx(ranges.wall)
    for stated, key in ((finite, "finite"), (wall, "wall"), (clutter, "clutter"), (clean, "clean"),
                        (kinect, "kinect"), (stereo, "stereo"), (range_depth, "range")):
        assert abs(stated - shares[key]) < 0.03, (key, stated, shares[key])
    args = pretrain.parse(["--modalities", "d"])
    assert text in pretrain_card.model_card(args, [], 0.0, "python -m effgrasp.pretrain", ranges)


def test_the_cards_use_lines_name_only_the_files_written() -> None:
    """A ``--modalities d`` run writes ``<out>/<model>-d.ckpt`` only: no ``weights/`` path, no ``-rgbd`` file."""
    out = Path("outputs/pretrain/weights")
    lines = pretrain_card.use_lines(out, [{"file": "effgrasp_half-d.ckpt", "modality": "d"}])
    assert all(f"={out / 'effgrasp_half-d.ckpt'} " in line for line in lines) and len(lines) == 3
    assert "rgb=" not in lines[0] and "depth=DEPTH.png" in lines[0]
    both = pretrain_card.use_lines(out, [{"file": "m-d.ckpt", "modality": "d"}, {"file": "m-rgbd.ckpt", "modality": "rgbd"}])
    assert "rgb=RGB.png depth=DEPTH.png" in both[3] and not any("rgbd" in line for line in both[:3])


def test_real_view_selection_keeps_every_epoch_and_chooses_the_most_right_the_later_on_a_tie(tmp_path: Path,
                                                                                               monkeypatch) -> None:
    """The choice among a run's epoch checkpoints, with `effgrasp.eval.evaluate_all` replaced by fixed counts:
    the most right top-1 grasps summed over the depth files wins, a tie goes to the later epoch, and a record of
    the same views and checkpoints is reused without scoring again."""
    import effgrasp.eval

    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    for epoch in range(3):
        torch.save({"epoch": epoch}, run_dir / "checkpoints" / f"epoch{epoch:03d}-val_acc0.5000.ckpt")
    torch.save({"epoch": 2}, run_dir / "checkpoints" / "last.ckpt")
    right = {("epoch000", "perfect"): 3, ("epoch000", "stereo"): 1, ("epoch001", "perfect"): 1,
             ("epoch001", "stereo"): 4, ("epoch002", "perfect"): 2, ("epoch002", "stereo"): 2}
    calls = []

    def fixed(checkpoint: Path, overrides: list[str], out: Path, precision: str = "32-true") -> dict:
        depth = next(o.split("=", 1)[1] for o in overrides if o.startswith("data.dataset.depth="))
        calls.append((Path(checkpoint).name, depth, overrides))
        return {"n": 5, "correct": right[Path(checkpoint).name[:8], depth]}

    monkeypatch.setattr(effgrasp.eval, "evaluate_all", fixed)
    (tmp_path / "views").mkdir()
    args = pretrain.parse(["--select-root", str(tmp_path / "views"), "--select-data", "jacquard"])
    record = pretrain.select_on_views(run_dir, args)
    assert [row["epoch"] for row in record["checkpoints"]] == [0, 1, 2]  # last.ckpt is not a candidate
    assert [row["pooled"] for row in record["checkpoints"]] == [[4, 10], [5, 10], [4, 10]]
    assert Path(record["chosen"]).name.startswith("epoch001")
    assert pretrain.selected_checkpoint(run_dir) == Path(record["chosen"])
    assert calls[0][2] == ["data=jacquard", f"data.root={tmp_path / 'views'}", "data.dataset.depth=perfect"]
    right[("epoch002", "stereo")] = 3  # now 5 as well: the tie goes to the later epoch
    (run_dir / pretrain.REAL_SELECTION).unlink()
    assert Path(pretrain.select_on_views(run_dir, args)["chosen"]).name.startswith("epoch002")
    scored = len(calls)
    assert pretrain.select_on_views(run_dir, args) == json.loads((run_dir / pretrain.REAL_SELECTION).read_text())
    assert len(calls) == scored  # the same views and checkpoints: reused
    # a resumed run that redid epoch 1 (a newer "-v1" file) and went on to epoch 3: scored anew, one file an epoch
    time.sleep(0.01)
    torch.save({"epoch": 1}, run_dir / "checkpoints" / "epoch001-val_acc0.5000-v1.ckpt")
    torch.save({"epoch": 3}, run_dir / "checkpoints" / "epoch003-val_acc0.5000.ckpt")
    right[("epoch001", "stereo")], right[("epoch003", "perfect")], right[("epoch003", "stereo")] = 9, 0, 0
    record = pretrain.select_on_views(run_dir, args)
    assert len(calls) > scored and [row["epoch"] for row in record["checkpoints"]] == [0, 1, 2, 3]
    assert Path(record["chosen"]).name == "epoch001-val_acc0.5000-v1.ckpt" and Path(record["chosen"]).is_absolute()
    # views read with a depth key their data config lacks: refused before any training, in one line
    from effgrasp.errors import ConfigError

    with pytest.raises(ConfigError, match="--select-data cornell --select-depths perfect"):
        pretrain.check_selection(pretrain.parse(["--select-root", str(tmp_path / "views"), "--select-data", "cornell"]))
    with pytest.raises(ConfigError, match="no such folder"):
        pretrain.check_selection(pretrain.parse(["--select-root", str(tmp_path / "none")]))


def test_pretraining_chosen_on_views_anneals_from_that_choice_and_ships_the_better_on_them(tmp_path: Path) -> None:
    """``--select-root``: both runs keep every epoch, each is chosen on the views (here generated scenes read
    with both depth files), the anneal starts from the first run's choice, the file holds the anneal's choice
    (its start's where that has more right on the views) and the card says it was chosen on views, not on val."""
    from effgrasp.synth.generate import generate_scenes

    views = generate_scenes(tmp_path / "views", 3, res=64, seed=11, objects="test", randomize=True, progress=False)
    argv = tiny_argv(tmp_path, "--max-epochs", "2", "--anneal-min", "1", "--select-root", str(views[0].parent),
                     "--select-data", "synthetic")
    runs = pretrain.pretrain(pretrain.parse(argv), "test")
    first, anneal = tmp_path / "runs" / "effgrasp_lite-d", tmp_path / "runs" / "effgrasp_lite-d-anneal"
    records = [json.loads((run / pretrain.REAL_SELECTION).read_text()) for run in (first, anneal)]
    for record in records:
        assert [row["epoch"] for row in record["checkpoints"]] == [0, 1]
        assert all(row["n"] == {"perfect": 3, "stereo": 3} for row in record["checkpoints"])
        best = max(record["checkpoints"], key=lambda row: (row["pooled"][0], row["epoch"]))
        assert record["chosen"] == best["path"]
    assert "callbacks.model_checkpoint.save_top_k=-1" in json.loads((first / pretrain.RUN_RECORD).read_text())["overrides"]
    assert f"init_from={records[0]['chosen']}" in json.loads((anneal / "metrics.json").read_text())["overrides"]
    written = torch.load(tmp_path / "w" / "effgrasp_lite-d.ckpt", map_location="cpu", weights_only=True)
    shipped = 0 if pretrain.views_right(first) > pretrain.views_right(anneal) else 1  # the start only if it has more
    chosen = torch.load(records[shipped]["chosen"], map_location="cpu", weights_only=True)["state_dict"]
    for key, value in written["state_dict"].items():
        assert torch.equal(value, chosen[key].to(value.dtype)), key
    assert written["pretrain"]["real_selection"] == records[shipped] == runs[0]["real_selection"]
    card = (tmp_path / "w" / "README.md").read_text()
    assert "checkpoint chosen on **real views**" in card and "was chosen on **real views**, not on val" in card
    assert "whose own real-view choice is the file" in card
    assert "no real image was used" not in card and "no real image was trained on" in card
    assert "val top-1 of the val choice" in card and "zero-shot on Cornell / Jacquard" not in card


def test_an_anneal_that_scores_fewer_right_on_the_views_than_its_start_ships_the_start(tmp_path: Path,
                                                                                     monkeypatch) -> None:
    """``--select-root`` with ``--anneal-min``: the file is the anneal's real-view choice unless the first run's
    choice (the anneal's start) has more right on the same views; then the start is the file and the card
    names its run (seen: 29 of 46 right for the start, 23 for the anneal's best, and the anneal's was shipped).
    Training and scoring are replaced: each run writes two epoch checkpoints whose only weight is its identity,
    and the views' counts are fixed per checkpoint."""
    import effgrasp.eval

    right = {("effgrasp_lite-d", 0): 2, ("effgrasp_lite-d", 1): 5, ("effgrasp_lite-d-anneal", 0): 3,
             ("effgrasp_lite-d-anneal", 1): 1}

    def fake_train(run_dir: Path, overrides: list[str]) -> None:
        (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
        for epoch in range(2):
            identity = float(list(right).index((run_dir.name, epoch)))
            torch.save({"state_dict": {"net.identity": torch.tensor([identity])}, "effgrasp": {}, "epoch": epoch,
                        "global_step": 10 * (epoch + 1)},
                       run_dir / "checkpoints" / f"epoch{epoch:03d}-val_acc0.5000.ckpt")
        metrics = {"params": 1, "seconds": 60.0, "val": {"acc": 0.5}, "test": {"acc": 0.4, "acc_topk": 0.5},
                   "n": {"train": 5, "val": 1, "test": 2}, "overrides": overrides}
        (run_dir / "metrics.json").write_text(json.dumps(metrics))

    def fixed(checkpoint: Path, overrides: list[str], out: Path, precision: str = "32-true") -> dict:
        checkpoint = Path(checkpoint)
        return {"n": 4, "correct": right[checkpoint.parent.parent.name, int(checkpoint.name[5:8])]}

    monkeypatch.setattr(pretrain, "train_or_reuse", fake_train)
    monkeypatch.setattr(effgrasp.eval, "evaluate_all", fixed)
    (tmp_path / "views").mkdir()
    argv = tiny_argv(tmp_path, "--anneal-min", "1", "--select-root", str(tmp_path / "views"), "--select-data", "jacquard")
    runs = pretrain.pretrain(pretrain.parse(argv), "test")
    first, anneal = tmp_path / "runs" / "effgrasp_lite-d", tmp_path / "runs" / "effgrasp_lite-d-anneal"
    assert (pretrain.views_right(first), pretrain.views_right(anneal)) == (10, 6)  # 5 + 5 against 3 + 3
    written = torch.load(tmp_path / "w" / "effgrasp_lite-d.ckpt", map_location="cpu", weights_only=True)
    assert written["state_dict"]["net.identity"].item() == 1.0  # the first run's epoch 1, not the anneal's epoch 0
    assert runs[0]["run_dir"] == str(first) and written["pretrain"]["real_selection"]["chosen"].startswith(str(first))
    assert "(run `effgrasp_lite-d`) was chosen on **real views**" in (tmp_path / "w" / "README.md").read_text()
    right[("effgrasp_lite-d-anneal", 1)] = 5  # now a tie (10 against 10): the anneal's choice is the file again
    for run in (first, anneal):
        (run / pretrain.REAL_SELECTION).unlink()
    pretrain.pretrain(pretrain.parse(argv), "test")
    written = torch.load(tmp_path / "w" / "effgrasp_lite-d.ckpt", map_location="cpu", weights_only=True)
    assert written["state_dict"]["net.identity"].item() == 3.0  # the anneal's epoch 1
