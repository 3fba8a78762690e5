"""Simulated grasp trials (SGT) on saved synthetic scenes: a gripper command executed in pybullet, and what
became of it.

A trial rebuilds the scene written by :mod:`effgrasp.synth` from its ``scene.json`` (objects at their settled
poses) in a fresh world, so that its outcome depends on the scene and the command alone (a world reused between
trials carries the solver's contact state from one trial into the next: 2 of 100 outcomes changed with the
trial run before them). It runs a two-finger parallel-jaw gripper made of boxes (`effgrasp.gripper.Gripper`'s
``max_opening``, ``finger_width``, ``finger_thickness``, ``finger_length``; the scene's ``close_force``):

1. the command (`effgrasp.gripper.GripperCommand`) gives the fingers' midpoint pixel, the opening direction, the
   pre-grasp opening and the fingertips' depth; the midpoint's surface point (the saved camera, the command's
   ``depth_m``: :func:`effgrasp.synth.world.pixel_to_world`) is where the gripper comes down, with yaw the image
   angle (image up = world +y), its fingertips ``tip_depth_m - depth_m`` below that surface, never lower than
   ``min_height`` above the table there;
2. the open gripper starts with its fingertips 1 cm above the highest point in the scene and descends
   (position control, 0.5 m/s; palm force limit 30 N);
3. the fingers close with force ``close_force`` each (position control toward 0, 0.4 m/s);
4. the gripper lifts 10 cm at 0.5 m/s (10 solver iterations a 1/240 s step).

`TrialOutcome` says how it went: ``success`` (an object rose by more than 5 cm and touches both fingers), or the
first thing that went wrong (`CAUSES`): ``off_image`` / ``no_depth`` (the centre outside the image, or without
depth: nothing is run), ``approach_blocked`` (a finger or the palm landed on something and stayed more than
5 mm above its target), ``object_shoved`` (an object moved more than 5 mm on the way down), ``closed_on_nothing``
(after closing no object touches both fingers), ``lost_in_lift`` (held at closing, not held 5 cm up).

Two ways to turn an image grasp into a command: `literal_command` executes the rectangle as it is (opening =
its length at the centre's depth, finger width = its jaw, fingertips ``finger_depth`` below the centre's
surface: what the trials did before commands existed, and how labels are validated), `effgrasp.gripper` plans
one from the depth map (`grasp_trial` with a gripper; `planned_trial` for a frame's top-k).

Randomised scenes (``scene.json`` with ``table`` and a tilted or decentred camera): the centre is back-projected
with the full camera pose; the gripper still descends along world z with the image angle as yaw, and metres
follow from ``depth / fx``, right to within the tilt (≤ 5° camera + 2° table by default: under 1 % in length, a
few degrees in yaw).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pybullet

from effgrasp.gripper import Gripper, GripperCommand, plan_command, plan_grasps
from effgrasp.synth.scene_gripper import SceneGripper
from effgrasp.synth.sensors import range_factor
from effgrasp.synth.world import (
    Camera,
    Table,
    build_scene,
    connect,
    load_scene,
    pixel_to_world,
    scene_depth,
)

CAUSES = ("success", "off_image", "no_depth", "approach_blocked", "object_shoved", "closed_on_nothing",
          "lost_in_lift")
NO_GRASP = "no_grasp"  # an image whose decoder found no peak (the eval's rows with score 0): no trial
LIFT_M = 0.10
SUCCESS_RISE_M = 0.05
DESCENT_SPEED = 0.5
LIFT_SPEED = 0.5
CLOSE_SPEED = 0.4
SOLVER_ITERATIONS = 10
PALM_FORCE = 30.0
APPROACH_TOLERANCE_M = 0.005
LITERAL_JAW_M = (0.004, 0.06)  # the finger widths a literal command's jaw is clamped to
DEFAULT_JAW_M = 0.02  # a literal grasp given without a jaw
TIMESTEP_S = 1.0 / 240.0
LINKS = ("palm", "left finger", "right finger")

_state: dict[str, Any] = {"client": None, "key": None}


@dataclass(frozen=True)
class TrialOutcome:
    """One trial: whether it lifted an object, else the first cause of failure, and the command's numbers.

    Attributes:
        success: an object rose by more than 5 cm and touches both fingers.
        cause: ``"success"`` or the first failure (`CAUSES`; `NO_GRASP` for an image without a grasp).
        opening_m: the pre-grasp opening commanded, metres (None when nothing was run).
        depth_m: the surface depth at the commanded centre (camera z), metres.
        insertion_m: how far below that surface the fingertips were sent, metres (after the table clamp).
        rank: which of the decoder's grasps was executed (0: its top-1).
        detail: what the cause was about, in words (``"left finger on object 0, 12 mm high"``).
    """

    success: bool
    cause: str
    opening_m: float | None = None
    depth_m: float | None = None
    insertion_m: float | None = None
    rank: int = 0
    detail: str = ""

    def __post_init__(self) -> None:
        if self.cause not in (*CAUSES, NO_GRASP):
            raise ValueError(f"trial cause {self.cause!r}: expected one of {(*CAUSES, NO_GRASP)}")
        if self.success != (self.cause == "success"):
            raise ValueError(f"trial success={self.success} does not match its cause {self.cause!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _client() -> int:
    if _state["client"] is None or not pybullet.isConnected(_state["client"]):
        _state["client"], _ = connect("tiny")
        _state["key"] = None
    return _state["client"]


def _prepare(scene: str | Path | dict[str, Any]) -> dict[str, Any]:
    """The scene's record, camera, table, gripper and perfect depth, loaded once per scene (the world itself is
    rebuilt for every trial)."""
    record = load_scene(scene)
    client = _client()
    given = record.get("depth")  # a dict's own depth image: part of the key, so that it never serves another
    key = (record.get("id"), record.get("directory"), repr(record["objects"]),
           None if given is None else hashlib.sha1(np.ascontiguousarray(given, dtype=np.float32)).hexdigest())
    if _state["key"] != key:
        _state.update(key=key, record=record, camera=Camera.from_dict(record["camera"]),
                      table=Table.from_dict(record.get("table")), scene_gripper=SceneGripper.from_dict(record["gripper"]),
                      depth=scene_depth(record), poses=[(o["position"], o["orientation"]) for o in record["objects"]])
    _state["client"] = client
    return _state


def planning_depth(scene: str | Path | dict[str, Any], kind: str = "perfect") -> np.ndarray:
    """A scene's ``(H, W)`` camera-z depth in metres as the network read it: ``perfect`` (the saved perfect
    depth) or ``stereo`` (the sensor file of a randomised scene, holes 0; converted from Euclidean range to z
    where the scene's sensor wrote range)."""
    state = _prepare(scene)
    if kind == "perfect":
        return state["depth"]
    if kind != "stereo":
        raise ValueError(f"trial depth {kind!r}: expected perfect or stereo")
    import tifffile

    record = state["record"]
    path = Path(record["directory"]) / f"0_{record['id']}_stereo_depth.tiff"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: the scene has no sensor depth (effgrasp-synth randomize=true writes it)")
    depth = tifffile.imread(str(path)).astype(np.float32)
    sensor = (record.get("randomization") or {}).get("sensor") or {}
    if sensor.get("depth_as") == "range":
        camera = state["camera"]
        depth = depth / range_factor(depth.shape, camera.fx, camera.fy, camera.cx, camera.cy)
    return depth


def scene_gripper(scene: str | Path | dict[str, Any]) -> Gripper:
    """The gripper a scene was made for (its ``scene.json`` ``gripper``) as an `effgrasp.gripper.Gripper`."""
    made = _prepare(scene)["scene_gripper"]
    return Gripper(max_opening=made.max_opening, finger_thickness=made.finger_thickness,
                   finger_length=made.finger_length, finger_depth=made.finger_depth, min_height=made.min_height)


def _make_gripper(client: int, gripper: Gripper, finger_width: float) -> int:
    """A static base carrying a palm on a vertical prismatic joint (joint 0) and two fingers on horizontal
    prismatic joints (1: left, along -x; 2: right, along +x), each joint value the distance of that finger's
    inner face from the centre.  The link frames sit at the fingertips' height; returns the body id."""
    thick, length = gripper.finger_thickness, gripper.finger_length
    palm_half = [gripper.max_opening / 2 + thick, finger_width / 2, 0.01]
    finger_half = [thick / 2, finger_width / 2, length / 2]
    palm = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=palm_half,
                                         collisionFramePosition=[0, 0, length + 0.01], physicsClientId=client)
    left = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=finger_half,
                                         collisionFramePosition=[-thick / 2, 0, length / 2], physicsClientId=client)
    right = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=finger_half,
                                          collisionFramePosition=[thick / 2, 0, length / 2], physicsClientId=client)
    body = pybullet.createMultiBody(
        baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=-1, basePosition=[0.0, 0.0, 10.0],
        linkMasses=[0.5, 0.05, 0.05], linkCollisionShapeIndices=[palm, left, right],
        linkVisualShapeIndices=[-1, -1, -1], linkPositions=[[0, 0, 0]] * 3,
        linkOrientations=[[0, 0, 0, 1]] * 3,
        linkInertialFramePositions=[[0, 0, length + 0.01], [-thick / 2, 0, length / 2], [thick / 2, 0, length / 2]],
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * 3, linkParentIndices=[0, 1, 1],
        linkJointTypes=[pybullet.JOINT_PRISMATIC] * 3, linkJointAxis=[[0, 0, 1], [-1, 0, 0], [1, 0, 0]],
        physicsClientId=client)
    for link in (1, 2):
        pybullet.changeDynamics(body, link, lateralFriction=1.0, spinningFriction=0.002, physicsClientId=client)
    pybullet.setCollisionFilterPair(body, body, 1, 2, 0, physicsClientId=client)
    return body


