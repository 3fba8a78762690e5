"""``make demo``: the whole job on the built-in synthetic scenes, on a CPU, in minutes.

    python -m effgrasp.demo [epochs=20] [scenes_train=400] [output_size=160] ...

1. Generates pybullet scenes (`effgrasp.synth.generate.generate_scenes`) of the training object families and of
   unseen test objects under ``data_dir`` (reused when their ``manifest.json`` records the same set:
   `effgrasp.synth.generate.ensure_scenes`; another set there is refused unless ``regenerate=true``).
2. Trains ``model`` (default ``effgrasp_lite``) with `effgrasp.train.train` on ``data=synthetic``: the
   checkpoint is chosen on val (held-out scenes of the training objects); the test part is the
   unseen-object scenes, evaluated once.
3. Re-evaluates that checkpoint on the test scenes with simulated grasp trials of the grasp the detector
   executes on each (`effgrasp.eval.evaluate` with ``sgt=true``: the command planned from the top-k, the depth
   map and the ``gripper`` group, `effgrasp.gripper`), each trial's outcome and cause in ``predictions.csv``.
4. Writes into its run directory ``metrics.json``, ``results.md`` (the figures with counts and Wilson
   intervals, and whether each met its goal in ``conf/demo.yaml``'s ``goals``) and, for a few test scenes, PNGs
   of the input, the predicted q / angle / width maps and the top grasp; prints where they are.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
import torch
from hydra import compose
from omegaconf import DictConfig, OmegaConf

from effgrasp.config import CONF_DIR, git_commit, load_checkpoint, run_entry_point, write_json

log = logging.getLogger("effgrasp.demo")


def train_overrides(cfg: DictConfig, run_dir: Path) -> list[str]:
    """The train config overrides of the demo run."""
    return [
        "data=synthetic",
        f"data.root={Path(cfg.data_dir) / 'train'}",
        f"data.test_root={Path(cfg.data_dir) / 'test'}",
        f"data.output_size={cfg.output_size}",
        f"data.batch_size={cfg.batch_size}",
        f"model={cfg.model}",
        f"trainer.max_epochs={cfg.epochs}",
        f"++trainer.max_time={cfg.max_time}",
        f"seed={cfg.seed}",
        f"paths.output_dir={run_dir / 'train'}",
        *cfg.train_overrides,
    ]


def gripper_overrides(cfg: DictConfig) -> list[str]:
    """The demo's ``gripper`` node as eval overrides (``gripper.KEY=VALUE``), so that its trials use it."""
    return [f"gripper.{key}={value}" for key, value in OmegaConf.to_container(cfg.gripper, resolve=True).items()]


def save_figures(ckpt: str, data_dir: Path, run_dir: Path, count: int) -> list[Path]:
    """PNGs of input, predicted maps and top grasp for the first ``count`` test scenes."""
    from effgrasp.data.jacquard import JacquardDataset
    from effgrasp.decoding import decode, decode_settings
    from effgrasp.viz import figure_maps

    net, info = load_checkpoint(ckpt)
    data = info["data"]
    module = info["module"]
    dataset = JacquardDataset(root=data_dir / "test", output_size=data["output_size"], modality=data["modality"],
                              representation=hydra.utils.instantiate(info["representation"]))
    paths = []
    for index in range(min(count, len(dataset))):
        item = dataset[index]
        with torch.no_grad():
            maps = net(item["image"][None])
        grasps = decode(maps, k=1, **decode_settings(module))[0]
        figure = figure_maps(item["image"].numpy(), {k: maps[k][0, 0].numpy() for k in maps},
                             {k: item[k][0].numpy() for k in ("q", "cos", "sin", "width")},
                             grasps.numpy(), item["polygons"].numpy(), module["max_width_px"],
                             title=Path(dataset.read(index).path).parent.name)
        path = run_dir / f"test_scene_{index}.png"
        figure.savefig(path, dpi=80)
        paths.append(path)
    return paths


