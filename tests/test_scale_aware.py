"""experiments/scale_aware.py: the training budget it passes on (issue 21, bug 8)."""

from __future__ import annotations

from pathlib import Path

import pytest

import effgrasp.train
from effgrasp.errors import ConfigError
from effgrasp.train import trainer_max_time
from experiments import scale_aware


@pytest.mark.parametrize(("minutes", "max_time"), [(0.5, "00:00:00:30"), (1, "00:00:01:00"), (2.25, "00:00:02:15"),
                                                   (90.75, "00:01:30:45"), (1500, "01:01:00:00")])
def test_max_time_keeps_fractions_of_a_minute(monkeypatch, tmp_path: Path, minutes: float, max_time: str) -> None:
    """Half a minute is 30 s (``int(0.5)`` made it 0: a run stopped before its first step)."""
    seen = {}

    def fake_train(cfg):
        seen["max_time"] = cfg.trainer.max_time
        return {"checkpoint": None}

    monkeypatch.setattr(effgrasp.train, "train", fake_train)
    scale_aware.train_checkpoint(tmp_path, tmp_path / "scenes", 32, 1, minutes)
    assert seen["max_time"] == max_time == trainer_max_time(minutes)


@pytest.mark.parametrize("minutes", [0, -1, float("nan"), 0.001])
def test_max_time_refuses_a_budget_under_a_second(minutes: float) -> None:
    with pytest.raises(ConfigError, match="max_time"):
        trainer_max_time(minutes)
