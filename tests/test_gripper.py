"""The gripper description and the command planned from a grasp rectangle and a depth map (effgrasp.gripper).

Oracles: depth maps of boxes on a plane drawn here pixel by pixel, whose sizes in metres are known, so the
object run, the recentring and the opening at which a finger clears a neighbour are worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from effgrasp.errors import ConfigError
from effgrasp.gripper import Gripper, closing_profile, plan_command, plan_grasps

FX = FY = 600.0
TABLE = 0.6  # metres from the camera: 1000 px per metre at the table
H, W = 240, 320
CX, CY = 160.0, 120.0


def scene(*boxes: tuple[float, float, float, float, float, float], fy: float = FY) -> np.ndarray:
    """A depth map of the table at TABLE with boxes ``(x_m, y_m, length_m, width_m, height_m, yaw)``: centre
    in metres from the image centre (x right, y up), sides along yaw and across it, height above the table;
    focal lengths FX and ``fy``."""
    cols, rows = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    depth = np.full((H, W), TABLE)
    for x, y, length, width, height, yaw in boxes:
        z = TABLE - height
        px, py = (cols - CX) * z / FX - x, -(rows - CY) * z / fy - y  # metres on the box's top, y up
        c, s = math.cos(yaw), math.sin(yaw)
        along, across = px * c + py * s, -px * s + py * c
        inside = (np.abs(along) <= length / 2) & (np.abs(across) <= width / 2)
        depth = np.where(inside, np.minimum(depth, z), depth)
    return depth


def pixel(x: float, y: float, z: float) -> tuple[float, float]:
    return CX + x * FX / z, CY - y * FY / z


def test_descriptions_that_cannot_work_are_one_line_errors():
    for values, key in [({"max_opening": 0.0}, "max_opening"), ({"max_opening": -0.01}, "max_opening"),
                        ({"finger_width": 0.1}, "finger_width"), ({"finger_thickness": 0.09}, "finger_thickness"),
                        ({"opening_margin": -0.001}, "opening_margin"), ({"finger_depth": float("nan")}, "finger_depth"),
                        ({"min_height": 0.06}, "min_height")]:
        with pytest.raises(ConfigError, match=f"gripper.{key}") as caught:
            Gripper(**values)
        assert "\n" not in str(caught.value)
    with pytest.raises(ConfigError, match="unknown keys .'jaw'."):
        Gripper.from_dict({"jaw": 0.02})
    assert Gripper.from_dict(None) == Gripper()
    assert Gripper.from_dict(Gripper().to_dict()) == Gripper()


def test_the_profile_sees_a_box_across_its_width():
    # a 4 cm x 2 cm box, 3 cm tall, at the centre, long side along x; the line along x (angle 0) crosses 4 cm
    z_top = TABLE - 0.03
    depth = scene((0.0, 0.0, 0.04, 0.02, 0.03, 0.0))
    offsets, nearest = closing_profile(depth, CX, CY, 0.0, 0.05, 0.01, z_top, FX, FY)
    on = nearest < TABLE - 1e-6
    assert np.allclose(nearest[on], z_top)
    step = z_top / FX
    assert offsets[on].min() == pytest.approx(-0.02, abs=step) and offsets[on].max() == pytest.approx(0.02, abs=step)
    # across (angle 90°: the line runs up the image) it is 2 cm
    offsets, nearest = closing_profile(depth, CX, CY, math.pi / 2, 0.05, 0.01, z_top, FX, FY)
    on = nearest < TABLE - 1e-6
    assert offsets[on].max() - offsets[on].min() == pytest.approx(0.02, abs=2 * step)


def test_holes_and_pixels_off_the_image_read_as_free():
    depth = scene((0.0, 0.0, 0.04, 0.02, 0.03, 0.0))
    depth[:, int(CX) + 5:] = 0.0  # a hole over the right half of the box and the table beyond
    offsets, nearest = closing_profile(depth, CX, CY, 0.0, 0.3, 0.01, TABLE - 0.03, FX, FY)
    on_image = (offsets < 0) & (offsets > -CX * (TABLE - 0.03) / FX + 0.001)
    assert np.isinf(nearest[offsets > 0.01]).all() and np.isfinite(nearest[on_image]).all()
    assert np.isinf(nearest[offsets < -(CX + 1) * TABLE / FX]).all()  # beyond the image's left edge


def test_a_centred_grasp_opens_to_the_larger_of_the_scaled_prediction_and_the_run():
    gripper = Gripper()
    depth = scene((0.0, 0.0, 0.04, 0.02, 0.03, 0.0))
    z_top = TABLE - 0.03
    # predicted 3 cm across a 4 cm box: 3 x 1.5 + 0.5 = 5.0 cm against 4 + 2 x 0.5 = 5.0 cm
    length_px = 0.03 * FX / z_top
    command = plan_command((CX, CY, 0.0, length_px), depth, FX, FY, gripper)
    assert command.reached and command.rank == 0
    assert command.depth_m == pytest.approx(z_top)
    assert command.tip_depth_m == pytest.approx(z_top + gripper.finger_depth)  # 2 cm into a 3 cm box
    step = z_top / FX
    assert command.opening_m == pytest.approx(0.05, abs=step + 1e-9)
    assert abs(command.shift_m) <= step
    # predicted 1 cm: the run decides (4 + 1 cm); predicted 6 cm: 6 x 1.5 + 0.5 = 9.5 cm, capped at 8.5
    assert plan_command((CX, CY, 0.0, 0.01 * FX / z_top), depth, FX, FY, gripper).opening_m == pytest.approx(
        0.05, abs=step + 1e-9)
    assert plan_command((CX, CY, 0.0, 0.06 * FX / z_top), depth, FX, FY, gripper).opening_m == gripper.max_opening


def test_an_off_centre_grasp_is_recentred_on_the_object_and_a_low_object_sets_the_depth():
    gripper = Gripper()
    depth = scene((0.0, 0.0, 0.03, 0.02, 0.01, 0.0))  # 1 cm tall: the fingertips stop min_height above the table
    z_top = TABLE - 0.01
    u, v = pixel(0.008, 0.0, z_top)  # 8 mm right of the box's centre, on its top
    command = plan_command((u, v, 0.0, 0.02 * FX / z_top), depth, FX, FY, gripper)
    step = z_top / FX
    assert command.shift_m == pytest.approx(-0.008, abs=step)
    assert command.cx == pytest.approx(CX, abs=1.0) and command.cy == pytest.approx(CY, abs=1e-9)
    assert command.tip_depth_m == pytest.approx(TABLE - gripper.min_height)
    assert command.reached


def test_a_neighbour_under_a_finger_widens_the_opening_until_the_finger_clears_it():
    gripper = Gripper()
    # the object: 3 cm across x; a 1 cm wide, 4 cm tall neighbour 1.2 cm left of its edge (x in [-3.7, -2.7] cm)
    depth = scene((0.0, 0.0, 0.03, 0.03, 0.03, 0.0), (-0.032, 0.0, 0.01, 0.03, 0.04, 0.0))
    z_top = TABLE - 0.03
    command = plan_command((CX, CY, 0.0, 0.02 * FX / z_top), depth, FX, FY, gripper)
    # 3 + 1 cm would put the left finger (1 cm thick) over [-3, -2] cm, on the neighbour: it must reach
    # beyond -3.7 cm, an opening of 7.4 cm (the run is the object alone: the gap between them is free)
    step = z_top / FX
    assert command.reached
    assert command.opening_m == pytest.approx(0.074, abs=0.002 + 2 * step)
    assert abs(command.shift_m) <= step


def test_no_opening_clears_a_wide_neighbour_and_reorder_chooses_the_next_candidate():
    gripper = Gripper()
    depth = scene((0.0, 0.0, 0.03, 0.03, 0.03, 0.0), (-0.045, 0.0, 0.04, 0.03, 0.04, 0.0),
                  (0.0, 0.06, 0.02, 0.02, 0.02, 0.0))
    z_top = TABLE - 0.03
    blocked = (CX, CY, 0.0, 0.02 * FX / z_top, 10.0, 0.9)
    u, v = pixel(0.0, 0.06, TABLE - 0.02)
    free = (u, v, 0.0, 0.015 * FX / (TABLE - 0.02), 10.0, 0.5)
    padding = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    command = plan_command(blocked, depth, FX, FY, gripper)
    assert not command.reached and command.tip_depth_m < z_top + gripper.finger_depth
    order, commands = plan_grasps(np.array([blocked, free, padding]), depth, FX, FY, Gripper(reorder=True))
    assert order == [1, 0, 2]
    assert plan_grasps(np.array([blocked, free, padding]), depth, FX, FY, gripper)[0] == [0, 1, 2]  # the default
    assert commands[2] is None and commands[1].reached and commands[1].rank == 1
    # plan=False keeps the decoder's order and the scaled opening at the centre
    order, commands = plan_grasps(np.array([blocked, free]), depth, FX, FY, Gripper(plan=False))
    assert order == [0, 1]
    assert commands[0].opening_m == pytest.approx(0.02 * 1.5 + 0.005) and commands[0].shift_m == 0.0


def test_a_centre_without_depth_gets_no_command():
    depth = scene((0.0, 0.0, 0.04, 0.02, 0.03, 0.0))
    depth[int(CY) - 5:int(CY) + 6, int(CX) - 5:int(CX) + 6] = np.nan
    assert plan_command((CX, CY, 0.0, 30.0), depth, FX, FY, Gripper()) is None
    assert plan_command((-50.0, CY, 0.0, 30.0), depth, FX, FY, Gripper()) is None


@settings(max_examples=40, deadline=None)
@given(yaw=st.floats(-math.pi / 2, math.pi / 2), width=st.floats(0.015, 0.06), height=st.floats(0.012, 0.08),
       dx=st.floats(-0.006, 0.006), fy_ratio=st.floats(0.9, 1.1))
def test_a_box_of_any_size_and_turn_is_gripped_centred_with_both_fingers_free(yaw, width, height, dx, fy_ratio):
    """A box whose short side (``width``) lies across the grasp line at any yaw: the command is centred on the
    box to within 1.5 px, opens to at least the width + 2 clearance and, where that fits, its fingers are free
    (the profile under them reads the table) at the fingertips' depth."""
    gripper = Gripper()
    fy = FX * fy_ratio
    depth = scene((0.0, 0.0, width, 0.08, height, yaw), fy=fy)  # the line along yaw crosses the box's `width`
    z_top = TABLE - height
    c, s = math.cos(yaw), math.sin(yaw)
    angle = math.atan2(s * fy, c * FX)  # the world direction yaw seen in the image (pixels not square)
    u, v = CX + dx * c * FX / z_top, CY - dx * s * fy / z_top
    command = plan_command((u, v, angle, 0.01 * FX / z_top), depth, FX, fy, gripper)
    px_m = z_top * math.hypot(math.cos(angle) / FX, math.sin(angle) / fy)
    assert abs(command.shift_m + dx) <= 1.5 * px_m
    if width + 2 * gripper.clearance > gripper.max_opening:
        return
    assert command.reached
    assert command.opening_m >= width + 2 * gripper.clearance - 2 * px_m
    assert command.tip_depth_m == pytest.approx(min(z_top + gripper.finger_depth, TABLE - gripper.min_height))
    offsets, nearest = closing_profile(depth, command.cx, command.cy, angle, gripper.max_opening,
                                       gripper.finger_width, z_top, FX, fy)
    under = (np.abs(offsets) >= command.opening_m / 2) & (np.abs(offsets) <= command.opening_m / 2
                                                           + gripper.finger_thickness)
    assert (nearest[under] >= command.tip_depth_m - gripper.tolerance).all()