def results_table(metrics: dict, goals: dict[str, float]) -> str:
    """A small Markdown table of the demo's figures: each rate with its count and Wilson 95 % interval, and
    for the figures with a goal (``goals``: ``acc`` and ``sgt``, fractions) whether the run met it."""
    from effgrasp.metrics import rate_with_interval

    test, val, n = metrics["test"], metrics["val"], metrics["n"]
    rows = [
        ("val top-1 (held-out scenes, training objects)", val.get("acc"), n.get("val"), None),
        ("test top-1 (unseen objects)", test.get("acc"), n.get("test"), goals.get("acc")),
        ("test top-5 (unseen objects)", test.get("acc_topk"), n.get("test"), None),
        ("test simulated-trial success of the executed grasp (unseen objects)", test.get("sgt"), n.get("test"),
         goals.get("sgt")),
        ("test top-1 of the executed grasp (rectangle metric)", test.get("sgt_rect"), n.get("test"), None),
    ]
    lines = ["| figure | value | goal |", "| --- | --- | --- |"]
    for name, value, count, goal in rows:
        if value is None:
            shown = "n/a"
        elif count:
            shown = rate_with_interval(round(value * count), int(count))
        else:
            shown = f"{100 * value:.1f} %"
        verdict = "" if goal is None else f"≥ {100 * goal:.0f} %: " + (
            "n/a" if value is None else "met" if value >= goal else "**not met**")
        lines.append(f"| {name} | {shown} | {verdict} |")
    causes = test.get("sgt_causes") or {}
    failed = {cause: count for cause, count in causes.items() if cause != "success"}
    if causes:
        lines += ["", "Failed trials by cause: " + (", ".join(f"{cause} {count}" for cause, count in failed.items())
                                                    or "none") + " (effgrasp/synth/trials.py)."]
    lines += ["", f"Scenes: {n.get('train')} train, {n.get('val')} val, {n.get('test')} test (unseen objects). "
              f"Parameters: {metrics['params']:,}. Wall time: {metrics['seconds']:.0f} s."]
    return "\n".join(lines) + "\n"


def demo(cfg: DictConfig) -> dict:
    """Run the quickstart; returns the ``metrics.json`` payload."""
    from effgrasp.eval import evaluate
    from effgrasp.train import train

    started = time.time()
    run_dir = Path(cfg.paths.output_dir)
    data_dir = Path(cfg.data_dir)
    from effgrasp.synth.generate import ensure_scenes

    regenerate = bool(cfg.get("regenerate", False))
    ensure_scenes(data_dir / "train", cfg.scenes_train, regenerate, res=cfg.res, seed=cfg.seed, objects="train")
    ensure_scenes(data_dir / "test", cfg.scenes_test, regenerate, res=cfg.res, seed=cfg.seed + 1, objects="test")

    trained = train(compose(config_name="train", overrides=train_overrides(cfg, run_dir)))
    ckpt = trained["checkpoint"] or str(run_dir / "train" / "checkpoints" / "last.ckpt")
    eval_cfg = compose(config_name="eval", overrides=[
        f"ckpt_path={ckpt}", "data=synthetic", f"data.root={data_dir / 'train'}",
        f"data.test_root={data_dir / 'test'}", "split=test", "sgt=true", f"paths.output_dir={run_dir / 'eval'}",
        *gripper_overrides(cfg)])
    evaluated = evaluate(eval_cfg)
    figures = save_figures(ckpt, data_dir, run_dir, int(cfg.figures))

    metrics = {
        "val": trained["val"],
        "test": {**trained["test"], **{key: evaluated["test"].get(key) for key in ("sgt", "sgt_causes", "sgt_rect")}},
        "n": trained["n"],
        "params": trained["params"],
        "checkpoint": ckpt,
        "overrides": train_overrides(cfg, run_dir),
        "commit": git_commit(),
        "seconds": round(time.time() - started, 1),
    }
    write_json(run_dir / "metrics.json", metrics)
    goals = {key: float(value) for key, value in cfg.goals.items()}
    (run_dir / "results.md").write_text("# effgrasp demo\n\n" + results_table(metrics, goals))
    print(f"\nDemo finished in {metrics['seconds']:.0f} s. Results in {run_dir}:")
    for name in ["metrics.json", "results.md", *(p.name for p in figures)]:
        print(f"  {run_dir / name}")
    print()
    print((run_dir / "results.md").read_text())
    return metrics


@hydra.main(config_path=CONF_DIR, config_name="demo", version_base="1.3")
def main(cfg: DictConfig) -> None:
    OmegaConf.resolve(cfg)
    run_entry_point("effgrasp-demo", demo, cfg)


if __name__ == "__main__":
    main()
