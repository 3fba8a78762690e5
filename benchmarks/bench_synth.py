"""Benchmark of the synthetic dataset: scenes/min at 300², ms per simulated grasp trial, and the agreement of
the analytic labels with simulated grasp trials.

    .venv/bin/python benchmarks/bench_synth.py [--scenes 60] [--trial-scenes 20] [--per-class 10]

References measured in the same run: a bare pybullet world reset + one 300² TinyRenderer frame per scene (the
floor of what a scene costs), and the goals of issue 5 (300 scenes/min, 30 ms/trial).
Negatives are random grasps centred on the object mask (random angle, opening 50-100 % of the maximum, 2 cm
jaw) that the analytic check rejects; positives are lines of the written ``grasps.txt``.  The same random
candidates, unfiltered, also give the analytic check's precision and recall against the simulator.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pybullet

from effgrasp.synth.generate import generate_scenes
from effgrasp.synth.grasp_files import grasps_from_jacquard_lines
from effgrasp.synth.labels import check_image_grasps
from effgrasp.synth.scene_gripper import SceneGripper
from effgrasp.synth.trials import grasp_trials
from effgrasp.synth.world import Camera, connect, load_scene, render, reset_world, scene_depth

GOAL_SCENES_PER_MIN = 300.0
GOAL_MS_PER_TRIAL = 30.0


def reference_render_ms(frames: int = 20, res: int = 300) -> float:
    """ms for a world reset (plane) + one object + one TinyRenderer frame: the floor of a scene's cost."""
    client, _ = connect("tiny")
    camera = Camera(width=res, height=res)
    start = time.perf_counter()
    for index in range(frames):
        reset_world(client)
        pybullet.loadURDF(f"random_urdfs/{index + 1:03d}/{index + 1:03d}.urdf", [0, 0, 0.03], globalScaling=0.5,
                          physicsClientId=client)
        render(client, camera)
    elapsed = time.perf_counter() - start
    pybullet.disconnect(client)
    return elapsed / frames * 1000.0


