"""A simulated trial says why it failed (effgrasp.synth.trials.TrialOutcome): one hand-built scene for each
cause, the planned command that turns a literal failure into a lift, and the per-image trial columns."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pybullet
import pytest

from effgrasp.gripper import Gripper
from effgrasp.synth.generate import write_scene
from effgrasp.synth.scene_gripper import SceneGripper
from effgrasp.synth.trials import CAUSES, TrialOutcome, grasp_trial, planned_trial
from effgrasp.synth.world import Camera, connect, load_scene, scene_depth


def _scene(root: Path, name: str, record: dict) -> tuple[Path, Camera]:
    client, _ = connect()
    try:
        directory = write_scene(client, root, name, [record], Camera(), SceneGripper(), np.random.default_rng(0))
    finally:
        pybullet.disconnect(client)
    assert directory is not None
    return directory, Camera.from_dict(load_scene(directory)["camera"])


def _box(half: tuple[float, float, float], mass: float = 0.1) -> dict:
    return dict(kind="box", object_id=-1, half_extents=list(half), mass=mass, position=[0.0, 0.0, half[2] + 1e-4],
                orientation=[0.0, 0.0, 0.0, 1.0], rgba=[0.2, 0.6, 0.2, 1.0])


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Camera]]:
    root = tmp_path_factory.mktemp("causes")
    lying = dict(kind="cylinder", object_id=-1, radius=0.012, length=0.06, mass=0.05, position=[0.0, 0.0, 0.0121],
                 orientation=list(pybullet.getQuaternionFromEuler([math.pi / 2, 0.0, 0.0])), rgba=[0.8, 0.2, 0.2, 1])
    return {"box": _scene(root, "box", _box((0.05, 0.015, 0.02))),  # 10 x 3 x 4 cm, long side along x
            "heavy": _scene(root, "heavy", _box((0.05, 0.015, 0.02), mass=10.0)),
            "cylinder": _scene(root, "cylinder", lying)}


def _scale(camera: Camera, height: float) -> float:
    """Image pixels per metre at ``height`` above the ground (the camera looks straight down)."""
    return camera.fx / (camera.eye[2] - height)


def test_each_cause_has_its_scene(scenes: dict[str, tuple[Path, Camera]]) -> None:
    box, camera = scenes["box"]
    s = _scale(camera, 0.04)
    found = {
        # across the 3 cm side with 5 cm: lifted
        "success": grasp_trial(box, (camera.cx, camera.cy, math.pi / 2, 0.05 * s, 0.02 * s)),
        # 5 cm along the 10 cm side: the fingers land on the box
        "approach_blocked": grasp_trial(box, (camera.cx, camera.cy, 0.0, 0.05 * s, 0.02 * s)),
        # 12 cm beside the box: the fingers close on air
        "closed_on_nothing": grasp_trial(box, (camera.cx + 0.12 * s, camera.cy, math.pi / 2, 0.05 * s, 0.02 * s)),
        # a 10 kg box: held at closing (2 x 40 N x friction 1 < 98 N), not held in the lift
        "lost_in_lift": grasp_trial(scenes["heavy"][0], (camera.cx, camera.cy, math.pi / 2, 0.05 * s, 0.02 * s)),
        "off_image": grasp_trial(box, (-40.0, camera.cy, 0.0, 0.05 * s, 0.02 * s)),
    }
    cylinder, _ = scenes["cylinder"]
    s24 = _scale(camera, 0.024)
    # a finger comes down on the flank of a light lying cylinder (2.4 cm across), 8 mm off its axis: it rolls
    found["object_shoved"] = grasp_trial(cylinder, (camera.cx + 0.008 * s24, camera.cy, 0.0, 0.024 * s24, 0.02 * s24))
    holed = load_scene(box)
    depth = holed["depth"] = np.array(scene_depth(holed))  # a scene dict may carry the depth the trial reads
    depth[int(camera.cy) - 6:int(camera.cy) + 7, int(camera.cx) - 6:int(camera.cx) + 7] = np.nan
    found["no_depth"] = grasp_trial(holed, (camera.cx, camera.cy, math.pi / 2, 0.05 * s, 0.02 * s))
    assert set(found) == set(CAUSES)
    for cause, outcome in found.items():
        assert outcome.cause == cause, (cause, outcome)
        assert outcome.success == (cause == "success")
    assert found["approach_blocked"].detail.startswith(("left finger on object 0", "right finger on object 0"))
    assert "mm above the target" in found["approach_blocked"].detail
    assert found["object_shoved"].detail.startswith("object 0 moved")
    assert found["success"].opening_m == pytest.approx(0.05, rel=0.01)
    assert found["success"].insertion_m == pytest.approx(SceneGripper().finger_depth)
    assert found["off_image"].opening_m is None and found["no_depth"].opening_m is None


def test_an_outcome_cannot_contradict_itself() -> None:
    with pytest.raises(ValueError, match="does not match"):
        TrialOutcome(True, "lost_in_lift")
    with pytest.raises(ValueError, match="trial cause 'dropped'"):
        TrialOutcome(False, "dropped")


def test_the_planned_command_lifts_what_the_literal_rectangle_cannot(scenes: dict[str, tuple[Path, Camera]]) -> None:
    """A rectangle 4 mm off the box's middle and as narrow as the box (3 cm): executed literally, a finger lands
    on the box; planned, the fingers are recentred and opened to 3 x 1.5 + 0.5 cm, and the box is lifted."""
    box, camera = scenes["box"]
    s = _scale(camera, 0.04)
    grasp = (camera.cx, camera.cy - 0.004 * s, math.pi / 2, 0.03 * s, 0.02 * s)
    assert grasp_trial(box, grasp).cause == "approach_blocked"
    planned = grasp_trial(box, grasp, Gripper())
    assert planned.success, planned
    assert planned.opening_m == pytest.approx(0.05, abs=0.0015)  # max(3 x 1.5 + 0.5, 3 + 2 x 0.5) cm


def test_planned_trial_with_reorder_executes_the_first_reachable_candidate(scenes: dict[str, tuple[Path, Camera]]) -> None:
    box, camera = scenes["box"]
    s = _scale(camera, 0.04)
    along = (camera.cx, camera.cy, 0.0, 0.08 * s, 0.02 * s, 0.9)  # along the 10 cm side: no opening clears it
    across = (camera.cx + 0.01 * s, camera.cy, math.pi / 2, 0.03 * s, 0.02 * s, 0.6)
    padding = (0.0,) * 6
    outcome = planned_trial(box, np.array([along, across, padding]), Gripper(reorder=True))
    assert outcome.success and outcome.rank == 1
    assert planned_trial(box, np.array([along, across, padding]), Gripper()).rank == 0  # the default: the top-1
    assert planned_trial(box, np.array([padding, padding]), Gripper()).cause == "no_grasp"
