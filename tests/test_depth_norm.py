"""The network input (blobFromImage colour, the depth formula) and the depth channel's normalisation
(``effgrasp.data.depth_norm``), checked on analytic scenes: a table plane seen through a pinhole camera at any
tilt, built by intersecting each pixel's ray with the plane in 3-D."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from effgrasp.data.depth_norm import (
    BACKGROUND_RISE,
    background_mask,
    normalise_depth,
    table_plane,
    table_relative,
)
from effgrasp.data.sample import network_input


def ray_directions(side: int, fov_deg: float) -> np.ndarray:
    """``(side, side, 3)`` camera-frame rays (OpenCV frame, z = 1) of a square pinhole camera."""
    focal = side / (2.0 * math.tan(math.radians(fov_deg) / 2.0))
    centre = (side - 1) / 2.0
    v, u = np.mgrid[0:side, 0:side].astype(np.float64)
    return np.stack([(u - centre) / focal, (v - centre) / focal, np.ones_like(u)], axis=-1)


def plane_depth(side: int, fov_deg: float, tilt_deg: float, azimuth_deg: float, distance: float,
                height: float = 0.0, euclidean: bool = False) -> np.ndarray:
    """Depth ``(side, side)`` of the plane ``n · p = distance - height`` (``n`` tilted ``tilt_deg`` off the
    optical axis toward ``azimuth_deg``): z-distance, or the Euclidean range along the ray."""
    tilt, azimuth = math.radians(tilt_deg), math.radians(azimuth_deg)
    normal = np.array([math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth), math.cos(tilt)])
    rays = ray_directions(side, fov_deg)
    scale = (distance - height) / (rays @ normal)  # ray parameter t at the plane; z = t since ray z = 1
    points = rays * scale[..., None]
    return (np.linalg.norm(points, axis=-1) if euclidean else points[..., 2]).astype(np.float32)


@pytest.mark.parametrize("tilt", [0.0, 20.0, 35.0, 50.0])
@pytest.mark.parametrize("azimuth", [0.0, 90.0, 215.0])
def test_the_bare_tilted_table_reads_zero_everywhere(tilt: float, azimuth: float) -> None:
    depth = plane_depth(224, 55.0, tilt, azimuth, 0.8)
    relative = table_relative(depth)
    assert np.abs(relative).max() < 1e-3, np.abs(relative).max()
    # the paper's normalisation does not: the same view spans tens of centimetres once tilted
    if tilt >= 35.0:
        assert np.ptp(normalise_depth(depth, depth_norm="mean")) > 0.2


def test_an_object_reads_its_depth_below_the_table_and_the_floor_beyond_the_edge_reads_zero() -> None:
    """A 4 cm slab (48 px square) on a 40° tilted table whose far part (top rows) is a floor 0.6 m lower."""
    side = 224
    table = plane_depth(side, 55.0, 40.0, 90.0, 0.8)
    slab = plane_depth(side, 55.0, 40.0, 90.0, 0.8, height=0.04)
    floor = plane_depth(side, 55.0, 40.0, 90.0, 0.8, height=-0.6)
    depth = table.copy()
    depth[100:148, 90:138] = slab[100:148, 90:138]
    depth[:40] = floor[:40]
    relative = table_relative(depth)
    expected_object = slab[100:148, 90:138] - table[100:148, 90:138]  # the oracle: the analytic planes
    np.testing.assert_allclose(relative[100:148, 90:138], expected_object, atol=2e-3)
    assert expected_object.max() < -0.03
    outside = np.ones(depth.shape, bool)
    outside[96:152, 86:142] = False
    assert np.abs(relative[outside]).max() < 2e-3  # table and floor alike


def test_range_depth_leaves_only_a_small_bowl() -> None:
    """Depth written as Euclidean range (Cornell's) bends a flat table into a bowl that no plane follows; the
    closing removes all of it but its bias where the bowl is convex: measured 3.1 cm at most for a 55° view
    tilted 30° at 0.8 m, 30 cm of raw depth span."""
    depth = plane_depth(224, 55.0, 30.0, 0.0, 0.8, euclidean=True)
    relative = table_relative(depth)
    assert np.abs(relative).max() < 0.035
    assert np.median(np.abs(relative)) < 0.01
    assert np.ptp(depth) > 0.3


def test_network_input_uses_the_chosen_normalisation_and_checks_the_name() -> None:
    depth = plane_depth(64, 55.0, 45.0, 30.0, 0.7)
    table = network_input(None, depth, "d", depth_norm="table")
    mean = network_input(None, depth, "d")
    np.testing.assert_allclose(table[0], np.clip(table_relative(depth), -1, 1))
    np.testing.assert_allclose(mean[0], np.clip(depth - depth.mean(), -1, 1), atol=1e-6)
    with pytest.raises(ValueError, match="depth_norm must be one of"):
        network_input(None, depth, "d", depth_norm="plane")


def _slab_scene(side: int = 224) -> tuple[np.ndarray, np.ndarray]:
    """A 4 cm slab (48 px square) on a 35° tilted table: the depth and its analytic table-relative reading."""
    table = plane_depth(side, 55.0, 35.0, 60.0, 0.8)
    slab = plane_depth(side, 55.0, 35.0, 60.0, 0.8, height=0.04)
    depth, expected = table.copy(), np.zeros(table.shape, np.float32)
    depth[100:148, 90:138] = slab[100:148, 90:138]
    expected[100:148, 90:138] = slab[100:148, 90:138] - table[100:148, 90:138]
    return depth, expected


def _holed(depth: np.ndarray) -> np.ndarray:
    """``depth`` with a sensor's holes: a 16 px zero block and a NaN strip on the table, a zero hole inside the
    slab, and 2 % scattered zero pixels."""
    holed = depth.copy()
    holed[20:36, 20:36] = 0.0
    holed[60:64, 150:190] = np.nan
    holed[118:126, 108:116] = 0.0
    scattered = np.random.default_rng(0).random(depth.shape) < 0.02
    holed[scattered] = 0.0
    return holed


def test_holes_read_what_surrounds_them_under_the_table_normalisation() -> None:
    """A zero hole on the table reads ≈ 0 (it read -0.8 m, an 80 cm object, before), a NaN hole too (it
    passed through as NaN), a hole in the slab reads the slab's height; the oracle is the analytic planes."""
    depth, expected = _slab_scene()
    relative = table_relative(_holed(depth))
    assert np.isfinite(relative).all()
    rim = np.zeros(depth.shape, bool)
    rim[96:152, 86:142] = True
    rim[104:144, 94:134] = False  # the slab's outline ± 4 px, where the closing is not exact anyway
    np.testing.assert_allclose(relative[~rim], expected[~rim], atol=3e-3)
    assert np.abs(relative[20:36, 20:36]).max() < 3e-3 and np.abs(relative[60:64, 150:190]).max() < 3e-3
    np.testing.assert_allclose(relative[118:126, 108:116], expected[118:126, 108:116], atol=3e-3)
    assert expected[118:126, 108:116].max() < -0.03


def test_holes_read_what_surrounds_them_under_the_mean_normalisation() -> None:
    """``mean``: the holes neither drag the mean (zeros pulled it toward the camera) nor pass NaN on; the oracle
    is the same map without holes."""
    depth, _ = _slab_scene()
    holed = _holed(depth)
    out = normalise_depth(holed, depth_norm="mean")
    truth = np.clip(depth - depth.mean(), -1.0, 1.0)
    assert np.isfinite(out).all()
    assert abs(float(out.mean()) - float(truth.mean())) < 1e-3
    for block in (np.s_[20:36, 20:36], np.s_[60:64, 150:190], np.s_[118:126, 108:116]):
        np.testing.assert_allclose(out[block], truth[block], atol=3e-3)
    np.testing.assert_allclose(network_input(None, holed, "d")[0], out)


@pytest.mark.parametrize("hole", [0.0, np.nan, -1.0])
@pytest.mark.parametrize("depth_norm", ["mean", "table", "table_bg"])
def test_a_map_of_holes_reads_zero_and_a_tiny_map_fits(hole: float, depth_norm: str) -> None:
    assert np.array_equal(normalise_depth(np.full((8, 8), hole, np.float32), depth_norm=depth_norm),
                          np.zeros((8, 8), np.float32))
    clean = plane_depth(8, 55.0, 30.0, 0.0, 0.8)
    holed = clean.copy()
    holed[2, 3] = hole
    np.testing.assert_allclose(normalise_depth(holed, depth_norm=depth_norm),
                               normalise_depth(clean, depth_norm=depth_norm), atol=3e-3)


def test_init_from_takes_the_checkpoints_depth_norm_unless_given(tmp_path) -> None:
    """A fine-tune of a ``table`` checkpoint normalises as its weights expect; the command line still wins."""
    import torch
    from omegaconf import OmegaConf

    from effgrasp.finetune import init_config

    checkpoint = tmp_path / "table.ckpt"
    torch.save({"state_dict": {}, "effgrasp": {"data": {"modality": "d", "depth_norm": "table"},
                                               "model": {"_target_": "x.Net", "in_channels": 1}}}, checkpoint)
    old = tmp_path / "old.ckpt"
    torch.save({"state_dict": {}, "effgrasp": {"data": {"modality": "d"}, "model": {"_target_": "x.Net"}}}, old)
    cfg = OmegaConf.create({"init_from": str(checkpoint), "data": {"modality": "d", "depth_norm": "mean"},
                            "model": {"_target_": "y.Net"}})
    assert init_config(cfg, []).data.depth_norm == "table"
    assert init_config(cfg, ["data.depth_norm=mean"]).data.depth_norm == "mean"
    cfg.init_from = str(old)
    cfg.data.depth_norm = "table"
    assert init_config(cfg, []).data.depth_norm == "mean"  # a checkpoint from before depth_norm: mean


# ------------------------------------------------------------------ table_bg: what does not rest on the table

TABLE_EDGE_X, WALL_X, FLOOR_Z = 0.70, 0.85, -0.70  # metres, world frame: table top z = 0 for x <= its edge
BOX = ((0.62, 0.70), (-0.06, 0.06), (0.0, 0.09))  # a 9 cm box standing at the table's edge (x, y, z ranges)


def _camera_rays(side: int = 224, fov_deg: float = 55.0) -> tuple[np.ndarray, np.ndarray]:
    """A pinhole camera 0.75 m above the table looking at (0.45, 0, 0): its centre and ``(side, side, 3)`` world
    rays scaled so that each ray's camera-z component is 1 (so a ray parameter is the z-depth)."""
    centre = np.array([0.0, 0.0, 0.75])
    forward = np.array([0.45, 0.0, 0.0]) - centre
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    camera = ray_directions(side, fov_deg)  # OpenCV frame: x right, y down, z forward, z = 1
    return centre, camera[..., :1] * right + camera[..., 1:2] * down + camera[..., 2:] * forward


def _hit(t: np.ndarray, valid: np.ndarray) -> np.ndarray:
    return np.where(valid & (t > 0), t, np.inf)


def _wall_scene(box: bool = True) -> dict[str, np.ndarray]:
    """Ray-cast z-depth ``(224, 224)`` of a finite table, a floor 0.7 m below it beyond its edge, a wall 15 cm
    behind the edge (rising to 2 m), and (``box``) the box at the edge; with masks of what each pixel sees and
    the table plane's own depth at every pixel (the oracle of ``depth - surface``)."""
    centre, rays = _camera_rays()
    dx, dz = rays[..., 0], rays[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_plane = -centre[2] / dz  # the table plane z = 0, unbounded
        x_plane = centre[0] + t_plane * dx
        t_floor = (FLOOR_Z - centre[2]) / dz
        x_floor = centre[0] + t_floor * dx
        t_wall = (WALL_X - centre[0]) / dx
        z_wall = centre[2] + t_wall * dz
        low = np.array([r[0] for r in BOX]) - centre
        high = np.array([r[1] for r in BOX]) - centre
        near = np.minimum(low / rays, high / rays).max(axis=-1)
        far = np.maximum(low / rays, high / rays).min(axis=-1)
    hits = {
        "table": _hit(t_plane, x_plane <= TABLE_EDGE_X),
        "floor": _hit(t_floor, (x_floor > TABLE_EDGE_X) & (x_floor < WALL_X)),
        "wall": _hit(t_wall, (z_wall >= FLOOR_Z) & (z_wall <= 2.0)),
        "box": _hit(near, (near <= far) & box),
    }
    depth = np.minimum.reduce(list(hits.values()))
    assert np.isfinite(depth).all()
    seen = {name: t == depth for name, t in hits.items()}
    return {"depth": depth.astype(np.float32), "plane": t_plane, **seen}


def test_a_wall_behind_a_finite_table_reads_as_background_and_the_box_at_its_edge_is_kept() -> None:
    """Under ``table`` the wall's part above the table level reads as an object tens of centimetres tall across
    the top of the image (the band a net grasps at on Cornell) and the box at the edge reads too tall; under
    ``table_bg`` the wall reads as the table, while the box standing at the table's edge keeps its analytic
    reading (box depth minus the table plane's depth along the same ray) and the bare table stays ≈ 0."""
    scene = _wall_scene()
    depth, plane = scene["depth"], scene["plane"]
    wall_above_table = scene["wall"] & (plane - depth > 0.05)
    assert wall_above_table[0].all() and wall_above_table.sum() > 2000  # a band across the top border
    assert scene["box"].sum() > 300 and not scene["box"][0].any()
    table = table_relative(depth)
    assert table[wall_above_table].min() < -0.25  # the bug: a 25+ cm "object" along the border

    relative = table_relative(depth, background=True)
    on_wall = np.abs(relative[scene["wall"]])
    assert on_wall.max() < BACKGROUND_RISE  # the wall's foot, under the rise a surface needs to be raised,
    assert (on_wall > 2e-3).mean() < 0.02  # is one image row; the rest of the wall reads as the table
    inner = cv2.erode(scene["box"].astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)  # off its outline
    oracle = (depth - plane)[inner]
    np.testing.assert_allclose(relative[inner], oracle, atol=3e-3)
    assert oracle.min() < -0.07
    # under table the wall's foot below the table level (farther than the plane) lifts the closing around the box
    assert (table[inner] - oracle).min() < -0.05
    near_box = cv2.dilate(scene["box"].astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    bare = scene["table"] & ~near_box & (np.arange(224)[:, None] > 120)
    assert np.abs(relative[bare]).max() < 2e-3
    # the same scene without a wall's height at the border: nothing is dropped
    assert not background_mask(depth, table_plane(depth))[scene["box"]].any()
    assert normalise_depth(depth, depth_norm="table_bg").max() <= 1.0


def test_a_tabletop_object_cut_by_the_image_border_is_kept() -> None:
    """A 10 cm slab running off the left border (the crop cuts it) is lower than ``BACKGROUND_HEIGHT``: kept;
    the same slab 45 cm tall (a shelf at the border) goes to the background; scenes with no such surface read
    as under ``table`` (within a millimetre: the plane fit's own error, clamped)."""
    side = 224
    table = plane_depth(side, 55.0, 35.0, 60.0, 0.8)
    for height, dropped in ((0.10, False), (0.45, True)):
        top = plane_depth(side, 55.0, 35.0, 60.0, 0.8, height=height)
        depth = table.copy()
        depth[90:150, :50] = top[90:150, :50]
        relative = table_relative(depth, background=True)
        expected = top[96:144, :40] - table[96:144, :40]
        if dropped:
            assert np.abs(relative[96:144, :40]).max() < 3e-3, np.abs(relative[96:144, :40]).max()
        else:
            np.testing.assert_allclose(relative[96:144, :40], expected, atol=3e-3)
    for depth in (_slab_scene()[0], plane_depth(side, 55.0, 40.0, 90.0, 0.8)):
        np.testing.assert_allclose(table_relative(depth, background=True), table_relative(depth), atol=1e-3)
        np.testing.assert_allclose(normalise_depth(depth, depth_norm="table_bg"),
                                   normalise_depth(depth, depth_norm="table"), atol=1e-3)


def test_network_input_matches_blob_from_image_and_the_depth_formula() -> None:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (300, 300, 3), dtype=np.uint8)
    depth = (0.8 + 0.5 * rng.random((300, 300))).astype(np.float32)
    image = network_input(rgb, depth, "rgbd")
    assert image.shape == (4, 300, 300) and image.dtype == np.float32 and image.flags.c_contiguous
    mean = rgb.mean()
    reference_rgb = cv2.dnn.blobFromImage(rgb, 1 / 255, mean=(mean,) * 3)[0]
    np.testing.assert_allclose(image[1:], reference_rgb, atol=1e-5)
    np.testing.assert_allclose(image[0], np.clip(depth - depth.mean(), -1, 1), atol=1e-6)
    np.testing.assert_array_equal(network_input(rgb, None, "rgb"), image[1:])
    np.testing.assert_array_equal(network_input(None, depth, "d"), image[:1])
