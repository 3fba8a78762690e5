"""The detector API (effgrasp/detector.py): metric grasps on synthetic scenes (the hand-worked camera geometry
is in test_camera.py), the scale-aware crop, `detect` on numpy = `effgrasp-predict` on files, and one-line errors.

The checkpoint comes from a tiny training run on bar scenes the module generates (no shared data needed).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile
import torch
from compose import compose_config

from effgrasp.camera import metric_grasp, parse_intrinsics
from effgrasp.data.jacquard import jacquard_polygons
from effgrasp.data.labels import read_jacquard_grasps
from effgrasp.detector import GraspDetector
from effgrasp.errors import InputError
from effgrasp.frames import as_depth
from effgrasp.geometry import Grasp, polygons_to_grasps
from effgrasp.predict import predict

SIZE = 64  # network input of the tiny checkpoint


def tiny_checkpoint(tmp: Path, scenes: Path) -> Path:
    """Train ``effgrasp_lite`` for 1 epoch of 2 batches on ``scenes``; returns last.ckpt."""
    from effgrasp.train import train

    cfg = compose_config("train", [
        "data=synthetic", f"data.root={scenes}", "data.test_root=null", "model=effgrasp_lite",
        f"data.output_size={SIZE}", "data.batch_size=2", "trainer.max_epochs=1", "++trainer.limit_train_batches=2",
        "++trainer.limit_val_batches=1", "~callbacks.progress_bar", "trainer.enable_progress_bar=false",
        "trainer.enable_model_summary=false", "test=false"], tmp / "run")
    train(cfg)
    return tmp / "run" / "checkpoints" / "last.ckpt"


def bar_scenes(out: Path, count: int = 6, res: int = 128) -> list[Path]:
    """Synthetic scenes of one bar each (known box geometry and pose), default camera."""
    from effgrasp.synth.generate import generate_scenes

    return generate_scenes(out, count, res=res, seed=3, shape="bar", progress=False)


def scene_arrays(directory: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """RGB (uint8 RGB), depth (float metres), ground-truth polygons and scene.json of a scene folder."""
    prefix = next(directory.glob("*_RGB.png")).name[:-len("RGB.png")]
    rgb = cv2.cvtColor(cv2.imread(str(directory / f"{prefix}RGB.png")), cv2.COLOR_BGR2RGB)
    depth = tifffile.imread(directory / f"{prefix}perfect_depth.tiff")
    polygons = jacquard_polygons(read_jacquard_grasps(directory / f"{prefix}grasps.txt")[0])
    return rgb, depth, polygons, json.loads((directory / "scene.json").read_text())


def quaternion_matrix(q: list[float]) -> np.ndarray:
    """(3, 3) rotation of a pybullet quaternion ``(x, y, z, w)``."""
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def camera_to_world(point: tuple[float, float, float], eye: list[float]) -> np.ndarray:
    """The synthetic top-down camera (image up = world +y): camera x = world x, y = -world y, z = -world z."""
    x, y, z = point
    return np.array([eye[0] + x, eye[1] - y, eye[2] - z])


def box_distance(point: np.ndarray, centre: list[float], orientation: list[float], half: list[float]) -> float:
    """Unsigned distance (m) of a world point to the surface of an oriented box."""
    local = quaternion_matrix(orientation).T @ (point - np.asarray(centre))
    outside = np.maximum(np.abs(local) - np.asarray(half), 0.0)
    if outside.any():
        return float(np.linalg.norm(outside))
    return float(np.min(np.asarray(half) - np.abs(local)))


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("detector")
    scenes = bar_scenes(tmp / "bars")
    ckpt = tiny_checkpoint(tmp, tmp / "bars")
    return {"tmp": tmp, "scenes": scenes, "ckpt": ckpt}


# ----------------------------------------------------------------------------------------------- scenes


def test_ground_truth_centres_land_on_the_object_and_yaw_crosses_the_bar(setup):
    """scene.json's camera + depth back-project every ground-truth centre onto the bar (≤ 5 mm from its
    surface), and the yaw, taken to the world, crosses the bar's long axis (pins the sign on images)."""
    crossing_checked = 0
    for directory in setup["scenes"]:
        _, depth, polygons, scene = scene_arrays(directory)
        camera, bar = scene["camera"], scene["objects"][0]
        rows = polygons_to_grasps(torch.from_numpy(polygons.astype(np.float64))).numpy()
        axis = quaternion_matrix(bar["orientation"])[:, 0]  # the bar's long (local x) axis, world frame
        discriminative = abs(math.sin(2 * math.atan2(axis[1], axis[0]))) > 0.5  # a flipped sign would fail
        dots = []
        for cx, cy, angle, length, jaw in rows:
            grasp = metric_grasp(Grasp(cx, cy, angle, length, jaw, 1.0), depth, parse_intrinsics(camera), radius=1)
            world = camera_to_world(grasp.position_m, camera["eye"])
            assert box_distance(world, bar["position"], bar["orientation"], bar["half_extents"]) <= 0.005
            opening_world = np.array([math.cos(grasp.yaw), -math.sin(grasp.yaw), 0.0])
            dots.append(abs(opening_world @ axis) / np.linalg.norm(axis[:2]))
        assert np.median(dots) < 0.5, (directory, np.median(dots))
        crossing_checked += discriminative
    assert crossing_checked >= 2


