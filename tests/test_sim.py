"""Simulated grasp trials (effgrasp.synth.trials) discriminate good grasps from bad ones on known geometry; the
demo's results table reports them against its goals."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pybullet
import pytest

from effgrasp.synth.generate import generate_scenes, write_scene
from effgrasp.synth.grasp_files import grasps_from_jacquard_lines
from effgrasp.synth.scene_gripper import SceneGripper
from effgrasp.synth.trials import grasp_trial, grasp_trials
from effgrasp.synth.world import Camera, connect, load_scene

HALF = (0.075, 0.015, 0.02)  # a 15 cm × 3 cm × 4 cm box: too long to span, easy to grasp across


def _box_scene(root: Path, name: str, yaw: float, position: tuple[float, float]) -> Path:
    client, _ = connect()
    record = dict(kind="box", object_id=-1, half_extents=list(HALF), mass=0.1,
                  position=[position[0], position[1], HALF[2] + 1e-4],
                  orientation=list(pybullet.getQuaternionFromEuler([0.0, 0.0, yaw])), rgba=[0.2, 0.6, 0.2, 1.0])
    try:
        directory = write_scene(client, root, name, [record], Camera(), SceneGripper(), np.random.default_rng(0))
    finally:
        pybullet.disconnect(client)
    assert directory is not None
    return directory


def _pixel(camera: Camera, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Image pixel (u, v) of world point (x, y, z) and the image pixels per metre at that height."""
    scale = camera.fx / (camera.eye[2] - z)
    return camera.cx + (x - camera.eye[0]) * scale, camera.cy - (y - camera.eye[1]) * scale, scale


@pytest.fixture(scope="module")
def box(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Camera]:
    directory = _box_scene(tmp_path_factory.mktemp("sim"), "box", 0.0, (0.02, -0.03))
    return directory, Camera.from_dict(load_scene(directory)["camera"])


def test_good_grasp_across_box_succeeds(box: tuple[Path, Camera]) -> None:
    directory, camera = box
    u, v, scale = _pixel(camera, 0.02, -0.03, 2 * HALF[2])
    # long axis along world x = image x, so across is the image vertical: effgrasp angle π/2 (toward image up)
    assert grasp_trial(directory, (u, v, math.pi / 2, 0.05 * scale, 0.02 * scale)).success
    assert grasp_trial(directory, (u, v, -math.pi / 2, 0.05 * scale)).success  # same grasp modulo π, no jaw given


def test_grasp_in_empty_space_fails(box: tuple[Path, Camera]) -> None:
    directory, camera = box
    u, v, scale = _pixel(camera, -0.12, 0.10, 0.0)
    assert grasp_trial(directory, (u, v, math.pi / 2, 0.05 * scale, 0.02 * scale)).cause == "closed_on_nothing"


def test_grasp_along_too_long_box_fails(box: tuple[Path, Camera]) -> None:
    directory, camera = box
    u, v, scale = _pixel(camera, 0.02, -0.03, 2 * HALF[2])
    assert grasp_trial(directory, (u, v, 0.0, 0.085 * scale, 0.02 * scale)).cause == "approach_blocked"


def test_grasp_trials_batch_equals_single_and_repeats(box: tuple[Path, Camera]) -> None:
    directory, camera = box
    u, v, scale = _pixel(camera, 0.02, -0.03, 2 * HALF[2])
    grasps = np.array([[u, v, math.pi / 2, 0.05 * scale, 0.02 * scale],
                       [u + 90, v, math.pi / 2, 0.05 * scale, 0.02 * scale],
                       [u, v, 0.0, 0.085 * scale, 0.02 * scale]])
    expected = ["success", "closed_on_nothing", "approach_blocked"]
    assert [t.cause for t in grasp_trials(directory, grasps)] == expected
    assert [t.cause for t in grasp_trials(load_scene(directory / "scene.json"), grasps)] == expected
    assert [grasp_trial(directory, g).cause for g in grasps] == expected
    # a trial is a function of its scene and grasp: the same grasps again, in the opposite order
    assert [grasp_trial(directory, g) for g in grasps[::-1]][::-1] == grasp_trials(directory, grasps)


def test_rotated_box_follows_angle_convention(tmp_path: Path) -> None:
    """A box turned by yaw ψ (counter-clockwise seen from above = toward image up) is grasped across at
    angle ψ + π/2 and not at ψ."""
    yaw = 0.6
    directory = _box_scene(tmp_path, "turned", yaw, (-0.01, 0.02))
    camera = Camera.from_dict(load_scene(directory)["camera"])
    u, v, scale = _pixel(camera, -0.01, 0.02, 2 * HALF[2])
    assert grasp_trial(directory, (u, v, yaw + math.pi / 2 - math.pi, 0.05 * scale, 0.02 * scale)).success
    assert not grasp_trial(directory, (u, v, yaw, 0.085 * scale, 0.02 * scale)).success
    # the mirrored angle (the opposite sign convention) puts the fingers on the box
    assert not grasp_trial(directory, (u, v, -yaw + math.pi / 2 - math.pi, 0.05 * scale, 0.02 * scale)).success


def test_labelled_positives_mostly_succeed(tmp_path: Path) -> None:
    """The analytic labels of random objects agree with the simulator on most sampled positives."""
    directories = generate_scenes(tmp_path, 3, seed=21, objects="test", progress=False)
    rng = np.random.default_rng(0)
    outcomes = []
    for directory in directories:
        grasps = grasps_from_jacquard_lines((directory / f"0_{directory.name}_grasps.txt").read_text())
        outcomes += [t.success for t in grasp_trials(directory, grasps[rng.choice(len(grasps), size=8, replace=False)])]
    assert np.mean(outcomes) >= 0.8


def test_demo_results_table_says_whether_each_goal_was_met_with_counts_and_intervals() -> None:
    """``make demo``'s results.md: every rate with its count and Wilson interval, and each goal of
    ``conf/demo.yaml`` marked met or not met (the demo printed an 80 % goal a host's 74 % missed, unremarked)."""
    from compose import compose_config

    from effgrasp.demo import results_table

    goals = {key: float(value) for key, value in compose_config("demo", []).goals.items()}
    assert set(goals) == {"acc", "sgt"} and all(0.0 < value < 1.0 for value in goals.values())
    metrics = {"val": {"acc": 0.95}, "test": {"acc": 0.99, "acc_topk": 0.99, "sgt": 0.70, "sgt_rect": 0.97,
                                               "sgt_causes": {"success": 70, "approach_blocked": 25, "lost_in_lift": 5}},
               "n": {"train": 340, "val": 60, "test": 100}, "params": 296990, "seconds": 7332.0}
    table = results_table(metrics, {"acc": 0.85, "sgt": 0.80})
    assert "| test top-1 (unseen objects) | 99.0 % (99/100; 95 % CI 94.6-99.8) | ≥ 85 %: met |" in table
    assert ("| test simulated-trial success of the executed grasp (unseen objects) | 70.0 % (70/100; 95 % CI 60.4-78.1) "
            "| ≥ 80 %: **not met** |") in table
    assert "| test top-1 of the executed grasp (rectangle metric) | 97.0 % (97/100;" in table
    assert "Failed trials by cause: approach_blocked 25, lost_in_lift 5 (" in table
    assert "95.0 % (57/60;" in table
    assert "≥ 65 %: met" in results_table(metrics, {"acc": 0.85, "sgt": 0.65})
