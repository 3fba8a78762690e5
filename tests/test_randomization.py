"""Domain randomisation of the synthetic scenes (`effgrasp.synth.randomize`, ``generate_scenes(randomize=True)``):
deterministic by seed, every knob changes what it should, labels stay on the objects under camera and table
tilt, and the Jacquard reader reads the sensor depth with its inpainting.  Scenes are generated here."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pybullet
import pytest
import tifffile
import yaml

from effgrasp.synth.generate import generate_scenes
from effgrasp.synth.grasp_files import read_grasps
from effgrasp.synth.randomize import Randomization, draw
from effgrasp.synth.scene_gripper import SceneGripper
from effgrasp.synth.sensors import depth_jumps, range_factor, sensor_depth
from effgrasp.synth.world import Camera, Table, add_object, connect, render, reset_world

REPO = Path(__file__).resolve().parents[1]
RES = 160


def _hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return generate_scenes(tmp_path_factory.mktemp("random"), 3, res=RES, seed=21, randomize=True, progress=False)


def test_deterministic_by_seed_and_every_value_stored(scenes: list[Path], tmp_path: Path) -> None:
    again = generate_scenes(tmp_path / "again", 3, res=RES, seed=21, randomize=True, progress=False)
    other = generate_scenes(tmp_path / "other", 3, res=RES, seed=22, randomize=True, progress=False)
    first = _hashes(scenes[0].parent)
    assert len(first) == 18 and first == _hashes(again[0].parent)  # 6 files a scene, stereo depth included
    assert set(first.values()).isdisjoint(_hashes(other[0].parent).values())
    for directory in scenes:
        scene = json.loads((directory / "scene.json").read_text())
        drawn = scene["randomization"]
        assert set(drawn) == {"camera", "table", "objects", "distractors", "sensor", "rgb"}
        assert scene["table"] == drawn["table"]
        # every object carries the look drawn for it (its texture, tint, shine), in the drawn order
        looks = [record["look"] for record in scene["objects"] if not record.get("distractor")]
        assert looks and all(look in drawn["objects"]["looks"] for look in looks)
        camera = Camera.from_dict(scene["camera"])
        assert not camera.top_down and list(camera.principal_offset) == drawn["camera"]["principal_offset"]
        # the camera is where the drawn distance and tilt put it
        assert math.dist(camera.eye, camera.target) == pytest.approx(drawn["camera"]["distance"], rel=1e-9)


def test_fixed_camera_when_off(tmp_path: Path) -> None:
    (directory,) = generate_scenes(tmp_path, 1, res=RES, seed=21, progress=False)
    scene = json.loads((directory / "scene.json").read_text())
    assert "randomization" not in scene and "table" not in scene and "look_at" not in scene["camera"]
    assert not list(directory.glob("*stereo_depth.tiff"))


def test_config_node_mirrors_the_dataclass() -> None:
    node = yaml.safe_load((REPO / "conf" / "synth.yaml").read_text())
    assert node["randomize"] is False
    assert Randomization.from_dict(node["randomization"]) == Randomization()
    assert set(node["randomization"]) == set(Randomization().to_dict())
    with pytest.raises(TypeError, match="unknown randomization keys"):
        Randomization.from_dict({"fov": [1, 2]})


def _step_depth() -> np.ndarray:
    """A plane at 1 m with a 0.9 m box in the middle: one depth discontinuity around the box."""
    depth = np.full((120, 120), 1.0, dtype=np.float32)
    depth[40:80, 40:80] = 0.9
    return depth


SENSOR = {"sigma0": 0.001, "sigma2": 0.002, "quant_step2": 0.001, "edge_drop": 1.0, "edge_dilate_px": 1,
          "holes": 0, "hole_radius_px": 3.0, "edge_jump_m": 0.004, "edge_rel": 0.01}


def test_sensor_holes_at_discontinuities_and_random_holes() -> None:
    depth = _step_depth()
    noisy = sensor_depth(depth, SENSOR, np.random.default_rng(0))
    missing = noisy == 0
    edge = np.zeros(depth.shape, bool)
    edge[38:82, 38:82] = True
    edge[42:78, 42:78] = False  # the band within 2 px of the box outline
    assert missing[edge].mean() > 0.5 and not missing[~edge].any()
    holes = sensor_depth(depth, {**SENSOR, "edge_drop": 0.0, "holes": 10}, np.random.default_rng(0)) == 0
    assert 10 <= holes.sum() < 10 * math.pi * 3.5 ** 2
    flat = np.full((120, 120), 1.0, dtype=np.float32)
    assert not (sensor_depth(flat, SENSOR, np.random.default_rng(0)) == 0).any()  # no discontinuity, no holes


def test_sensor_noise_only_on_valid_pixels_grows_with_distance_and_is_quantised() -> None:
    rng = np.random.default_rng(1)
    spreads = []
    for z in (0.5, 2.0):
        depth = np.full((200, 200), z, dtype=np.float32)
        noisy = sensor_depth(depth, {**SENSOR, "quant_step2": 1e-6}, rng)
        assert (noisy > 0).all()
        spreads.append(float(np.std(noisy - z)))
        assert spreads[-1] == pytest.approx(SENSOR["sigma0"] + SENSOR["sigma2"] * z * z, rel=0.1)
    assert spreads[1] > 2 * spreads[0]
    noisy = sensor_depth(np.full((50, 50), 1.5, np.float32), SENSOR, rng).astype(np.float64)
    step = SENSOR["quant_step2"] * 1.5 ** 2
    assert np.allclose(noisy / step, np.round(noisy / step), atol=1e-2)


def test_scene_sensor_depth_against_perfect(scenes: list[Path]) -> None:
    checked = edges = 0
    for directory in scenes:
        prefix = directory / f"0_{directory.name}_"
        perfect = tifffile.imread(f"{prefix}perfect_depth.tiff")
        stereo = tifffile.imread(f"{prefix}stereo_depth.tiff")
        scene = json.loads((directory / "scene.json").read_text())
        if scene["randomization"]["sensor"]["kind"] == "clean":  # no sensor model: the perfect depth, as z or range
            expected = perfect
            if scene["randomization"]["sensor"]["depth_as"] == "range":
                expected = _ray_lengths(Camera.from_dict(scene["camera"]), perfect)
            np.testing.assert_allclose(stereo, expected, rtol=1e-5)
            continue
        checked += 1
        if scene["randomization"]["sensor"]["depth_as"] == "range":  # back to z through the camera's rays
            camera = Camera.from_dict(scene["camera"])
            stereo = stereo / range_factor(stereo.shape, camera.fx, camera.fy, camera.cx, camera.cy)
        valid = stereo > 0
        assert 0.0 < (~valid).mean() < 0.2 and np.isfinite(stereo).all()
        error = np.abs(stereo - perfect)[valid]
        assert np.median(error) > 1e-5 and np.percentile(error, 99) < 0.03
        # the mask outline where it is a depth discontinuity loses pixels far more often than the open table
        # (a thin object's outline is not: its few millimetres stay under the sensor's jump threshold)
        mask = cv2.imread(f"{prefix}mask.png", cv2.IMREAD_GRAYSCALE) > 0
        outline = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > cv2.erode(
            mask.astype(np.uint8), np.ones((3, 3), np.uint8))
        outline &= cv2.dilate(depth_jumps(perfect, scene["randomization"]["sensor"]).astype(np.uint8),
                              np.ones((3, 3), np.uint8)) > 0
        if outline.sum() >= 10:
            assert (~valid)[outline].mean() > 3 * (~valid)[~outline].mean()
            edges += 1
    assert checked >= 1 and edges >= 1


def test_reader_inpaints_the_sensor_depth(scenes: list[Path]) -> None:
    """The reader's stereo depth has no hole left, and its filled holes read close to the perfect depth."""
    from effgrasp.data.jacquard import JacquardDataset

    root = scenes[0].parent
    stereo = JacquardDataset(root, output_size=RES, modality="d", depth="stereo", cache=None)
    perfect = JacquardDataset(root, output_size=RES, modality="d", depth="perfect", cache=None)
    assert len(stereo) == 3
    checked = 0
    for index, directory in enumerate(sorted(scenes)):
        scene = json.loads((directory / "scene.json").read_text())
        if scene["randomization"]["sensor"]["depth_as"] == "range" or scene["randomization"]["sensor"]["kind"] == "clean":
            continue  # range and z differ by design; a clean sensor has no hole
        holes = tifffile.imread(directory / f"0_{directory.name}_stereo_depth.tiff") == 0
        filled, truth = stereo.read(index).depth, perfect.read(index).depth
        assert holes.any() and (filled > 0).all() and np.isfinite(filled).all()
        assert np.median(np.abs(filled - truth)[holes]) < 0.01
        assert np.median(np.abs(filled - truth)[~holes]) < 0.005
        checked += 1
    assert checked >= 1


