"""``effgrasp-synth`` (Hydra, ``conf/synth.yaml``): :func:`effgrasp.synth.generate.ensure_scenes` with the
config's settings: the scenes of :func:`effgrasp.synth.generate.generate_scenes` and the ``manifest.json`` that
``make pretrain``, ``make demo`` and the int8 calibration read to reuse a folder.  A folder that holds another
set is refused in one line unless ``regenerate=true``; a bad setting is a one-line
:class:`effgrasp.errors.ConfigError`."""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from effgrasp.config import CONF_DIR, run_entry_point
from effgrasp.errors import ConfigError
from effgrasp.synth.generate import ensure_scenes, scene_folders
from effgrasp.synth.objects import SHAPES, object_family
from effgrasp.synth.randomize import Randomization
from effgrasp.synth.scene_gripper import SceneGripper


def synth(cfg: DictConfig) -> list[Path]:
    """``effgrasp-synth``'s task: :func:`ensure_scenes` with the settings of ``conf/synth.yaml`` (reused when
    ``out`` holds this very set; ``regenerate=true`` replaces another set there); a bad setting raises
    :class:`effgrasp.errors.ConfigError` (one line from the entry point).  Returns the scene folders."""
    try:
        gripper = SceneGripper.from_dict(OmegaConf.to_container(cfg.gripper)) if cfg.get("gripper") else None
        ranges = Randomization.from_dict(OmegaConf.to_container(cfg.randomization, resolve=True)
                                         if cfg.get("randomization") else None)
        object_family(str(cfg.objects))
    except (TypeError, ValueError) as err:
        raise ConfigError(str(err)) from err
    if str(cfg.shape) not in SHAPES:
        raise ConfigError(f"shape must be one of {SHAPES}, got {cfg.shape!r}")
    randomize = bool(cfg.get("randomize", False))
    spent = ensure_scenes(cfg.out, int(cfg.scenes), regenerate=bool(cfg.get("regenerate", False)), res=int(cfg.res),
                          seed=int(cfg.seed), objects=str(cfg.objects), objects_per_scene=int(cfg.objects_per_scene),
                          shape=str(cfg.shape), renderer=str(cfg.renderer), validate=bool(cfg.validate),
                          n_centres=int(cfg.n_centres), n_angles=int(cfg.n_angles), max_grasps=int(cfg.max_grasps),
                          max_attempts=int(cfg.max_attempts), camera_height=float(cfg.camera_height),
                          view_width=float(cfg.view_width), gripper=gripper, progress=bool(cfg.progress),
                          randomize=randomize, randomization=ranges if randomize else None)
    directories = scene_folders(cfg.out)
    print(f"{'wrote' if spent else 'reused'} {len(directories)} scenes in {cfg.out} ({cfg.out}/manifest.json)")
    return directories


@hydra.main(config_path=CONF_DIR, config_name="synth", version_base="1.3")
def main(cfg: DictConfig) -> None:
    """Console entry ``effgrasp-synth`` (Hydra; the config is ``conf/synth.yaml``): parses and runs
    :func:`synth` through :func:`effgrasp.config.run_entry_point` (bad input: one line, exit status 2)."""
    run_entry_point("effgrasp-synth", synth, cfg)


if __name__ == "__main__":
    main()