def _touching(client: int, hand: int, body: int) -> bool:
    return all(pybullet.getContactPoints(hand, body, link, -1, physicsClientId=client) for link in (1, 2))


def _blocked_detail(client: int, hand: int, bodies: list[int], stop_m: float) -> str:
    """Which links of the hand touch what, in words (objects by their index in the scene)."""
    parts = []
    for contact in pybullet.getContactPoints(bodyA=hand, physicsClientId=client):
        link, other = contact[3], contact[2]
        what = f"object {bodies.index(other)}" if other in bodies else "the table"
        parts.append(f"{LINKS[link] if 0 <= link < 3 else 'hand'} on {what}")
    return f"{', '.join(sorted(set(parts))) or 'stopped'}, {1000 * stop_m:.0f} mm above the target"


def execute(scene: str | Path | dict[str, Any], command: GripperCommand, gripper: Gripper,
            finger_width: float | None = None) -> TrialOutcome:
    """Run ``command`` on ``scene`` (a scene directory, its ``scene.json`` or the loaded dict) with
    ``gripper``'s geometry (``finger_width`` overrides its width) and the scene's closing force; see the module
    doc for the steps and the causes."""
    state = _prepare(scene)
    client, camera, depth = state["client"], state["camera"], state["depth"]
    close_force = state["scene_gripper"].close_force
    width = gripper.finger_width if finger_width is None else float(finger_width)
    x, y, surface = pixel_to_world(camera, command.cx, command.cy, command.depth_m)
    floor = state["table"].height_at(x, y)
    tip_z = max(surface - (command.tip_depth_m - command.depth_m), floor + gripper.min_height)
    start_z = max(camera.eye[2] - float(depth.min()) + 0.01, tip_z + 0.01)
    opening = min(command.opening_m, gripper.max_opening)

    def outcome(cause: str, detail: str = "") -> TrialOutcome:
        return TrialOutcome(cause == "success", cause, opening, command.depth_m, surface - tip_z, command.rank,
                            detail)

    bodies = build_scene(client, state["record"])
    pybullet.setPhysicsEngineParameter(numSolverIterations=SOLVER_ITERATIONS, physicsClientId=client)
    hand = _make_gripper(client, gripper, width)
    yaw = pybullet.getQuaternionFromEuler([0.0, 0.0, command.angle])
    pybullet.resetBasePositionAndOrientation(hand, [x, y, start_z], yaw, physicsClientId=client)
    half = opening / 2.0
    for joint, value in ((0, 0.0), (1, half), (2, half)):
        pybullet.resetJointState(hand, joint, value, 0.0, physicsClientId=client)

    def drive(palm_target: float, finger_target: float, force: float, speed: float = DESCENT_SPEED) -> None:
        pybullet.setJointMotorControl2(hand, 0, pybullet.POSITION_CONTROL, targetPosition=palm_target,
                                       force=PALM_FORCE, maxVelocity=speed, physicsClientId=client)
        for joint in (1, 2):
            pybullet.setJointMotorControl2(hand, joint, pybullet.POSITION_CONTROL, targetPosition=finger_target,
                                           force=force, maxVelocity=CLOSE_SPEED, physicsClientId=client)

    def steps(count: int) -> None:
        for _ in range(count):
            pybullet.stepSimulation(physicsClientId=client)

    descent = tip_z - start_z
    drive(descent, half, 200.0)
    steps(int(math.ceil(-descent / DESCENT_SPEED / TIMESTEP_S)) + 6)
    palm = pybullet.getJointState(hand, 0, physicsClientId=client)[0]
    if palm > descent + APPROACH_TOLERANCE_M:
        return outcome("approach_blocked", _blocked_detail(client, hand, bodies, palm - descent))
    moved = [math.dist(pybullet.getBasePositionAndOrientation(body, physicsClientId=client)[0], position)
             for body, (position, _) in zip(bodies, state["poses"], strict=True)]
    if moved and max(moved) > APPROACH_TOLERANCE_M:
        index = int(np.argmax(moved))
        return outcome("object_shoved", f"object {index} moved {1000 * moved[index]:.0f} mm on the way down")
    drive(palm, 0.0, close_force)
    steps(int(math.ceil(half / CLOSE_SPEED / TIMESTEP_S)) + 12)
    held = [i for i, body in enumerate(bodies) if _touching(client, hand, body)]
    if not held:
        gap = sum(pybullet.getJointState(hand, joint, physicsClientId=client)[0] for joint in (1, 2))
        return outcome("closed_on_nothing", f"fingers {1000 * gap:.0f} mm apart, no object between them")
    drive(palm + LIFT_M, 0.0, close_force, LIFT_SPEED)
    steps(int(math.ceil(LIFT_M / LIFT_SPEED / TIMESTEP_S)) + 12)
    for index, (body, (position, _)) in enumerate(zip(bodies, state["poses"], strict=True)):
        rise = pybullet.getBasePositionAndOrientation(body, physicsClientId=client)[0][2] - position[2]
        if rise >= SUCCESS_RISE_M and _touching(client, hand, body):
            return outcome("success", f"object {index} lifted {1000 * rise:.0f} mm")
    return outcome("lost_in_lift", f"object {held[0]} held at closing, not held 5 cm up")