def test_camera_scale_changes_object_size_in_pixels(tmp_path: Path) -> None:
    """Same seed, everything else equal: 3x the image scale gives 3x the object's side and the openings."""
    ranges = replace(Randomization(), objects=(1, 1), extent=(0.06, 0.06), distractors=(0, 0))
    sizes, openings = [], []
    for scale in (400.0, 1200.0):
        (directory,) = generate_scenes(tmp_path / str(scale), 1, res=300, seed=3, randomize=True, progress=False,
                                       randomization=replace(ranges, px_per_m=(scale, scale)))
        mask = cv2.imread(str(directory / f"0_{directory.name}_mask.png"), cv2.IMREAD_GRAYSCALE) > 0
        sizes.append(math.sqrt(mask.sum()))
        openings.append(float(np.median(read_grasps(directory / f"0_{directory.name}_grasps.txt")[:, 3])))
    assert sizes[1] / sizes[0] == pytest.approx(3.0, rel=0.2)
    assert openings[1] / openings[0] == pytest.approx(3.0, rel=0.25)


def test_scale_range_covers_cornell_and_jacquard_openings(tmp_path: Path) -> None:
    """At 300², scenes at the two ends of the drawn scale give openings from below Jacquard's 10th percentile
    (6 px) to beyond its 90th (53 px), with Cornell's median (25 px) between, measured on the written labels."""
    spans = []
    for scale in Randomization().px_per_m:
        ranges = replace(Randomization(), px_per_m=(scale, scale), tilt_deg=(0.0, 0.0), table_finite=0.0)
        directories = generate_scenes(tmp_path / str(scale), 2, res=300, seed=5, randomize=True, progress=False,
                                      randomization=ranges)
        openings = np.concatenate([read_grasps(d / f"0_{d.name}_grasps.txt")[:, 3] for d in directories])
        spans.append((float(openings.min()), float(openings.max())))
    assert spans[0][0] <= 6 and spans[1][1] >= 53 and spans[0][0] <= 25 <= spans[1][1]


