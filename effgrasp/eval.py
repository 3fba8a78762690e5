"""``effgrasp-eval``: evaluate a checkpoint on one split and write ``metrics.json``.

    effgrasp-eval ckpt_path=FILE data=cornell data.root=PATH split=test|val|all [sgt=true]

For ``split=test`` or ``val`` the split settings (split kind, folds, fold, val fraction, seed),
the modality, the output size and the representation come from the checkpoint, so the parts are
exactly the ones the training run used; ``data.root`` and the loader settings come from the
command line. ``split=all`` evaluates every sample under ``data.root`` (a dataset the model never
saw). ``sgt=true`` adds simulated grasp trials of each image's top-1 grasp (scenes made by
``effgrasp-synth``, which carry a ``scene.json``).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf, open_dict

from effgrasp.checks import check_crop_size, check_train_config
from effgrasp.config import (
    CONF_DIR,
    git_commit,
    load_checkpoint,
    run_entry_point,
    task_overrides,
    write_json,
)
from effgrasp.models.blocks import count_parameters
from effgrasp.module import GraspModule
from effgrasp.runs import instantiate_group, stage_figures

log = logging.getLogger("effgrasp.eval")

EVAL_PARTS = ("test", "val", "all")  # which part of the data `evaluate` scores (``split=``)
# Data settings that define which samples fall in which part, or what the net sees.
SPLIT_KEYS = ("split", "n_folds", "fold", "val_fraction", "seed")
INPUT_KEYS = ("modality", "output_size", "depth_norm")


def data_config_for(cfg_data: DictConfig, saved: dict[str, Any], split: str) -> DictConfig:
    """The data config of an evaluation: the command line's, with the checkpoint's input settings
    (and, for ``test``/``val``, its split settings) written over it."""
    data = OmegaConf.create(OmegaConf.to_container(cfg_data, resolve=True))
    with open_dict(data):
        for key in INPUT_KEYS:
            if key in saved:
                data[key] = saved[key]
        if split == "all":
            data.split = "all"
        else:
            for key in SPLIT_KEYS:
                if key in saved:
                    data[key] = saved[key]
        data.augment = False
    return data


def simulated_trials(dataset, output_size: int, predictions: list[dict]) -> float:
    """SGT success rate of the top-1 grasps of ``part`` (fraction in [0, 1]).

    ``dataset`` is the reader the predictions' indices refer to. Each prediction is mapped from output pixels to the scene's own pixels (scale = scene image
    width / output size) and tried in simulation with `effgrasp.synth.trials.grasp_trial`.
    """
    from effgrasp.synth.trials import grasp_trial

    size = output_size
    outcomes = []
    for batch in predictions:
        for index, grasps in zip(batch["index"].tolist(), batch["grasps"], strict=True):
            sample = dataset.read(index)
            scene_dir = Path(sample.path).parent
            if not (scene_dir / "scene.json").is_file():
                raise FileNotFoundError(f"sgt=true needs synthetic scenes: {scene_dir / 'scene.json'} is missing")
            top = grasps[0]
            if float(top[5]) <= 0:
                outcomes.append(False)
                continue
            scale = sample.rgb.shape[1] / size if sample.rgb is not None else sample.depth.shape[1] / size
            grasp = (float(top[0]) * scale, float(top[1]) * scale, float(top[2]),
                     float(top[3]) * scale, float(top[4]) * scale)
            outcomes.append(bool(grasp_trial(scene_dir, grasp)))
    return sum(outcomes) / max(len(outcomes), 1)


def evaluate(cfg: DictConfig) -> dict[str, Any]:
    """Evaluate ``cfg.ckpt_path`` on ``cfg.split``; write and return the ``metrics.json`` payload."""
    started = time.time()
    check_train_config(cfg)
    split = cfg.split
    if split not in EVAL_PARTS:
        raise ValueError(f"split={split!r}: expected one of {', '.join(EVAL_PARTS)}")
    output_dir = Path(cfg.paths.output_dir)
    net, info = load_checkpoint(cfg.ckpt_path)

    representation = instantiate(info["representation"])
    data_cfg = data_config_for(cfg.data, info.get("data", {}), split)
    datamodule = instantiate(data_cfg, representation=representation)
    check_crop_size(datamodule)
    module = GraspModule(net=net, **info.get("module", {}))
    module.run_info = info
    trainer = instantiate(cfg.trainer, logger=instantiate_group(cfg.get("logger")) or False,
                          enable_checkpointing=False)

    datamodule.setup("test")
    loader = datamodule.loader(split)
    figures = stage_figures(trainer.test(module, dataloaders=loader, verbose=False), "test")
    if cfg.get("sgt", False):
        predictions = trainer.predict(module, dataloaders=loader)
        figures["sgt"] = simulated_trials(loader.dataset, datamodule.output_size, predictions)

    metrics = {
        split: figures,
        "n": {split: datamodule.split_sizes()[split]},
        "params": count_parameters(net),
        "checkpoint": str(cfg.ckpt_path),
        "overrides": task_overrides(),
        "commit": git_commit(),
        "seconds": round(time.time() - started, 2),
    }
    write_json(output_dir / "metrics.json", metrics)
    log.info("%s: %s (metrics in %s)", split, figures, output_dir / "metrics.json")
    return metrics


@hydra.main(config_path=CONF_DIR, config_name="eval", version_base="1.3")
def main(cfg: DictConfig) -> None:
    torch.set_grad_enabled(False)
    run_entry_point("effgrasp-eval", evaluate, cfg, keep_sweeping=True)


if __name__ == "__main__":
    main()