def _off_image(camera: Camera, u: float, v: float) -> bool:
    return not (math.isfinite(u) and math.isfinite(v) and -0.5 <= u < camera.width - 0.5
                and -0.5 <= v < camera.height - 0.5)


def _no_command(state: dict[str, Any], grasp: Sequence[float], rank: int = 0) -> TrialOutcome:
    cause = "off_image" if _off_image(state["camera"], float(grasp[0]), float(grasp[1])) else "no_depth"
    return TrialOutcome(False, cause, rank=rank, detail=f"centre ({float(grasp[0]):.1f}, {float(grasp[1]):.1f}) px")


def literal_command(scene: str | Path | dict[str, Any], grasp: Sequence[float]) -> tuple[GripperCommand | None,
                                                                                         Gripper, float]:
    """The rectangle ``(cx, cy, angle, length[, jaw])`` executed as it is, with the scene's gripper:
    ``(command or None (no depth), gripper, finger width = the jaw in metres clamped to 4-60 mm)``."""
    state = _prepare(scene)
    camera = state["camera"]
    gripper = scene_gripper(scene)
    literal = Gripper(**{**gripper.to_dict(), "opening_scale": 1.0, "opening_margin": 0.0, "plan": False})
    command = plan_command(grasp, state["depth"], camera.fx, camera.fy, literal)
    if command is None:
        return None, literal, DEFAULT_JAW_M
    jaw = float(grasp[4]) * command.depth_m / camera.fx if len(grasp) > 4 else DEFAULT_JAW_M
    return command, literal, min(max(jaw, LITERAL_JAW_M[0]), LITERAL_JAW_M[1])