def test_drawn_views_tables_and_sensors_cover_their_ranges() -> None:
    drawn = [draw(np.random.default_rng(i), Randomization(), 300) for i in range(200)]
    scales = np.array([d["camera"]["px_per_m"] for d in drawn])
    assert scales.min() < 250 and scales.max() > 1400
    tilts = np.array([d["camera"]["tilt_deg"] for d in drawn])
    assert tilts.min() >= 0.0 and tilts.max() <= 50.0 and (tilts > 40.0).any() and (tilts < 10.0).any()
    assert all(d["table"]["tilt_deg"] <= 2.0 for d in drawn)
    finite = [d["table"] for d in drawn if "size" in d["table"]]
    assert 0.55 < len(finite) / len(drawn) < 0.85  # table_finite = 0.7
    assert all(0.3 <= t["drop"] <= 1.5 for t in finite)
    kinds = {d["sensor"]["kind"] for d in drawn} | {d["sensor"]["depth_as"] for d in drawn}
    assert kinds == {"kinect", "stereo", "clean", "range", "z"}


def test_labels_on_objects_and_fingers_free_under_tilt(tmp_path: Path) -> None:
    """Camera 5° and table 2° off: grasp centres lie on the mask, and at both finger positions (2 px beyond
    the opening) the surface, measured from the tilted table, lies below the fingertips."""
    ranges = replace(Randomization(), tilt_deg=(5.0, 5.0), table_tilt_deg=(2.0, 2.0), distractors=(0, 0))
    directories = generate_scenes(tmp_path, 3, res=RES, seed=8, randomize=True, progress=False,
                                  randomization=ranges)
    for directory in directories:
        prefix = directory / f"0_{directory.name}_"
        scene = json.loads((directory / "scene.json").read_text())
        camera, table, gripper = (Camera.from_dict(scene["camera"]), Table.from_dict(scene["table"]),
                                  SceneGripper.from_dict(scene["gripper"]))
        depth = tifffile.imread(f"{prefix}perfect_depth.tiff")
        mask = cv2.imread(f"{prefix}mask.png", cv2.IMREAD_GRAYSCALE) > 0
        grasps = read_grasps(f"{prefix}grasps.txt")

        def height(points: np.ndarray, camera: Camera = camera, table: Table = table,
                   depth: np.ndarray = depth) -> np.ndarray:
            col = np.clip(np.rint(points[:, 0]).astype(int), 0, RES - 1)
            row = np.clip(np.rint(points[:, 1]).astype(int), 0, RES - 1)
            world = camera.back_project(col, row, depth[row, col])
            return (world - table.origin) @ table.rotation[:, 2]

        centres = grasps[:, :2]
        col, row = np.clip(np.rint(centres).astype(int), 0, RES - 1).T
        assert mask[row, col].mean() > 0.95
        direction = np.stack([np.cos(grasps[:, 2]), -np.sin(grasps[:, 2])], axis=1)
        tip = np.maximum(height(centres) - gripper.finger_depth, gripper.min_height)
        for sign in (-1.0, 1.0):
            finger = centres + sign * direction * (grasps[:, 3:4] / 2 + 2.0)
            assert (height(finger) < tip + 0.003).mean() > 0.9


