"""``make pretrain`` (effgrasp.pretrain): the model card block leaves the hand-written text alone, a finished
run is reused and an interrupted one resumed, and nothing is written under ``weights/`` by default."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import torch

from effgrasp import pretrain


def test_card_block_replaces_only_itself(tmp_path: Path) -> None:
    card = tmp_path / "README.md"
    card.write_text("# Weights\n\nHand-written figures: 52 %.\n")
    pretrain.write_card_block(card, "generated A")
    pretrain.write_card_block(card, "generated B\nsecond line")
    text = card.read_text()
    assert text.startswith("# Weights\n\nHand-written figures: 52 %.\n")
    assert "generated A" not in text and text.count(pretrain.CARD_BEGIN) == 1
    assert f"{pretrain.CARD_BEGIN}\ngenerated B\nsecond line\n{pretrain.CARD_END}\n" in text
    (tmp_path / "new.md").unlink(missing_ok=True)
    pretrain.write_card_block(tmp_path / "new.md", "only")
    assert (tmp_path / "new.md").read_text() == f"{pretrain.CARD_BEGIN}\nonly\n{pretrain.CARD_END}\n"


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


def test_tiny_pretraining_writes_then_reuses_its_run(tmp_path: Path) -> None:
    argv = tiny_argv(tmp_path, "--train-override", "data.depth_norm=table")
    first = pretrain.pretrain(pretrain.parse(argv), "test")
    written = tmp_path / "w" / "effgrasp_lite-d.ckpt"
    assert written.is_file() and len(first) == 1
    metrics = json.loads((tmp_path / "runs" / "effgrasp_lite-d" / "metrics.json").read_text())
    assert metrics["n"]["test"] == 2
    # the default shape is not recorded: sets generated before --shape existed are still reused
    assert "shape" not in json.loads((tmp_path / "scenes" / "train" / "manifest.json").read_text())
    stamp = (tmp_path / "runs" / "effgrasp_lite-d" / "metrics.json").stat().st_mtime_ns
    again = pretrain.pretrain(pretrain.parse(argv), "test")  # finished: reused, not retrained
    assert (tmp_path / "runs" / "effgrasp_lite-d" / "metrics.json").stat().st_mtime_ns == stamp
    assert again[0]["metrics"] == first[0]["metrics"]
    from effgrasp.config import load_checkpoint

    _, info = load_checkpoint(written)
    assert info["data"]["depth_norm"] == "table"
    assert pretrain.CARD_BEGIN in (tmp_path / "w" / "README.md").read_text()


def test_anneal_run_starts_from_the_selected_checkpoint_at_its_own_rate(tmp_path: Path) -> None:
    argv = tiny_argv(tmp_path, "--anneal-min", "1", "--anneal-lr", "0.0005")
    runs = pretrain.pretrain(pretrain.parse(argv), "test")
    first = json.loads((tmp_path / "runs" / "effgrasp_lite-d" / "metrics.json").read_text())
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


def test_mixed_shape_scenes_are_recorded_in_their_manifests(tmp_path: Path) -> None:
    pretrain.pretrain(pretrain.parse(tiny_argv(tmp_path, "--shape", "mixed")), "test")
    for part, family in (("train", "train"), ("test", "test")):
        manifest = json.loads((tmp_path / "scenes" / part / "manifest.json").read_text())
        assert manifest["shape"] == "mixed" and manifest["objects"] == family
        assert all(p.name.startswith(f"{family}mixed") for p in (tmp_path / "scenes" / part).iterdir() if p.is_dir())
    assert "--shape mixed" in (tmp_path / "w" / "README.md").read_text()