def grasp_trial(scene: str | Path | dict[str, Any], grasp: Sequence[float], gripper: Gripper | None = None
                ) -> TrialOutcome:
    """One grasp tried on a saved scene.

    Args:
        scene: a scene directory, its ``scene.json``, or the loaded dict (:func:`effgrasp.synth.world.load_scene`;
            a dict may carry its depth image under ``"depth"``).
        grasp: ``(cx, cy, angle, length)`` or ``(cx, cy, angle, length, jaw)``: image pixels of that scene,
            angle in radians in the effgrasp convention.
        gripper: None: the rectangle executed as it is (`literal_command`); a `Gripper`: the command planned
            from the scene's perfect depth with it (`effgrasp.gripper.plan_command`).
    """
    state = _prepare(scene)
    if gripper is None:
        command, used, width = literal_command(scene, grasp)
    else:
        camera = state["camera"]
        command, used, width = plan_command(grasp, state["depth"], camera.fx, camera.fy, gripper), gripper, None
    if command is None:
        return _no_command(state, grasp)
    return execute(scene, command, used, width)


def grasp_trials(scene: str | Path | dict[str, Any], grasps: Sequence[Sequence[float]] | np.ndarray,
                 gripper: Gripper | None = None) -> list[TrialOutcome]:
    """:func:`grasp_trial` for many grasps ``(M, 4 or 5)`` on one scene, loading the scene once."""
    rows = np.asarray(grasps, dtype=np.float64).reshape(len(grasps), -1)
    return [grasp_trial(scene, row, gripper) for row in rows]


def planned_trial(scene: str | Path | dict[str, Any], grasps: np.ndarray, gripper: Gripper,
                  depth: np.ndarray | None = None) -> TrialOutcome:
    """The trial of the grasp the detector would execute among a frame's decoded ``(k, 6)`` grasps (pixels of
    the scene; `effgrasp.gripper.plan_grasps` with ``depth``, default the scene's perfect depth): a frame with
    no grasp (every score <= 0) is `NO_GRASP`."""
    state = _prepare(scene)
    camera = state["camera"]
    rows = np.asarray(grasps, dtype=np.float64).reshape(len(grasps), -1)
    if not len(rows) or rows[0, 5] <= 0:
        return TrialOutcome(False, NO_GRASP, detail="the decoder found no grasp")
    order, commands = plan_grasps(rows, state["depth"] if depth is None else depth, camera.fx, camera.fy, gripper)
    command = commands[order[0]]
    if command is None:
        return _no_command(state, rows[order[0]], order[0])
    return execute(scene, command, gripper)
