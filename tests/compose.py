"""Compose the project's real Hydra configs in tests (no ``@hydra.main``, no working-dir change); the tiny
training overrides and the sweep sizes the experiment tests share."""

from __future__ import annotations

from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

import effgrasp.config  # noqa: F401  (registers the ``channels`` resolver)

CONF_DIR = Path(__file__).resolve().parents[1] / "conf"
TINY = ["data=synthetic", "model=effgrasp_lite", "data.output_size=96", "trainer.max_epochs=1",
        "++trainer.limit_train_batches=2", "++trainer.limit_val_batches=1"]
# experiment -> number of jobs of its sweep (the cartesian product of hydra.sweeper.params)
SWEEP_SIZES = {"cornell_iw": 3 * 5, "cornell_ow": 3 * 5, "jacquard": 3, "ablation": 4 * 3,
               "scale_factor": 5 * 2 * 5, "model_size": 3, "cornell_finetune": 5}


def compose_config(name: str, overrides: list[str] | None = None, output_dir: Path | None = None) -> DictConfig:
    """The config ``conf/<name>.yaml`` with ``overrides``; ``paths.output_dir`` set to ``output_dir``."""
    extra = [f"paths.output_dir={output_dir}"] if output_dir is not None else []
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=[*(overrides or []), *extra])


def compose_with_hydra(overrides: list[str]) -> DictConfig:
    """``conf/train.yaml`` with ``overrides``, including the ``hydra`` node (sweeper, launcher, choices)."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name="train", overrides=overrides, return_hydra_config=True)