# ----------------------------------------------------------------------------------------------- detector


# The generator's default camera (`effgrasp.synth.generate.generate_scenes`): 0.4 m of the table seen from
# 0.6 m, on 128 px images here, which the tiny checkpoint resizes to SIZE px.
VIEW_M, TABLE_M, RES = 0.4, 0.6, 128


def zoomed_frame(rgb: np.ndarray, depth: np.ndarray, camera: dict) -> tuple[np.ndarray, np.ndarray, dict]:
    """The centre half of a frame magnified 2× (a closer view at the same distance): (rgb, depth, camera).

    Pixel ``u`` of the centre ``[q, q + RES/2)`` (q = RES/4) lands at ``2 (u - q) + 0.5`` (pixel centres),
    so ``fx`` doubles and ``cx → 2 (cx - q) + 0.5``.
    """
    q = RES // 4
    rgb2 = cv2.resize(rgb[q:q + RES // 2, q:q + RES // 2], (RES, RES), interpolation=cv2.INTER_LINEAR)
    depth2 = cv2.resize(depth[q:q + RES // 2, q:q + RES // 2], (RES, RES), interpolation=cv2.INTER_NEAREST)
    zoom = {"fx": 2 * camera["fx"], "fy": 2 * camera["fy"], "cx": 2 * (camera["cx"] - q) + 0.5,
            "cy": 2 * (camera["cy"] - q) + 0.5}
    return rgb2, depth2, zoom


def test_checkpoint_records_pixel_scale_and_auto_crop(setup):
    """Hand-worked: 0.4 m over 128 px resized to 64 px is 6.25 mm per network pixel; an image from the training
    camera is used whole; the same scene with 64 px more all round (a wider view) is cropped back to 128 px and
    gives the original grasps shifted by 64 px; a view magnified 2× needs a 256 px crop (padded)."""
    detector = GraspDetector.from_checkpoint(setup["ckpt"], threshold=-10)
    assert detector.pixel_scale_m == pytest.approx(VIEW_M / SIZE)
    rgb, depth, _, scene = scene_arrays(setup["scenes"][0])
    camera = scene["camera"]
    assert detector.infer_batch([rgb], [depth], k=3, intrinsics=camera)[0].crop_size == pytest.approx(RES, rel=0.02)
    pad = 64
    wide_rgb = cv2.copyMakeBorder(rgb, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
    wide_depth = cv2.copyMakeBorder(depth, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
    wide = {"fx": camera["fx"], "fy": camera["fy"], "cx": camera["cx"] + pad, "cy": camera["cy"] + pad}
    found = detector.infer_batch([wide_rgb], [wide_depth], k=3, intrinsics=wide)[0]
    assert found.crop_size == pytest.approx(RES, rel=0.02)
    original = detector.detect(rgb, depth, k=3, intrinsics=camera)
    assert len(found.grasps) == len(original) == 3
    assert np.allclose([(g.cx, g.cy) for g in found.grasps], [(g.cx + pad, g.cy + pad) for g in original], atol=3.0)
    assert all(g.position_m is not None and 0.5 < g.position_m[2] <= TABLE_M + 0.01 for g in found.grasps)
    off = GraspDetector.from_checkpoint(setup["ckpt"], threshold=-10, rescale="off")
    assert off.infer_batch([wide_rgb], [wide_depth], k=1, intrinsics=wide)[0].crop_size == RES + 2 * pad
    zoom = zoomed_frame(rgb, depth, camera)
    assert detector.infer_batch([zoom[0]], [zoom[1]], k=1, intrinsics=zoom[2])[0].crop_size == pytest.approx(
        2 * RES, rel=0.03)


@pytest.mark.parametrize("how", ["rescale=auto on a close view", "crop_size larger than the image"])
def test_grasps_in_the_padded_border_get_no_position(setup, how):
    """The network sees a replicated border around the image; the grasps it finds there lie outside the image
    (on every side) and get ``position_m=None``; those whose depth window touches the image get the table's
    depth (0.6 m, the bar's top a little nearer). No frame aborts."""
    rgb, depth, _, scene = scene_arrays(setup["scenes"][0])
    if how.startswith("rescale"):
        rgb, depth, camera = zoomed_frame(rgb, depth, scene["camera"])
        detector = GraspDetector.from_checkpoint(setup["ckpt"], threshold=-10)
    else:
        camera = scene["camera"]
        detector = GraspDetector.from_checkpoint(setup["ckpt"], threshold=-10, crop_size=3 * RES)
    grasps = detector.detect(rgb, depth, k=30, intrinsics=camera)
    # the radius-3 window of round(c) overlaps [0, RES) exactly when c is in [-3.5, RES + 2.5)
    touches = [-3.5 <= g.cx < RES + 2.5 and -3.5 <= g.cy < RES + 2.5 for g in grasps]
    assert any(min(g.cx, g.cy) < -4 for g in grasps) and any(max(g.cx, g.cy) > RES + 3 for g in grasps)
    for grasp, inside in zip(grasps, touches, strict=True):
        assert (grasp.position_m is not None) == inside, grasp
        if inside:
            assert TABLE_M - 0.1 < grasp.position_m[2] <= TABLE_M + 0.01, grasp


def test_predict_metric_fields_follow_the_pinhole_model(setup, tmp_path, capsys):
    """uint16 millimetres from a 'driver' (with holes) and a camera file, through effgrasp-predict: every
    record's metric fields equal the pinhole model computed here from the raw PNG with numpy — Z the median
    of the valid millimetres / 1000 in the 7×7 window, position ``Z K⁻¹ (u, v, 1)``, the opening the distance
    of the two finger ends back-projected at Z, yaw = -angle wrapped to [-90°, 90°)."""
    rgb, depth, _, scene = scene_arrays(setup["scenes"][1])
    depth_mm = np.round(depth * 1000).astype(np.uint16)
    depth_mm[:3, :3] = 0  # a few holes, as drivers report them
    cv2.imwrite(str(tmp_path / "frame_rgb.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(tmp_path / "frame_depth.png"), depth_mm)
    fx, fy, cx, cy = (scene["camera"][key] for key in ("fx", "fy", "cx", "cy"))
    (tmp_path / "camera.json").write_text(json.dumps({"fx": fx, "fy": fy, "cx": cx, "cy": cy}))
    cfg = compose_config("predict", [f"ckpt_path={setup['ckpt']}", f"rgb={tmp_path / 'frame_rgb.png'}",
                                     f"depth={tmp_path / 'frame_depth.png'}", "depth_scale=0.001",
                                     f"camera={tmp_path / 'camera.json'}", f"out={tmp_path / 'out'}", "k=3",
                                     "threshold=-10"], tmp_path)
    records = predict(cfg)
    assert json.loads(capsys.readouterr().out) == json.loads(json.dumps(records))
    raw = cv2.imread(str(tmp_path / "frame_depth.png"), cv2.IMREAD_UNCHANGED).astype(np.float64) / 1000
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    assert len(records) == 3
    for record in records:
        col, row = round(record["cx"]), round(record["cy"])
        window = raw[max(row - 3, 0):row + 4, max(col - 3, 0):col + 4]
        z = np.median(window[window > 0])
        assert record["position_m"] == pytest.approx(z * np.linalg.solve(K, [record["cx"], record["cy"], 1.0]),
                                                     abs=1e-6)
        a = math.radians(record["angle_deg"])
        half = record["length_px"] / 2 * np.array([math.cos(a), -math.sin(a)])  # image x right, y down
        ends = [z * np.linalg.solve(K, [record["cx"] + s * half[0], record["cy"] + s * half[1], 1.0])
                for s in (-1, 1)]
        assert record["opening_m"] == pytest.approx(np.linalg.norm(ends[1] - ends[0]), rel=1e-6)
        assert record["yaw_deg"] == pytest.approx((-record["angle_deg"] + 90) % 180 - 90)
        assert -90 <= record["yaw_deg"] < 90 and record["approach"] == [0.0, 0.0, 1.0]


def test_detect_plans_each_grasps_command_and_puts_the_reachable_one_first(setup, tmp_path):
    """With depth and intrinsics every grasp carries its gripper command (`effgrasp.gripper.plan_grasps` on the
    input-pixel grasps and the raw depth; with ``reorder`` its order), its fingertip target back-projected with
    the camera; the default and ``plan: false`` keep the decoder's order (score descending), the latter with the
    scaled opening at the centre; the predict JSON holds the command; a gripper that cannot work is a one-line
    error before any frame."""
    from effgrasp.camera import back_project
    from effgrasp.errors import ConfigError
    from effgrasp.gripper import Gripper, plan_grasps

    rgb, depth, _, scene = scene_arrays(setup["scenes"][3])
    camera = parse_intrinsics(scene["camera"])
    planned = GraspDetector.from_checkpoint(setup["ckpt"], threshold=-10, gripper={"reorder": True}).detect(
        rgb, depth, k=5, intrinsics=camera)
    default = GraspDetector.from_checkpoint(setup["ckpt"], threshold=-10).detect(rgb, depth, k=5, intrinsics=camera)
    assert [g.score for g in default] == sorted((g.score for g in default), reverse=True)
    plain = GraspDetector.from_checkpoint(setup["ckpt"], threshold=-10, gripper={"plan": False}).detect(
        rgb, depth, k=5, intrinsics=camera)
    assert [g.score for g in plain] == sorted((g.score for g in plain), reverse=True)
    assert (sorted(map(without_command, plain), key=lambda g: g.cx)
            == sorted(map(without_command, planned), key=lambda g: g.cx))  # the same grasps, another order
    rows = np.array([[g.cx, g.cy, g.angle, g.length_px, g.jaw_px, g.score] for g in plain])
    order, commands = plan_grasps(rows, depth, camera.fx, camera.fy, Gripper(reorder=True))
    assert [(g.cx, g.cy) for g in planned] == [(plain[i].cx, plain[i].cy) for i in order]
    for grasp, i in zip(planned, order, strict=True):
        assert grasp.command == commands[i]
        assert grasp.tip_position_m == pytest.approx(back_project(commands[i].cx, commands[i].cy,
                                                                  commands[i].tip_depth_m, camera))
        assert grasp.command.opening_m > grasp.opening_m  # the pre-grasp opening is wider than the rectangle
    for grasp in plain:
        assert grasp.command.opening_m == pytest.approx(min(grasp.opening_m * 1.5 + 0.005, 0.085), rel=1e-6)
        assert grasp.command.shift_m == 0.0
    record = planned[0].to_record()
    assert record["command"]["opening_m"] == planned[0].command.opening_m
    assert record["command"]["tip_position_m"] == list(planned[0].tip_position_m)
    with pytest.raises(ConfigError, match="gripper.max_opening=0.0") as caught:
        GraspDetector.from_checkpoint(setup["ckpt"], gripper={"max_opening": 0.0})
    assert "\n" not in str(caught.value)


def without_command(grasp: Grasp) -> Grasp:
    """The grasp without its command: what the decoder gave."""
    import dataclasses

    return dataclasses.replace(grasp, command=None, tip_position_m=None)


# ----------------------------------------------------------------------------------------------- errors


def one_line_error(call) -> str:
    with pytest.raises(InputError) as caught:
        call()
    message = str(caught.value)
    assert "\n" not in message
    return message


def test_bad_input_gets_one_line_errors(setup):
    detector = GraspDetector.from_checkpoint(setup["ckpt"], threshold=-10)
    rgb, depth, _, scene = scene_arrays(setup["scenes"][2])
    camera = scene["camera"]
    assert "intrinsics without depth" in one_line_error(lambda: detector.detect(rgb=rgb, intrinsics=camera))
    assert "depth is 100x128 but rgb is 128x128" in one_line_error(
        lambda: detector.detect(rgb=rgb, depth=depth[:, :100]))
    for fx in (0.0, -5.0):
        assert "focal length must be positive" in one_line_error(
            lambda fx=fx: detector.detect(rgb, depth, intrinsics={**camera, "fx": fx}))
    for K in (np.eye(4), [[1.0, 2.0], [3.0, 4.0]], np.eye(3)[:2]):
        assert "expected 3x3" in one_line_error(lambda K=K: detector.detect(rgb, depth, intrinsics=K))
    assert "no valid pixel" in one_line_error(lambda: detector.detect(rgb, np.zeros_like(depth)))
    assert "depth_scale=0.001" in one_line_error(lambda: detector.detect(rgb, depth * 1000))
    assert "rescale='sometimes'" in one_line_error(
        lambda: GraspDetector.from_checkpoint(setup["ckpt"], rescale="sometimes"))
    assert "runtime='tensorrt'" in one_line_error(
        lambda: GraspDetector.from_checkpoint(setup["ckpt"], runtime="tensorrt"))
    assert "runs fp32 on the CPU" in one_line_error(
        lambda: GraspDetector.from_checkpoint(setup["ckpt"], runtime="onnxruntime", precision="bf16-mixed"))


def test_onnxruntime_detector_gives_the_torch_grasps(setup):
    """The same frames (a batch of two), fp32 in both: the same grasps, maps equal to float rounding."""
    frames = [scene_arrays(scene) for scene in setup["scenes"][:2]]
    rgbs, depths = [f[0] for f in frames], [f[1] for f in frames]
    cameras = [f[3]["camera"] for f in frames]
    torch_runs = GraspDetector.from_checkpoint(setup["ckpt"], threshold=-10, precision="32-true")
    onnx_runs = GraspDetector.from_checkpoint(setup["ckpt"], threshold=-10, runtime="onnxruntime")
    expected = torch_runs.infer_batch(rgbs, depths, k=5, intrinsics=cameras)
    got = onnx_runs.infer_batch(rgbs, depths, k=5, intrinsics=cameras)
    for want, have in zip(expected, got, strict=True):
        for name in want.maps:
            torch.testing.assert_close(have.maps[name], want.maps[name], atol=1e-4, rtol=0)
        assert len(have.grasps) == len(want.grasps) == 5
        for a, b in zip(have.grasps, want.grasps, strict=True):
            assert (a.cx, a.cy) == pytest.approx((b.cx, b.cy), abs=1e-6)
            assert a.score == pytest.approx(b.score, abs=1e-4)
            assert a.position_m == pytest.approx(b.position_m, abs=1e-6)


def test_depth_scale_takes_any_real_number_and_refuses_booleans():
    """numpy scalars are numbers (a camera file or a driver hands them out); True is not a scale."""
    depth_mm = np.full((8, 8), 600, np.uint16)
    for scale in (0.001, np.float32(0.001), np.float64(0.001), np.int64(1) / 1000):
        assert float(np.median(as_depth(depth_mm, scale))) == pytest.approx(0.6, rel=1e-6)
    metres = np.full((8, 8), 0.6, np.float32)
    for bad in (True, np.bool_(True), "0.001", 0, -1.0, float("nan"), float("inf"), None):
        assert "depth_scale=" in one_line_error(lambda bad=bad: as_depth(metres, bad))


def millimetre_frame_with_holes(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A 640x480 driver frame: RGB, and uint16 millimetres of a table 0.8 m away with a 5 cm box on it, 5 % of
    the pixels holes (0)."""
    rng = np.random.default_rng(seed)
    depth = np.full((480, 640), 800, np.uint16)
    depth[200:280, 260:400] = 750
    depth[rng.random(depth.shape) < 0.05] = 0
    rgb = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    return rgb, depth


def test_calibration_frames_are_prepared_as_detect_prepares_them(setup):
    """Issue 29, item 5: a uint16 millimetre frame with 5 % holes gives the same network input in calibration as
    in `detect` (``depth_scale`` applied, holes found and filled): a depth channel within the box's 5 cm, not the
    ±1 that millimetres read as metres saturate to; without the scale it is refused, as `detect` refuses it."""
    detector = GraspDetector.from_checkpoint(setup["ckpt"], threshold=-10)
    frames = [millimetre_frame_with_holes(seed) for seed in range(2)]
    inputs, described = detector.calibration_inputs(frames, depth_scale=0.001)
    assert described["source"] == "frames" and described["images"] == 2 and described["depth_scale"] == 0.001
    for (rgb, depth), got in zip(frames, inputs, strict=True):
        np.testing.assert_array_equal(got, detector._prepare(rgb, depth, None, 0.001, "frame")[0])
    assert np.abs(inputs[:, 0]).max() < 0.06  # the 5 cm box, whatever the normalisation
    assert "depth_scale=0.001" in one_line_error(lambda: detector.calibration_inputs(frames))


def test_calibration_frames_take_the_crop_of_the_camera(setup):
    """Issue 29, item 7: with ``rescale="auto"`` the crop depends on the intrinsics; calibration frames given the
    camera get the crop `detect` takes with it (here a 2x magnified view: a 256 px crop of a 128 px image), not
    the plain centre square."""
    detector = GraspDetector.from_checkpoint(setup["ckpt"], threshold=-10)
    rgb, depth, _, scene = scene_arrays(setup["scenes"][0])
    zoom_rgb, zoom_depth, camera = zoomed_frame(rgb, depth, scene["camera"])
    inputs, described = detector.calibration_inputs([(zoom_rgb, zoom_depth)], intrinsics=camera)
    assert described["intrinsics"] is True
    expected = detector._prepare(zoom_rgb, zoom_depth, camera, 1.0, "frame")
    assert expected[4] == pytest.approx(2 * RES, rel=0.03)  # the crop side detect uses
    np.testing.assert_array_equal(inputs[0], expected[0])
    assert not np.allclose(inputs[0], detector._prepare(zoom_rgb, zoom_depth, None, 1.0, "frame")[0])