def test_camera_projection_matches_the_renderer_with_tilt_and_principal_point() -> None:
    client, _ = connect()
    try:
        for camera in (Camera(), Camera(look_at=(0.03, -0.02, 0.0), principal_offset=(7.0, -5.0))):
            reset_world(client)
            box = add_object(client, dict(kind="box", half_extents=[0.005] * 3, mass=0.0, position=[0.05, 0.03, 0.2],
                                          orientation=[0, 0, 0, 1]))
            _, depth, segmentation = render(client, camera)
            rows, cols = np.nonzero(segmentation == box)
            u, v, z = camera.project(np.array([[0.05, 0.03, 0.205]]))[0]
            assert abs(cols.mean() - u) < 1.0 and abs(rows.mean() - v) < 1.0
            assert float(np.median(depth[rows, cols])) == pytest.approx(z, abs=1e-3)
            plane = camera.back_project(np.array(10), np.array(150), np.array(depth[150, 10]))
            assert abs(plane[2]) < 1e-4
    finally:
        pybullet.disconnect(client)


def test_unknown_randomization_key_is_a_config_error() -> None:
    from compose import compose_config

    from effgrasp.errors import ConfigError
    from effgrasp.synth.cli import synth

    with pytest.raises(ConfigError, match="unknown randomization keys"):
        synth(compose_config("synth", ["+randomization.foo=1", "scenes=1", "out=unused"]))


def test_randomised_training_data_records_no_single_pixel_scale(scenes: list[Path], tmp_path: Path) -> None:
    """Checkpoints trained on randomised scenes carry ``pixel_scale_m = None`` (they span scales on purpose, so
    ``rescale=auto`` must not resample to one scene's scale); fixed-camera scenes give eye_z / fx · crop / S."""
    from effgrasp.data.sample import data_pixel_scale

    assert data_pixel_scale({"root": str(scenes[0].parent), "output_size": 96}) is None
    (fixed,) = generate_scenes(tmp_path / "fixed", 1, res=RES, seed=21, progress=False)
    camera = json.loads((fixed / "scene.json").read_text())["camera"]
    expected = camera["eye"][2] / camera["fx"] * RES / 96
    assert data_pixel_scale({"root": str(fixed.parent), "output_size": 96}) == pytest.approx(expected)


# ------------------------------------------------------------------ structured-light sensor, range, oblique views
KINECT = {**SENSOR, "kind": "kinect", "edge_drop": 0.0, "holes": 0, "flying": 0.0, "kinect_noise_scale": 1.0,
          "projector_side": 1}


def test_projector_shadow_lies_beside_the_object_away_from_the_projector_with_the_geometric_width() -> None:
    """A 10 cm tall box (z 0.9 m) on a table at 1.0 m, fx = 500 px, baseline 7.5 cm: the projector sees the
    table again ``fx · b · (1/0.9 - 1/1.0)`` = 4.17 px beyond the box's edge on the side away from it."""
    from effgrasp.synth.sensors import projector_shadow

    depth = _step_depth()
    for side, shadowed_cols, lit_cols in ((1, slice(36, 40), slice(80, 90)), (-1, slice(80, 84), slice(30, 40))):
        shadow = projector_shadow(depth, 500.0, side)
        rows = slice(45, 75)
        assert shadow[rows, shadowed_cols].all()  # the 4 full columns of the 4.17 px shadow
        assert not shadow[rows, lit_cols].any() and not shadow[40:80, 40:80].any()  # the box itself is lit
        widths = shadow[rows].sum(axis=1)
        assert set(widths) <= {4, 5}
    assert not projector_shadow(np.full((20, 20), 0.8, np.float32), 500.0).any()


