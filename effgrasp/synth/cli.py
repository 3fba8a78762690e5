"""``effgrasp-synth`` (Hydra, ``conf/synth.yaml``): :func:`effgrasp.synth.generate.generate_scenes` with
the config's settings; a bad setting is a one-line :class:`effgrasp.errors.ConfigError`."""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from effgrasp.config import CONF_DIR, run_entry_point
from effgrasp.errors import ConfigError
from effgrasp.synth.generate import generate_scenes
from effgrasp.synth.objects import SHAPES, object_family
from effgrasp.synth.randomize import Randomization
from effgrasp.synth.world import (
    Gripper,
)


def synth(cfg: DictConfig) -> list[Path]:
    """``effgrasp-synth``'s task: :func:`generate_scenes` with the settings of ``conf/synth.yaml``; a bad
    setting raises :class:`effgrasp.errors.ConfigError` (one line from the entry point)."""
    try:
        gripper = Gripper.from_dict(OmegaConf.to_container(cfg.gripper)) if cfg.get("gripper") else None
        ranges = Randomization.from_dict(OmegaConf.to_container(cfg.randomization, resolve=True)
                                         if cfg.get("randomization") else None)
        object_family(str(cfg.objects))
    except (TypeError, ValueError) as err:
        raise ConfigError(str(err)) from err
    if str(cfg.shape) not in SHAPES:
        raise ConfigError(f"shape must be one of {SHAPES}, got {cfg.shape!r}")
    directories = generate_scenes(cfg.out, int(cfg.scenes), res=int(cfg.res), seed=int(cfg.seed),
                                  objects=str(cfg.objects), objects_per_scene=int(cfg.objects_per_scene),
                                  shape=str(cfg.shape), renderer=str(cfg.renderer), validate=bool(cfg.validate),
                                  n_centres=int(cfg.n_centres), n_angles=int(cfg.n_angles),
                                  max_grasps=int(cfg.max_grasps), max_attempts=int(cfg.max_attempts),
                                  camera_height=float(cfg.camera_height), view_width=float(cfg.view_width),
                                  gripper=gripper, progress=bool(cfg.progress),
                                  randomize=bool(cfg.get("randomize", False)), randomization=ranges)
    print(f"wrote {len(directories)} scenes to {cfg.out}")
    return directories


@hydra.main(config_path=CONF_DIR, config_name="synth", version_base="1.3")
def main(cfg: DictConfig) -> None:
    """Console entry ``effgrasp-synth`` (Hydra; the config is ``conf/synth.yaml``): parses and runs
    :func:`synth` through :func:`effgrasp.config.run_entry_point` (bad input: one line, exit status 2)."""
    run_entry_point("effgrasp-synth", synth, cfg)


if __name__ == "__main__":
    main()