def random_candidates(scene_dir: Path, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``count`` random on-mask grasps ``(count, 5)`` image pixels and the analytic verdict on each."""
    import cv2

    scene = load_scene(scene_dir)
    camera, gripper = Camera.from_dict(scene["camera"]), SceneGripper.from_dict(scene["gripper"])
    depth = scene_depth(scene)
    mask = cv2.imread(str(scene_dir / f"0_{scene['id']}_mask.png"), cv2.IMREAD_GRAYSCALE) > 127
    cells = np.argwhere(mask)
    picks = cells[rng.choice(len(cells), size=count)]
    max_px = gripper.max_opening * camera.plane_px_per_m
    grasps = np.column_stack([picks[:, 1], picks[:, 0], rng.uniform(-np.pi / 2, np.pi / 2, len(picks)),
                              rng.uniform(0.5, 1.0, len(picks)) * max_px,
                              np.full(len(picks), 0.02 * camera.plane_px_per_m)])
    return grasps, check_image_grasps(depth, grasps, camera, gripper)


def negatives(scene_dir: Path, count: int, rng: np.random.Generator) -> np.ndarray:
    """Random on-mask grasps that the analytic check rejects, ``(≤count, 5)`` image pixels."""
    grasps, accepted = random_candidates(scene_dir, count * 6, rng)
    return grasps[~accepted][:count]


def run(scenes: int, trial_scenes: int, per_class: int, objects: str = "test") -> dict:
    """Generate ``scenes`` scenes and run trials on the first ``trial_scenes``; the raw figures."""
    floor_ms = reference_render_ms()
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        directories = generate_scenes(out, scenes, res=300, seed=123, objects=objects, progress=False)
        seconds = time.perf_counter() - start
        grasps_per_scene = float(np.mean([len((d / f"0_{d.name}_grasps.txt").read_text().splitlines())
                                          for d in directories]))
        rng = np.random.default_rng(0)
        outcomes: dict[str, list[bool]] = {"positive": [], "negative": []}
        verdicts, simulated, trial_ms = [], [], []
        for directory in directories[:trial_scenes]:
            text = (directory / f"0_{directory.name}_grasps.txt").read_text()
            positive = grasps_from_jacquard_lines(text)
            positive = positive[rng.choice(len(positive), size=min(per_class, len(positive)), replace=False)]
            negative = negatives(directory, per_class, rng)
            grasp_trials(directory, positive[:1])  # load the scene outside the timing
            for name, grasps in (("positive", positive), ("negative", negative)):
                if len(grasps) == 0:
                    continue
                start = time.perf_counter()
                results = [trial.success for trial in grasp_trials(directory, grasps)]
                trial_ms.append((time.perf_counter() - start) * 1000.0 / len(grasps))
                outcomes[name] += results
            candidates, accepted = random_candidates(directory, per_class, rng)
            verdicts += list(accepted)
            simulated += [trial.success for trial in grasp_trials(directory, candidates)]
    pos = np.asarray(outcomes["positive"], dtype=bool)
    neg = np.asarray(outcomes["negative"], dtype=bool)
    return {"floor_ms": floor_ms, "seconds": seconds, "scenes": scenes, "grasps_per_scene": grasps_per_scene,
            "trial_ms": trial_ms, "pos": pos, "neg": neg, "verdicts": np.asarray(verdicts, dtype=bool),
            "simulated": np.asarray(simulated, dtype=bool)}


def measure(scenes: int = 30, trial_scenes: int = 8, per_class: int = 5) -> dict[str, dict]:
    """The run_all figures: scenes/min (goal 300/min, reference: the reset + load + render floor) and ms per
    simulated trial (goal 30 ms; spread over the per-scene batches of trials)."""
    raw = run(scenes, trial_scenes, per_class)
    per_min = raw["scenes"] / raw["seconds"] * 60.0
    floor_per_min = 60_000.0 / raw["floor_ms"]
    trial_ms = raw["trial_ms"]
    agreement = (raw["pos"].sum() + (~raw["neg"]).sum()) / max(len(raw["pos"]) + len(raw["neg"]), 1)
    return {
        "synthetic scenes": {
            "value": per_min, "unit": "scenes/min", "spread": None, "reference_value": floor_per_min,
            "ratio": per_min / floor_per_min, "runs": raw["scenes"], "goal": f">= {GOAL_SCENES_PER_MIN:.0f}/min",
            "met": per_min >= GOAL_SCENES_PER_MIN,
            "note": f"300², {raw['grasps_per_scene']:.0f} grasps/scene; reference = bare pybullet reset + one "
                    "object + one TinyRenderer frame (the floor of a scene's cost), ratio = ours / floor"},
        "simulated grasp trial": {
            "value": float(np.median(trial_ms)), "unit": "ms/trial",
            "spread": float(np.subtract(*np.percentile(trial_ms, [75, 25]))), "reference_value": None,
            "ratio": None, "runs": len(trial_ms), "goal": f"<= {GOAL_MS_PER_TRIAL:.0f} ms",
            "met": float(np.median(trial_ms)) <= GOAL_MS_PER_TRIAL,
            "note": f"{len(raw['pos']) + len(raw['neg'])} trials on {trial_scenes} scenes; analytic labels agree "
                    f"with the simulator in {agreement:.0%} (positives that succeed {raw['pos'].mean():.0%}, "
                    f"negatives that fail {(~raw['neg']).mean():.0%})"},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=60)
    parser.add_argument("--trial-scenes", type=int, default=20)
    parser.add_argument("--per-class", type=int, default=10)
    parser.add_argument("--objects", default="test")
    args = parser.parse_args()

    raw = run(args.scenes, args.trial_scenes, args.per_class, args.objects)
    seconds, floor_ms = raw["seconds"], raw["floor_ms"]
    per_min = args.scenes / seconds * 60.0
    print(f"scenes/min at 300²: {per_min:.0f}  ({seconds / args.scenes * 1000:.0f} ms/scene; goal "
          f"{GOAL_SCENES_PER_MIN:.0f}/min → ratio {per_min / GOAL_SCENES_PER_MIN:.2f}; reference reset+load+"
          f"render floor {floor_ms:.0f} ms/scene → scene/floor {seconds / args.scenes * 1000 / floor_ms:.1f}×)")
    print(f"grasps per scene: {raw['grasps_per_scene']:.0f}")
    ms_per_trial = float(np.median(raw["trial_ms"]))
    pos, neg = raw["pos"], raw["neg"]
    agreement = (pos.sum() + (~neg).sum()) / max(len(pos) + len(neg), 1)
    print(f"ms per simulated trial: {ms_per_trial:.1f}  (goal {GOAL_MS_PER_TRIAL:.0f} ms → ratio "
          f"{ms_per_trial / GOAL_MS_PER_TRIAL:.2f}; {len(pos) + len(neg)} trials)")
    print(f"analytic vs simulated agreement: {agreement * 100:.1f} %  (positives that succeed "
          f"{pos.mean() * 100:.1f} % of {len(pos)}, negatives that fail {(~neg).mean() * 100:.1f} % of {len(neg)})")
    verdict, outcome = raw["verdicts"], raw["simulated"]
    print(f"on {len(verdict)} unfiltered random on-mask candidates: agreement "
          f"{(verdict == outcome).mean() * 100:.1f} %, analytic precision "
          f"{outcome[verdict].mean() * 100 if verdict.any() else float('nan'):.1f} %, recall "
          f"{verdict[outcome].mean() * 100 if outcome.any() else float('nan'):.1f} %, simulated success rate "
          f"{outcome.mean() * 100:.1f} %")


if __name__ == "__main__":
    main()