def test_kinect_axial_noise_and_disparity_steps_follow_nguyen() -> None:
    """σ_z = 1.2 mm + 1.9 mm (z - 0.4)² (Nguyen et al. 2012): 1.88 mm at 1 m, 4.86 mm at 2 m, then rounded to
    the 1/8-pixel disparity grid z² / (8 · 580 · 0.075) (2.9 mm at 1 m, 11.5 mm at 2 m): a spread of
    √(σ² + step²/12) while σ is above the step (1 m), and at most σ + step/2 beyond (2 m)."""
    rng = np.random.default_rng(4)
    spreads = []
    for z, sigma in ((1.0, 0.001884), (2.0, 0.004864)):
        noisy = sensor_depth(np.full((300, 300), z, np.float32), KINECT, rng, (500.0, 500.0, 149.5, 149.5))
        step = z * z / (8 * 580 * 0.075)
        spreads.append(float(np.std(noisy - z)))
        assert spreads[-1] <= sigma + step / 2
    assert spreads[0] == pytest.approx(math.sqrt(0.001884**2 + (1 / (8 * 580 * 0.075)) ** 2 / 12), rel=0.15)
    assert spreads[1] > 2.5 * spreads[0]
    step = 1.0 / (8 * 580 * 0.075)
    noisy = sensor_depth(np.full((50, 50), 1.0, np.float32), KINECT, rng, (500.0, 500.0, 24.5, 24.5))
    assert np.allclose(noisy / step, np.round(noisy / step), atol=0.05)


def _ray_lengths(camera: Camera, depth: np.ndarray) -> np.ndarray:
    """The oracle of range depth: the distance from the eye to each pixel's back-projected point ``(H, W)``."""
    v, u = np.mgrid[0:depth.shape[0], 0:depth.shape[1]]
    points = camera.back_project(u, v, depth.astype(np.float64))
    return np.linalg.norm(points - np.asarray(camera.eye), axis=-1)


@pytest.mark.parametrize("depth_as", ["z", "range"])
def test_a_clean_sensor_writes_the_perfect_depth_as_z_or_as_range(depth_as: str) -> None:
    """No sensor model: no noise, no hole; z is the perfect depth itself, range its ray lengths."""
    camera = Camera(width=64, height=48, fov_deg=60.0, look_at=(0.05, 0.0, 0.0))
    v, u = np.mgrid[0:48, 0:64]
    depth = (0.6 + 0.002 * u + 0.001 * v).astype(np.float32)  # a sloped surface, not a constant
    sensor = {**KINECT, "kind": "clean", "depth_as": depth_as}
    written = sensor_depth(depth, sensor, np.random.default_rng(0), (camera.fx, camera.fy, camera.cx, camera.cy))
    assert written.dtype == np.float32 and (written > 0).all()
    if depth_as == "z":
        assert np.array_equal(written, depth)
    else:
        np.testing.assert_allclose(written, _ray_lengths(camera, depth), rtol=1e-5)
        assert (written > depth).mean() > 0.99  # every off-axis ray is longer than its z


def test_range_depth_is_the_length_of_the_back_projected_ray() -> None:
    camera = Camera(width=64, height=48, fov_deg=60.0)
    depth = np.full((48, 64), 0.7, np.float32)
    sensor = {**KINECT, "kind": "stereo", "sigma0": 0.0, "sigma2": 0.0, "quant_step2": 1e-9, "depth_as": "range"}
    written = sensor_depth(depth, sensor, np.random.default_rng(0), (camera.fx, camera.fy, camera.cx, camera.cy))
    v, u = np.mgrid[0:48, 0:64]
    points = camera.back_project(u, v, depth.astype(np.float64))  # world points; eye is the ray origin
    expected = np.linalg.norm(points - np.asarray(camera.eye), axis=-1)
    np.testing.assert_allclose(written, expected, rtol=1e-5)
    assert written[24, 32] == pytest.approx(0.7, rel=1e-3) and written[0, 0] > 0.8


