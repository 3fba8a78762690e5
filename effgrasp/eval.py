"""``effgrasp-eval``: evaluate a checkpoint on one split and write ``metrics.json`` and ``predictions.csv``.

    effgrasp-eval ckpt_path=FILE data=cornell data.root=PATH split=test|val|all [sgt=true [gripper=NAME]] [gallery=N]

For ``split=test`` or ``val`` the split settings (split kind, folds, fold, val fraction, seed),
the modality, the output size and the representation come from the checkpoint, so the parts are
exactly the ones the training run used; ``data.root`` and the loader settings come from the
command line. ``split=all`` evaluates every sample under ``data.root`` (a dataset the model never
saw). ``sgt=true`` adds simulated grasp trials (scenes made by ``effgrasp-synth``, which carry a
``scene.json``) of the grasp the detector executes on each image: the command planned from the decoded top-k,
the scene's depth and the ``gripper`` config group (`effgrasp.gripper`; the same the detector and
``effgrasp-predict`` use), its outcome and first cause of failure per image in ``predictions.csv``.

Beside ``metrics.json`` the run folder gets ``predictions.csv`` (one row per image: its file, the top-1 grasp
in source pixels, the metric's decision and the overlap with the nearest ground truth) and
``predictions_topk.csv`` (`effgrasp.predictions`); ``gallery=N`` adds ``gallery.png``, the N wrong top-1
grasps of highest score (`effgrasp.viz.figure_gallery`). ``effgrasp-compare`` pairs two runs' predictions.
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
from effgrasp.errors import ConfigError, DatasetError
from effgrasp.gripper import Gripper
from effgrasp.models.blocks import count_parameters
from effgrasp.module import GraspModule
from effgrasp.predictions import TRIAL_COLUMNS, write_predictions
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


def simulated_trials(predictions: dict[str, Any], gripper: Gripper, depth: str = "perfect") -> dict[str, Any]:
    """Simulated grasp trials of the grasp the detector executes on each image of an evaluation.

    ``predictions``: `effgrasp.predictions.join_columns` columns (``path``, ``topk`` ``(B, k, 6)`` in the source
    image's pixels, i.e. the scene's own, and ``topk_correct_each`` ``(B, k)``). For each image the command is
    planned from the scene's ``depth`` file (``perfect`` or ``stereo``: the one the network read) with
    ``gripper`` over the decoded top-k (`effgrasp.gripper.plan_grasps`), and the chosen grasp is tried in its
    scene (the folder of ``path``, which must hold the ``scene.json`` of ``effgrasp-synth``) with
    `effgrasp.synth.trials.planned_trial`; an image without a grasp counts as a failure (`NO_GRASP`).

    Returns ``{"sgt": success rate in [0, 1], "sgt_causes": {cause: images}, "sgt_rect": the rectangle metric's
    rate on the executed grasps, "columns": the `effgrasp.predictions.TRIAL_COLUMNS` per image}``.
    """
    from effgrasp.synth.trials import NO_GRASP, planned_trial, planning_depth

    paths, topk, correct = predictions.get("path", []), predictions.get("topk"), predictions.get("topk_correct_each")
    columns: dict[str, list] = {name: [] for name in TRIAL_COLUMNS}
    causes: dict[str, int] = {}
    for i, path in enumerate(paths):
        scene_dir = Path(path).parent
        if not (scene_dir / "scene.json").is_file():
            raise FileNotFoundError(f"sgt=true needs synthetic scenes: {scene_dir / 'scene.json'} is missing")
        outcome = planned_trial(scene_dir, topk[i], gripper, planning_depth(scene_dir, depth))
        ran = outcome.opening_m is not None
        rect = bool(correct[i, outcome.rank]) if outcome.cause != NO_GRASP else False
        for name, value in zip(TRIAL_COLUMNS, (int(outcome.success), outcome.cause,
                                               outcome.rank + 1 if outcome.cause != NO_GRASP else 0, int(rect),
                                               outcome.opening_m if ran else None,
                                               outcome.insertion_m if ran else None), strict=True):
            columns[name].append(value)
        causes[outcome.cause] = causes.get(outcome.cause, 0) + 1
    n = max(len(paths), 1)
    return {"sgt": sum(columns["trial_success"]) / n, "sgt_causes": dict(sorted(causes.items())),
            "sgt_rect": sum(columns["trial_rect_correct"]) / n, "columns": columns}


def trial_depth(data_cfg: DictConfig) -> str:
    """Which depth file of the scenes the trials' commands are planned on: the one the dataset reads
    (``data.dataset.depth`` of the Jacquard reader, ``perfect`` or ``stereo``; ``perfect`` by default)."""
    return str(OmegaConf.select(data_cfg, "dataset.depth", default="perfect") or "perfect")


def gallery_size(value: Any) -> int:
    """The ``gallery=N`` setting as a count of images (``ConfigError`` unless a whole number >= 0)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ConfigError(f"gallery={value!r}: expected a whole number of images >= 0 (0: no gallery.png)")
    return value


