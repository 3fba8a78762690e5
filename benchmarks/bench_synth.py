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

from effgrasp.pybullet_scene import Camera, Gripper, connect, load_scene, render, reset_world, scene_depth
from effgrasp.sim import grasp_trials
from effgrasp.synth import check_image_grasps, generate_scenes, grasps_from_jacquard_lines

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
    camera, gripper = Camera.from_dict(scene["camera"]), Gripper.from_dict(scene["gripper"])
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=60)
    parser.add_argument("--trial-scenes", type=int, default=20)
    parser.add_argument("--per-class", type=int, default=10)
    parser.add_argument("--objects", default="test")
    args = parser.parse_args()

    floor_ms = reference_render_ms()
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        directories = generate_scenes(out, args.scenes, res=300, seed=123, objects=args.objects, progress=False)
        seconds = time.perf_counter() - start
        per_min = args.scenes / seconds * 60.0
        grasps_per_scene = np.mean([len((d / f"0_{d.name}_grasps.txt").read_text().splitlines())
                                    for d in directories])
        print(f"scenes/min at 300²: {per_min:.0f}  ({seconds / args.scenes * 1000:.0f} ms/scene; goal "
              f"{GOAL_SCENES_PER_MIN:.0f}/min → ratio {per_min / GOAL_SCENES_PER_MIN:.2f}; reference reset+load+"
              f"render floor {floor_ms:.0f} ms/scene → scene/floor {seconds / args.scenes * 1000 / floor_ms:.1f}×)")
        print(f"grasps per scene: {grasps_per_scene:.0f}")

        rng = np.random.default_rng(0)
        outcomes: dict[str, list[bool]] = {"positive": [], "negative": []}
        verdicts, simulated = [], []
        trial_seconds, trials = 0.0, 0
        for directory in directories[: args.trial_scenes]:
            text = (directory / f"0_{directory.name}_grasps.txt").read_text()
            positive = grasps_from_jacquard_lines(text)
            positive = positive[rng.choice(len(positive), size=min(args.per_class, len(positive)), replace=False)]
            negative = negatives(directory, args.per_class, rng)
            grasp_trials(directory, positive[:1])  # load the scene outside the timing
            for name, grasps in (("positive", positive), ("negative", negative)):
                start = time.perf_counter()
                results = grasp_trials(directory, grasps)
                trial_seconds += time.perf_counter() - start
                trials += len(grasps)
                outcomes[name] += results
            candidates, accepted = random_candidates(directory, args.per_class, rng)
            verdicts += list(accepted)
            simulated += grasp_trials(directory, candidates)
        ms_per_trial = trial_seconds / max(trials, 1) * 1000.0
        pos = np.asarray(outcomes["positive"], dtype=bool)
        neg = np.asarray(outcomes["negative"], dtype=bool)
        agreement = (pos.sum() + (~neg).sum()) / max(len(pos) + len(neg), 1)
        print(f"ms per simulated trial: {ms_per_trial:.1f}  (goal {GOAL_MS_PER_TRIAL:.0f} ms → ratio "
              f"{ms_per_trial / GOAL_MS_PER_TRIAL:.2f}; {trials} trials)")
        print(f"analytic vs simulated agreement: {agreement * 100:.1f} %  (positives that succeed "
              f"{pos.mean() * 100:.1f} % of {len(pos)}, negatives that fail {(~neg).mean() * 100:.1f} % of {len(neg)})")
        verdict, outcome = np.asarray(verdicts, dtype=bool), np.asarray(simulated, dtype=bool)
        print(f"on {len(verdict)} unfiltered random on-mask candidates: agreement "
              f"{(verdict == outcome).mean() * 100:.1f} %, analytic precision "
              f"{outcome[verdict].mean() * 100 if verdict.any() else float('nan'):.1f} %, recall "
              f"{verdict[outcome].mean() * 100 if outcome.any() else float('nan'):.1f} %, simulated success rate "
              f"{outcome.mean() * 100:.1f} %")


if __name__ == "__main__":
    main()