def _table_plane_hits(camera: Camera, table: Table, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Each pixel's ray against the table plane (an independent ray-plane intersection): the z-distance of
    the hit ``(H, W)`` and whether it falls on the finite table's top ``(H, W)``."""
    v, u = np.mgrid[0:shape[0], 0:shape[1]]
    eye = np.asarray(camera.eye)
    rays = camera.back_project(u, v, np.ones(shape)) - eye  # camera-frame z = 1
    normal = table.rotation[:, 2]
    t = ((table.origin - eye) @ normal) / (rays @ normal)
    local = (eye + rays * t[..., None] - table.origin) @ table.rotation
    inside = (np.abs(local[..., 0] - table.offset[0]) <= table.size[0] / 2) & (
        np.abs(local[..., 1] - table.offset[1]) <= table.size[1] / 2)
    return t, inside & (t > 0)


def test_oblique_finite_table_depth_edges_floor_and_labels(tmp_path: Path) -> None:
    """45° views of a finite table over a floor: the perfect depth is the table plane's depth on the table, the
    floor's beyond its edges; grasp centres lie on the objects, both fingers are free, and each label's opening
    back-projected at the object is within the gripper's."""
    ranges = replace(Randomization(), tilt_deg=(45.0, 45.0), table_finite=1.0, wall=0.0, floor_clutter=(0, 0),
                     table_size=(0.3, 0.4), distractors=(0, 0), px_per_m=(500.0, 700.0))
    directories = generate_scenes(tmp_path, 3, res=RES, seed=12, randomize=True, progress=False,
                                  randomization=ranges)
    edges_seen = 0
    for directory in directories:
        prefix = directory / f"0_{directory.name}_"
        scene = json.loads((directory / "scene.json").read_text())
        camera, table, gripper = (Camera.from_dict(scene["camera"]), Table.from_dict(scene["table"]),
                                  SceneGripper.from_dict(scene["gripper"]))
        assert table.finite and scene["randomization"]["camera"]["tilt_deg"] == 45.0
        depth = tifffile.imread(f"{prefix}perfect_depth.tiff").astype(np.float64)
        mask = cv2.imread(f"{prefix}mask.png", cv2.IMREAD_GRAYSCALE) > 0
        near_objects = cv2.dilate(mask.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
        plane_z, on_table = _table_plane_hits(camera, table, depth.shape)
        border = cv2.dilate((on_table != cv2.erode(on_table.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool))
                            .astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
        table_px = on_table & ~near_objects & ~border
        # (TinyRenderer interpolates depth across large triangles: within 1 % on the slab, 2 % on the floor)
        assert (np.abs(depth - plane_z)[table_px] < 0.01 * plane_z[table_px]).mean() > 0.97
        beyond = ~on_table & ~border & ~near_objects
        if beyond.any():
            edges_seen += 1
            floor = Table(height=table.height - table.drop)
            floor_z, _ = _table_plane_hits(camera, replace(floor, size=(1e6, 1e6)), depth.shape)
            visible = beyond & (floor_z < camera.far - 0.1)
            # the rest: the slab's front face, seen below the near edge
            assert (np.abs(depth - floor_z)[visible] < 0.02 * floor_z[visible]).mean() > 0.9
            # beyond the table's plane (the slab's 4 cm front face included)
            assert (depth[visible] > plane_z[visible]).mean() > 0.99
        grasps = read_grasps(f"{prefix}grasps.txt")
        assert len(grasps)
        col, row = np.clip(np.rint(grasps[:, :2]).astype(int), 0, RES - 1).T
        near_mask = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        assert near_mask[row, col].mean() > 0.98  # within a pixel of the object (thin parts, seen at 45°)
        direction = np.stack([np.cos(grasps[:, 2]), -np.sin(grasps[:, 2])], axis=1)
        ends = [grasps[:, :2] + sign * direction * grasps[:, 3:4] / 2 for sign in (-1.0, 1.0)]
        surface = depth[row, col]
        world = [camera.back_project(e[:, 0], e[:, 1], surface) for e in ends]
        opening = np.linalg.norm(world[0] - world[1], axis=1)
        assert np.median(opening) <= gripper.max_opening + 2 * gripper.clearance
        assert (opening <= 1.15 * (gripper.max_opening + 2 * gripper.clearance)).mean() > 0.95
    assert edges_seen >= 1