def write_gallery(path: Path, entries: list[dict[str, Any]]) -> Path | None:
    """``gallery.png`` of the wrong top-1 grasps kept by the test stage (`GraspModule.test_gallery`);
    None (nothing written) when every top-1 was right."""
    from effgrasp.viz import figure_gallery

    if not entries:
        log.info("gallery: no wrong top-1 grasp, no %s written", path.name)
        return None
    figure_gallery(entries).savefig(path, dpi=80)
    return path


def evaluate(cfg: DictConfig) -> dict[str, Any]:
    """Evaluate ``cfg.ckpt_path`` on ``cfg.split``; write and return the ``metrics.json`` payload."""
    started = time.time()
    check_train_config(cfg)
    split = cfg.split
    if split not in EVAL_PARTS:
        raise ValueError(f"split={split!r}: expected one of {', '.join(EVAL_PARTS)}")
    gallery = gallery_size(cfg.get("gallery", 0))
    gripper = Gripper.from_dict(cfg.get("gripper"))  # a gripper that cannot work: one line, before any work
    output_dir = Path(cfg.paths.output_dir)
    net, info = load_checkpoint(cfg.ckpt_path)

    representation = instantiate(info["representation"])
    data_cfg = data_config_for(cfg.data, info.get("data", {}), split)
    datamodule = instantiate(data_cfg, representation=representation)
    check_crop_size(datamodule)
    module = GraspModule(net=net, **info.get("module", {}))
    module.run_info = info
    module.gallery_size = gallery
    trainer = instantiate(cfg.trainer, logger=instantiate_group(cfg.get("logger")) or False,
                          enable_checkpointing=False)

    datamodule.setup("test")
    loader = datamodule.loader(split)
    figures = stage_figures(trainer.test(module, dataloaders=loader, verbose=False), "test")
    predictions = module.test_predictions  # every process's rows (gathered by the module)
    if cfg.get("sgt", False):
        if not predictions:
            raise DatasetError("sgt=true: the dataset's items carry no path and matrix (see effgrasp.data.datamodule."
                               "collate_grasps), so their top-1 grasps cannot be mapped to the scenes' pixels")
        trials = simulated_trials(predictions, gripper, trial_depth(data_cfg))
        predictions.update(trials.pop("columns"))
        figures.update(trials)

    metrics = {
        split: figures,
        "n": {split: datamodule.split_sizes()[split]},
        "params": count_parameters(net),
        "checkpoint": str(cfg.ckpt_path),
        "overrides": task_overrides(),
        "commit": git_commit(),
        "seconds": round(time.time() - started, 2),
    }
    if trainer.is_global_zero:
        write_json(output_dir / "metrics.json", metrics)
        written = write_predictions(output_dir, predictions)
        if module.gallery_size > 0:
            write_gallery(output_dir / "gallery.png", module.test_gallery)
        log.info("%s: %s (metrics in %s, %d prediction rows)", split, figures, output_dir / "metrics.json",
                 len(predictions.get("index", [])) if written else 0)
    return metrics


def evaluate_all(checkpoint: Path, overrides: list[str], out: Path, precision: str = "32-true") -> dict[str, Any]:
    """Top-1 / top-k of ``checkpoint`` on every sample of one dataset (``effgrasp-eval split=all <overrides>``,
    written under ``out``): ``{"n", "correct", "acc", "ci95", "correct_topk", "acc_topk"}``, Wilson intervals.

    ``precision``: the Lightning precision of the evaluation (fp32 by default, so that a figure does not depend
    on whether the host has bf16 units: bf16 autocast moved 2 of 23 Jacquard images on one checkpoint)."""
    from hydra import compose, initialize_config_dir

    from effgrasp.metrics import wilson_interval

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="eval", overrides=[f"ckpt_path={checkpoint}", "split=all", *overrides,
                                                     f"paths.output_dir={out}", "trainer.enable_progress_bar=false",
                                                     f"trainer.precision={precision}"])
    metrics = evaluate(cfg)
    n = int(metrics["n"]["all"])
    correct = int(round(metrics["all"]["acc"] * n))
    correct_topk = int(round(metrics["all"]["acc_topk"] * n))
    return {"n": n, "correct": correct, "acc": correct / n, "ci95": wilson_interval(correct, n),
            "correct_topk": correct_topk, "acc_topk": correct_topk / n}


@hydra.main(config_path=CONF_DIR, config_name="eval", version_base="1.3")
def main(cfg: DictConfig) -> None:
    torch.set_grad_enabled(False)
    run_entry_point("effgrasp-eval", evaluate, cfg, keep_sweeping=True)


if __name__ == "__main__":
    main()
