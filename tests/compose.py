"""Compose the project's real Hydra configs in tests (no ``@hydra.main``, no working-dir change)."""

from __future__ import annotations

from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

import effgrasp.config  # noqa: F401  (registers the ``channels`` resolver)

CONF_DIR = Path(__file__).resolve().parents[1] / "conf"


def compose_config(name: str, overrides: list[str] | None = None, output_dir: Path | None = None) -> DictConfig:
    """The config ``conf/<name>.yaml`` with ``overrides``; ``paths.output_dir`` set to ``output_dir``."""
    extra = [f"paths.output_dir={output_dir}"] if output_dir is not None else []
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=[*(overrides or []), *extra])