def test_the_config_group_mirrors_the_constructor_and_the_simulated_gripper():
    """conf/gripper/default.yaml is `Gripper()` field for field, every file of the group builds a Gripper, and
    the default's geometry is the one the synthetic scenes are labelled and simulated with."""
    from pathlib import Path

    from compose import compose_config

    from effgrasp.synth.scene_gripper import SceneGripper

    default = compose_config("eval", ["ckpt_path=x"]).gripper
    assert Gripper.from_dict(dict(default)) == Gripper()
    assert set(default) == set(Gripper().to_dict())
    names = sorted(p.stem for p in (Path(__file__).parents[1] / "conf" / "gripper").glob("*.yaml"))
    assert names == ["default", "franka_hand", "robotiq_2f85"]
    for name in names:
        gripper = Gripper.from_dict(dict(compose_config("predict", [f"gripper={name}", "ckpt_path=x"]).gripper))
        assert gripper.max_opening <= 0.085 and gripper.plan
    scene = SceneGripper()
    for key in ("max_opening", "finger_thickness", "finger_length", "finger_depth", "min_height"):
        assert getattr(Gripper(), key) == getattr(scene, key), key


def test_window_depths_is_the_cameras_window_depth_at_many_pixels():
    """The batched median equals `effgrasp.camera.window_depth` pixel by pixel: holes (0, NaN), windows
    clipped by the border, wholly outside the image, and non-finite centres."""
    from effgrasp.camera import window_depth
    from effgrasp.gripper import window_depths

    rng = np.random.default_rng(4)
    depth = rng.uniform(0.4, 0.9, (40, 50))
    depth[rng.random(depth.shape) < 0.3] = 0.0
    depth[rng.random(depth.shape) < 0.1] = np.nan
    depth[10:20, 10:20] = 0.0  # a window of holes only
    us = np.concatenate([rng.uniform(-6, 56, 300), [15.0, -20.0, np.nan, np.inf]])
    vs = np.concatenate([rng.uniform(-6, 46, 300), [15.0, 10.0, 5.0, 5.0]])
    batched = window_depths(depth, us, vs)
    for u, v, got in zip(us, vs, batched, strict=True):
        expected = window_depth(depth, u, v, 3)
        assert (np.isnan(got) if expected is None else got == pytest.approx(expected, rel=1e-12)), (u, v)
    assert np.isnan(batched[-4:]).all()


