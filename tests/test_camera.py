"""Camera geometry (effgrasp/camera.py), hand-worked: pinhole back-projection, the depth window at a pixel
(clipped to the image), metric grasps (none outside the image) and the yaw sign."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from effgrasp.camera import Intrinsics, back_project, metric_grasp, parse_intrinsics, window_depth
from effgrasp.geometry import Grasp, grasps_to_polygons


def test_pinhole_back_projection_hand_worked():
    camera = Intrinsics(fx=500.0, fy=400.0, cx=320.0, cy=240.0)
    # u = 420 is 100 px right of cx: x = 100 * 0.8 / 500 = 0.16 m; v = 140 is 100 px above cy: y = -0.2 m.
    assert back_project(420.0, 140.0, 0.8, camera) == pytest.approx((0.16, -0.2, 0.8))
    depth = np.full((480, 640), 0.8, np.float32)
    depth[138:143, 418:423] = np.nan  # holes are ignored...
    depth[140, 420] = 5.0  # ...and one outlier does not move the median
    depth[139, 419] = 0.0
    assert window_depth(depth, 420.0, 140.0, radius=3) == pytest.approx(0.8)
    flat = metric_grasp(Grasp(420.0, 140.0, 0.0, 50.0, 20.0, 0.9), depth, camera)
    assert flat.position_m == pytest.approx((0.16, -0.2, 0.8))
    # opening along image x: 50 px * 0.8 m / 500 px = 0.08 m; jaw along image y: 20 * 0.8 / 400 = 0.04 m
    assert flat.opening_m == pytest.approx(0.08) and flat.jaw_m == pytest.approx(0.04)
    assert flat.approach == (0.0, 0.0, 1.0) and flat.yaw == pytest.approx(0.0)
    upright = metric_grasp(Grasp(420.0, 140.0, -math.pi / 2, 50.0, 20.0, 0.9), depth, camera)
    assert upright.opening_m == pytest.approx(0.1) and upright.jaw_m == pytest.approx(0.032)
    # K matrix, dict, object and sequence give the same camera
    K = [[500.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]]
    for form in (K, np.array(K), {"fx": 500, "fy": 400, "cx": 320, "cy": 240}, (500, 400, 320, 240), camera,
                 {"camera": {"K": K}}):
        assert parse_intrinsics(form) == camera


def test_window_depth_is_clipped_to_the_image_hand_worked():
    """Windows half outside the image use the part inside; wholly outside (left, above, right, below) is None."""
    rows, cols = np.mgrid[0:10, 0:100]
    depth = (0.5 + (10 * rows + cols) / 1000).astype(np.float64)  # each pixel's value names its place
    # centre two columns left of the image, radius 3: rows 4..9, columns 0..1 inside -> 12 values;
    # sorted, the 6th and 7th are rows 6 and 7 of column 1 and 0: (0.561 + 0.570) / 2
    assert window_depth(depth, -2.0, 7.0, radius=3) == pytest.approx(0.5655)
    # one column beyond the right edge: columns 97..99 of rows 2..8 -> median row 5, column 98
    assert window_depth(depth, 100.0, 5.0, radius=3) == pytest.approx(0.5 + 0.050 + 0.098)
    for u, v in ((-50.0, 5.0), (5.0, -50.0), (-3.6, 5.0), (103.6, 5.0), (5.0, 13.6), (float("nan"), 5.0)):
        assert window_depth(depth, u, v, radius=3) is None, (u, v)
    assert window_depth(depth, -3.4, 5.0, radius=3) == pytest.approx(0.5 + 0.050)  # column 0 only


def test_grasp_outside_the_image_keeps_position_none():
    """A grasp centre outside the image (any side) gets no metric fields: never another region's depth, never
    an error that would abort a batch."""
    camera = Intrinsics(fx=500.0, fy=500.0, cx=49.5, cy=4.5)
    depth = np.full((10, 100), 0.8, np.float32)
    for cx, cy in ((-50.0, 5.0), (150.0, 5.0), (20.0, -40.0), (20.0, 60.0)):
        grasp = metric_grasp(Grasp(cx, cy, 0.3, 40.0, 10.0, 0.9), depth, camera)
        assert grasp == Grasp(cx, cy, 0.3, 40.0, 10.0, 0.9)  # pixel fields kept, metric fields None
    holes = np.full((10, 100), np.nan, np.float32)
    assert metric_grasp(Grasp(20.0, 5.0, 0.3, 40.0, 10.0, 0.9), holes, camera).position_m is None


def test_yaw_sign_and_opening_direction():
    """angle +30° (counter-clockwise as seen) → yaw -30°: the fingers lie along (cos yaw, sin yaw, 0)."""
    camera = Intrinsics(600.0, 600.0, 319.5, 239.5)
    depth = np.full((480, 640), 0.5, np.float32)
    grasp = metric_grasp(Grasp(300.0, 200.0, math.radians(30), 60.0, 30.0, 1.0), depth, camera)
    assert grasp.yaw == pytest.approx(math.radians(-30))
    corners = grasps_to_polygons(torch.tensor([[300.0, 200.0, math.radians(30), 60.0, 30.0]]))[0].numpy()
    finger_a, finger_b = (corners[0] + corners[3]) / 2, (corners[1] + corners[2]) / 2  # opening-edge ends
    a, b = (np.array(back_project(*finger, 0.5, camera)) for finger in (finger_a, finger_b))
    direction = (b - a) / np.linalg.norm(b - a)
    assert abs(direction @ np.array([math.cos(grasp.yaw), math.sin(grasp.yaw), 0.0])) == pytest.approx(1.0)
    assert np.linalg.norm(b - a) == pytest.approx(grasp.opening_m, rel=1e-6)
    # the finger at larger image x is higher in the image (smaller v) for a counter-clockwise angle
    assert (b[1] - a[1]) * (b[0] - a[0]) < 0
    assert metric_grasp(Grasp(300.0, 200.0, -math.pi / 2, 60.0, 30.0, 1.0), depth, camera).yaw == pytest.approx(
        -math.pi / 2)  # yaw stays in [-π/2, π/2)
