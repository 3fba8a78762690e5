"""Simulated grasp trials (SGT) on saved synthetic scenes.

``grasp_trial(scene, grasp)`` rebuilds a scene written by :mod:`effgrasp.synth` from its ``scene.json``
(objects at their settled poses), maps the image-space grasp to a gripper pose with the saved camera and the
saved perfect depth, and runs a two-finger parallel-jaw gripper made of boxes:

1. the grasp centre pixel (u, v) and its depth d give the world point under the centre
   (:func:`effgrasp.synth.world.pixel_to_world`); the opening in metres is ``length · d / fx`` (clamped to
   the gripper's ``max_opening``), the jaw ``jaw · d / fx`` (``0.02`` m when the grasp has no jaw), the yaw
   the effgrasp angle (image up = world +y);
2. the open gripper starts with its fingertips 1 cm above the highest point in the scene and descends
   (position control, 0.5 m/s) until the fingertips are ``finger_depth`` below the surface seen at the centre,
   clamped at ``min_height`` above the plane (palm force limit 30 N); when a finger or the palm lands on
   something and stays more than 5 mm above that target, or an object was shoved by more than 5 mm on the
   way down, the trial fails (the approach was not collision-free);
3. the fingers close with force ``close_force`` each (position control toward 0, 0.4 m/s);
4. the gripper lifts 10 cm at 0.5 m/s (10 solver iterations a 1/240 s step).  Success: some object rose by more than 5 cm and touches both fingers.

Randomised scenes (``scene.json`` with ``table`` and a tilted or decentred camera): the centre is back-projected
with the full camera pose and ``min_height`` counts from the table surface under it; the gripper still
descends along world z with the image angle as yaw, and the opening still uses ``d / fx``, which is right
to within the tilt (≤ 5° camera + 2° table by default: under 1 % in length, a few degrees in yaw).

One pybullet client per process is reused: the scene is rebuilt only when a different scene is asked for,
and between trials the objects are put back at their saved poses.  The gripper is rebuilt only when the
jaw width (rounded to 1 mm) changes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pybullet

from effgrasp.synth.gripper import Gripper
from effgrasp.synth.world import (
    Camera,
    Table,
    build_scene,
    connect,
    load_scene,
    pixel_to_world,
    scene_depth,
)

DEFAULT_JAW_M = 0.02
LIFT_M = 0.10
SUCCESS_RISE_M = 0.05
DESCENT_SPEED = 0.5
LIFT_SPEED = 0.5
CLOSE_SPEED = 0.4
SOLVER_ITERATIONS = 10
PALM_FORCE = 30.0
APPROACH_TOLERANCE_M = 0.005
PARK_POSITION = (0.0, 0.0, 10.0)

_state: dict[str, Any] = {"client": None, "key": None}


def _client() -> int:
    if _state["client"] is None or not pybullet.isConnected(_state["client"]):
        _state["client"], _ = connect("tiny")
        _state["key"] = None
    return _state["client"]


def _make_gripper(client: int, gripper: Gripper, jaw: float) -> int:
    """A static base carrying a palm on a vertical prismatic joint (joint 0) and two fingers on horizontal
    prismatic joints (1: left, along -x; 2: right, along +x), each joint value the distance of that finger's
    inner face from the centre.  The link frames sit at the fingertips' height; returns the body id."""
    thick, length = gripper.finger_thickness, gripper.finger_length
    palm_half = [gripper.max_opening / 2 + thick, jaw / 2, 0.01]
    finger_half = [thick / 2, jaw / 2, length / 2]
    palm = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=palm_half,
                                         collisionFramePosition=[0, 0, length + 0.01], physicsClientId=client)
    left = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=finger_half,
                                         collisionFramePosition=[-thick / 2, 0, length / 2], physicsClientId=client)
    right = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=finger_half,
                                          collisionFramePosition=[thick / 2, 0, length / 2], physicsClientId=client)
    body = pybullet.createMultiBody(
        baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=-1, basePosition=PARK_POSITION,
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


def _prepare(scene: str | Path | dict[str, Any]) -> dict[str, Any]:
    """Load (or reuse) the scene in the process's client; returns the loaded state."""
    record = load_scene(scene)
    client = _client()
    key = (record.get("id"), record.get("directory"), repr(record["objects"]))
    if _state["key"] != key:
        bodies = build_scene(client, record)
        pybullet.setPhysicsEngineParameter(numSolverIterations=SOLVER_ITERATIONS, physicsClientId=client)
        _state.update(key=key, bodies=bodies, grippers={}, camera=Camera.from_dict(record["camera"]),
                      table=Table.from_dict(record.get("table")),
                      gripper=Gripper.from_dict(record["gripper"]), depth=scene_depth(record),
                      poses=[(o["position"], o["orientation"]) for o in record["objects"]])
    return _state


def _gripper_for(state: dict[str, Any], jaw: float) -> int:
    """The scene's gripper with finger width ``jaw`` (metres, rounded to 1 mm); a gripper of another width is
    removed first, so that one gripper at most is in the world."""
    jaw_mm = max(int(round(jaw * 1000.0)), 1)
    current = state["grippers"]
    if jaw_mm not in current:
        for body in current.values():
            pybullet.removeBody(body, physicsClientId=state["client"])
        current.clear()
        current[jaw_mm] = _make_gripper(state["client"], state["gripper"], jaw_mm / 1000.0)
    return current[jaw_mm]


def _run_trial(state: dict[str, Any], grasp: Sequence[float]) -> bool:
    client, camera, gripper, depth = state["client"], state["camera"], state["gripper"], state["depth"]
    u, v, angle, length = (float(x) for x in grasp[:4])
    row, col = int(round(v)), int(round(u))
    if not (0 <= row < depth.shape[0] and 0 <= col < depth.shape[1]):
        return False
    d = float(depth[row, col])
    x, y, surface = pixel_to_world(camera, u, v, d)
    opening = min(length * d / camera.fx, gripper.max_opening)
    jaw = float(grasp[4]) * d / camera.fx if len(grasp) > 4 else DEFAULT_JAW_M
    jaw = min(max(jaw, 0.004), 0.06)
    floor = state["table"].height_at(x, y)
    tip_z = max(surface - gripper.finger_depth, floor + gripper.min_height)
    start_z = max(camera.eye[2] - float(depth.min()) + 0.01, tip_z + 0.01)

    for body, (position, orientation) in zip(state["bodies"], state["poses"], strict=True):
        pybullet.resetBasePositionAndOrientation(body, position, orientation, physicsClientId=client)
        pybullet.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=client)
    hand = _gripper_for(state, jaw)
    yaw = pybullet.getQuaternionFromEuler([0.0, 0.0, angle])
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
    timestep = 1.0 / 240.0
    steps(int(math.ceil(-descent / DESCENT_SPEED / timestep)) + 6)
    if pybullet.getJointState(hand, 0, physicsClientId=client)[0] > descent + APPROACH_TOLERANCE_M:
        return False  # the approach was blocked: a finger or the palm landed on something
    for body, (position, _) in zip(state["bodies"], state["poses"], strict=True):
        moved = pybullet.getBasePositionAndOrientation(body, physicsClientId=client)[0]
        if math.dist(moved, position) > APPROACH_TOLERANCE_M:
            return False  # the approach shoved an object: it was not collision-free
    drive(pybullet.getJointState(hand, 0, physicsClientId=client)[0], 0.0, gripper.close_force)
    steps(int(math.ceil(half / CLOSE_SPEED / timestep)) + 12)
    lifted = pybullet.getJointState(hand, 0, physicsClientId=client)[0] + LIFT_M
    drive(lifted, 0.0, gripper.close_force, LIFT_SPEED)
    steps(int(math.ceil(LIFT_M / LIFT_SPEED / timestep)) + 12)

    for body, (position, _) in zip(state["bodies"], state["poses"], strict=True):
        z = pybullet.getBasePositionAndOrientation(body, physicsClientId=client)[0][2]
        if z - position[2] < SUCCESS_RISE_M:
            continue
        touching = [len(pybullet.getContactPoints(hand, body, link, -1, physicsClientId=client)) > 0
                    for link in (1, 2)]
        if all(touching):
            return True
    return False


def grasp_trial(scene: str | Path | dict[str, Any], grasp: Sequence[float]) -> bool:
    """Simulate one grasp on a saved scene.

    Args:
        scene: a scene directory, its ``scene.json``, or the loaded dict (:func:`effgrasp.synth.world.load_scene`;
            a dict may carry its depth image under ``"depth"``).
        grasp: ``(cx, cy, angle, length)`` or ``(cx, cy, angle, length, jaw)``: image pixels of that scene,
            angle in radians in the effgrasp convention.
    Returns:
        True when the lifted gripper holds an object (see the module doc).
    """
    return _run_trial(_prepare(scene), grasp)


def grasp_trials(scene: str | Path | dict[str, Any], grasps: Sequence[Sequence[float]] | np.ndarray) -> list[bool]:
    """:func:`grasp_trial` for many grasps ``(M, 4 or 5)`` on one scene, loading the scene once."""
    state = _prepare(scene)
    return [_run_trial(state, grasp) for grasp in np.asarray(grasps, dtype=np.float64).reshape(len(grasps), -1)]