def test_the_batched_planner_gives_the_plain_references_commands():
    """`plan_grasps` (every candidate, every opening at once) against ``benchmarks/reference_gripper.py`` (one
    grasp, one opening, one pixel at a time) on cluttered depth maps with holes: the same fingers' midpoint,
    opening, fingertip depth and verdict for every candidate."""
    from benchmarks.reference_gripper import reference_command

    rng = np.random.default_rng(11)
    gripper = Gripper()
    for trial in range(4):
        boxes = [(rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), rng.uniform(0.01, 0.07), rng.uniform(0.01, 0.05),
                  rng.uniform(0.005, 0.09), rng.uniform(-math.pi, math.pi)) for _ in range(6)]
        depth = scene(*boxes)
        depth[rng.random(depth.shape) < 0.03] = 0.0
        grasps = np.column_stack([rng.uniform(40, 280, 10), rng.uniform(30, 210, 10), rng.uniform(-1.5, 1.5, 10),
                                  rng.uniform(5, 60, 10), np.full(10, 10.0), np.linspace(0.9, 0.1, 10)])
        _, commands = plan_grasps(grasps, depth, FX, FY, gripper)
        z = [c.depth_m for c in commands if c is not None]
        widest = max(zi * math.hypot(math.cos(a) / FX, math.sin(a) / FY)
                     for zi, a in zip(z, grasps[[c is not None for c in commands], 2], strict=True))
        for grasp, command in zip(grasps, commands, strict=True):
            expected = reference_command(grasp, depth, FX, FY, gripper, widest)
            assert (command is None) == (expected is None)
            if command is not None:
                got = (command.cx, command.cy, command.opening_m, command.tip_depth_m, command.reached)
                assert got[:4] == pytest.approx(expected[:4], abs=1e-9) and got[4] == expected[4], trial
