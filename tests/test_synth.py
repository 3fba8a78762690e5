"""The pybullet synthetic dataset (effgrasp.synth): on-disk format, label sanity, determinism, families."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pybullet
import pytest
import tifffile

from effgrasp.synth.generate import generate_scenes, write_scene
from effgrasp.synth.grasp_files import grasps_from_jacquard_lines, jacquard_lines
from effgrasp.synth.objects import object_family
from effgrasp.synth.scene_gripper import SceneGripper
from effgrasp.synth.world import Camera, connect

FILES = ("RGB.png", "perfect_depth.tiff", "mask.png", "grasps.txt")


@pytest.fixture(scope="module")
def five_scenes(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return generate_scenes(tmp_path_factory.mktemp("synth"), 5, res=300, seed=3, objects="train", progress=False)


def _reader_grasps(scene_dir: Path) -> np.ndarray:
    """Grasps of a scene decoded the way JacquardDataset decodes Jacquard lines: polygons (N, 4, 2)."""
    from effgrasp.data.jacquard import jacquard_polygons
    from effgrasp.data.labels import read_jacquard_grasps

    rows, dropped = read_jacquard_grasps(scene_dir / f"0_{scene_dir.name}_grasps.txt")
    assert dropped == 0
    return jacquard_polygons(rows)


def test_five_scenes_jacquard_format(five_scenes: list[Path]) -> None:
    assert len(five_scenes) == 5 and len({d.name for d in five_scenes}) == 5
    for directory in five_scenes:
        prefix = directory / f"0_{directory.name}_"
        for name in FILES:
            assert Path(f"{prefix}{name}").is_file(), name
        rgb = cv2.imread(f"{prefix}RGB.png", cv2.IMREAD_UNCHANGED)
        assert rgb.shape == (300, 300, 3) and rgb.dtype == np.uint8
        with tifffile.TiffFile(f"{prefix}perfect_depth.tiff") as tif:
            assert tif.pages[0].compression == tifffile.COMPRESSION.ADOBE_DEFLATE
            depth = tif.asarray()
        assert depth.dtype == np.float32 and depth.shape == (300, 300)
        scene = json.loads((directory / "scene.json").read_text())
        camera = Camera.from_dict(scene["camera"])
        # the background is the plane, seen at the camera height
        assert abs(float(np.median(depth)) - camera.eye[2]) < 1e-3
        mask = cv2.imread(f"{prefix}mask.png", cv2.IMREAD_UNCHANGED)
        assert mask.dtype == np.uint8 and set(np.unique(mask)) == {0, 255}
        # objects are nearer than the plane exactly where the mask says so
        assert (depth[mask == 255] < camera.eye[2] - 1e-3).mean() > 0.95
        grasps = grasps_from_jacquard_lines(Path(f"{prefix}grasps.txt").read_text())
        assert len(grasps) >= 10
        assert scene["n_grasps"] == len(grasps)
        for record in scene["objects"]:
            assert record["kind"] == "urdf" and record["urdf"].startswith("random_urdfs/")
            assert len(record["position"]) == 3 and len(record["orientation"]) == 4
        for key in ("fx", "fy", "cx", "cy", "width", "height", "near", "far", "eye", "target", "up",
                    "view_matrix"):
            assert key in scene["camera"]


def test_five_scenes_read_by_jacquard_dataset(five_scenes: list[Path]) -> None:
    from effgrasp.data.jacquard import JacquardDataset

    root = five_scenes[0].parent
    dataset = JacquardDataset(root, output_size=300, modality="rgbd", depth="perfect", cache=None)
    assert len(dataset) == 5
    item = dataset[0]
    assert item["image"].shape == (4, 300, 300)
    for key in ("q", "cos", "sin", "width"):
        assert item[key].shape == (1, 300, 300)
    # the reader's polygons equal the ones decoded from the file (the whole 300² image is kept)
    expected = _reader_grasps(five_scenes[0])
    assert np.allclose(np.asarray(item["polygons"]), expected, atol=1e-3)


def test_grasp_centres_on_mask_and_fingers_free(five_scenes: list[Path]) -> None:
    """Independent of the labeller (image space, no height map): centres lie on the mask, and at the two
    finger positions (2 px beyond the opening, along the reader's opening direction p0→p1) the surface lies
    below the fingertips (finger_depth under the surface at the centre, at least min_height)."""
    for directory in five_scenes:
        prefix = directory / f"0_{directory.name}_"
        mask = cv2.imread(f"{prefix}mask.png", cv2.IMREAD_GRAYSCALE) > 0
        depth = tifffile.imread(f"{prefix}perfect_depth.tiff")
        scene = json.loads((directory / "scene.json").read_text())
        gripper, eye_z = SceneGripper.from_dict(scene["gripper"]), scene["camera"]["eye"][2]
        polygons = _reader_grasps(directory)
        centres = polygons.mean(axis=1)
        ends = [(polygons[:, 0] + polygons[:, 3]) / 2, (polygons[:, 1] + polygons[:, 2]) / 2]
        direction = (ends[1] - ends[0]) / np.linalg.norm(ends[1] - ends[0], axis=1, keepdims=True)

        def pick(image: np.ndarray, points: np.ndarray) -> np.ndarray:
            col = np.clip(np.rint(points[:, 0]).astype(int), 0, 299)
            row = np.clip(np.rint(points[:, 1]).astype(int), 0, 299)
            return image[row, col]

        assert pick(mask, centres).mean() > 0.95
        tip = np.maximum(eye_z - pick(depth, centres) - gripper.finger_depth, gripper.min_height)
        for finger in (ends[0] - 2.0 * direction, ends[1] + 2.0 * direction):
            assert (eye_z - pick(depth, finger) < tip + 0.003).mean() > 0.9


def test_thin_bar_grasped_across_not_along(tmp_path: Path) -> None:
    directories = generate_scenes(tmp_path, 3, seed=7, shape="bar", progress=False)
    for directory in directories:
        scene = json.loads((directory / "scene.json").read_text())
        (bar,) = scene["objects"]
        # long axis = the box's local x axis, in the world; image up = world +y, so the image-space angle of
        # the long axis (effgrasp convention, from image x toward image up) is its world yaw
        matrix = np.asarray(pybullet.getMatrixFromQuaternion(bar["orientation"])).reshape(3, 3)
        axis = matrix[:, int(np.argmax(bar["half_extents"]))]
        bar_angle = math.atan2(axis[1], axis[0])
        polygons = _reader_grasps(directory)
        opening = polygons[:, 1] - polygons[:, 0]
        grasp_angle = np.arctan2(-opening[:, 1], opening[:, 0])  # image y points down
        difference = np.abs((grasp_angle - bar_angle + np.pi / 2) % np.pi - np.pi / 2)
        assert len(polygons) >= 5
        # every grasp is nearer to across the bar than along it; most lie within the friction cone of across
        assert np.degrees(difference).min() > 45.0, "a grasp runs along the bar"
        assert np.median(np.degrees(difference)) > 70.0


def test_jacquard_line_round_trip() -> None:
    grasps = np.array([[10.5, 20.25, 0.3, 40.0, 15.0], [100.0, 5.0, -1.2, 33.0, 7.5]])
    text = jacquard_lines(grasps)
    assert text.splitlines()[0].split(";")[2] == f"{-math.degrees(0.3):.4f}"
    assert np.allclose(grasps_from_jacquard_lines(text), grasps, atol=1e-4)


def _hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes(tmp_path: Path) -> None:
    generate_scenes(tmp_path / "a", 2, seed=11, progress=False)
    generate_scenes(tmp_path / "b", 2, seed=11, progress=False)
    generate_scenes(tmp_path / "c", 2, seed=12, progress=False)
    first, second, other = _hashes(tmp_path / "a"), _hashes(tmp_path / "b"), _hashes(tmp_path / "c")
    assert len(first) == 10 and first == second
    assert set(first.values()).isdisjoint(other.values())


def test_object_families_disjoint(tmp_path: Path) -> None:
    train, test = set(object_family("train")), set(object_family("test"))
    assert train.isdisjoint(test) and train | test == set(range(1000)) and len(test) == 200
    used = {}
    for family in ("train", "test"):
        directories = generate_scenes(tmp_path / family, 3, seed=5, objects=family, objects_per_scene=2,
                                      progress=False)
        used[family] = {o["object_id"] for d in directories
                        for o in json.loads((d / "scene.json").read_text())["objects"]}
    assert used["train"] <= train and used["test"] <= test
    with pytest.raises(ValueError):
        object_family("val")


def test_camera_convention_image_up_is_world_y(tmp_path: Path) -> None:
    """A box placed at world (x, y) appears at column cx + x·s and row cy - y·s (s = fx / depth of its top)."""
    client, _ = connect()
    camera = Camera()
    half = [0.01, 0.01, 0.01]
    record = dict(kind="box", object_id=-1, half_extents=half, mass=0.1, position=[0.06, 0.04, 0.0101],
                  orientation=[0.0, 0.0, 0.0, 1.0], rgba=[1, 0, 0, 1])
    try:
        directory = write_scene(client, tmp_path, "box", [record], camera, SceneGripper(), np.random.default_rng(0))
    finally:
        pybullet.disconnect(client)
    assert directory is not None
    mask = cv2.imread(str(directory / "0_box_mask.png"), cv2.IMREAD_GRAYSCALE) > 0
    rows, cols = np.nonzero(mask)
    scale = camera.fx / (camera.eye[2] - 0.02)
    assert abs(cols.mean() - (camera.cx + 0.06 * scale)) < 1.0
    assert abs(rows.mean() - (camera.cy - 0.04 * scale)) < 1.0
    assert abs((cols.max() - cols.min() + 1) - 0.02 * scale) <= 2.0


def test_cli_writes_in_place(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from effgrasp.synth.cli import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["effgrasp-synth", "out=gen", "scenes=1", "seed=2", "objects=test",
                                      "progress=false"])
    main()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gen"]
    assert (tmp_path / "gen" / "test0002_00000" / "scene.json").is_file()


def test_egl_renderer_matches_tiny_renderer(tmp_path: Path) -> None:
    """``renderer="egl"`` renders the same scene as TinyRenderer (or falls back to it with a warning)."""
    import warnings

    from effgrasp.synth.world import build_scene, load_scene, render

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        (directory,) = generate_scenes(tmp_path, 1, seed=4, renderer="egl", progress=False)
    if any("EGL" in str(w.message) for w in caught):
        pytest.skip("EGL rendering is not available here: the scene fell back to TinyRenderer, and comparing "
                    "TinyRenderer with itself would prove nothing")
    scene = load_scene(directory)
    client, _ = connect("tiny")
    try:
        build_scene(client, scene)
        _, depth, segmentation = render(client, Camera.from_dict(scene["camera"]), "tiny")
    finally:
        pybullet.disconnect(client)
    saved = tifffile.imread(str(directory / f"0_{directory.name}_perfect_depth.tiff"))
    mask = cv2.imread(str(directory / f"0_{directory.name}_mask.png"), cv2.IMREAD_GRAYSCALE) > 0
    assert (np.abs(saved - depth) < 0.002).mean() > 0.99
    assert (mask == (segmentation > 0)).mean() > 0.99


def test_default_out_is_where_data_synthetic_reads() -> None:
    """``effgrasp-synth objects=train|test`` writes by default where ``data=synthetic`` reads (issue 12)."""
    from compose import compose_config
    from omegaconf import OmegaConf

    data = compose_config("train", ["data=synthetic"]).data
    for objects, key in (("train", "root"), ("test", "test_root")):
        synth_cfg = compose_config("synth", [f"objects={objects}"])
        assert OmegaConf.select(synth_cfg, "out") == OmegaConf.select(data, key)


def test_read_grasps_uses_the_jacquard_reader(tmp_path: Path) -> None:
    from effgrasp.synth.grasp_files import read_grasps

    grasps = np.array([[10.5, 20.25, 0.3, 40.0, 15.0], [100.0, 5.0, -1.2, 33.0, 7.5]])
    path = tmp_path / "0_x_grasps.txt"
    path.write_text(jacquard_lines(grasps) + "nan;1;2;3;4\n")
    assert np.allclose(read_grasps(path), grasps, atol=1e-4)  # the NaN line is dropped, as the reader does


def test_ensure_scenes_reuses_only_the_same_set_and_removes_surplus_when_asked(tmp_path: Path) -> None:
    """One reuse rule for every caller: the manifest of the generation settings (issue 21, bug 7); another set
    is replaced only with ``regenerate`` (issue 29)."""
    from effgrasp.errors import DatasetError
    from effgrasp.synth.generate import ensure_scenes

    out = tmp_path / "scenes"
    assert ensure_scenes(out, 3, res=64, seed=1, shape="box", progress=False) > 0
    first = {str(p): p.stat().st_mtime_ns for p in out.glob("*/scene.json")}
    assert len(first) == 3
    assert ensure_scenes(out, 3, res=64, seed=1, shape="box", progress=False) == 0.0  # reused, untouched
    assert {str(p): p.stat().st_mtime_ns for p in out.glob("*/scene.json")} == first
    with pytest.raises(DatasetError, match=r"another set \(scenes: 3 -> 2\); pass regenerate=true"):
        ensure_scenes(out, 2, res=64, seed=1, shape="box", progress=False)
    assert {str(p): p.stat().st_mtime_ns for p in out.glob("*/scene.json")} == first  # nothing removed
    assert ensure_scenes(out, 2, res=64, seed=1, shape="box", progress=False, regenerate=True) > 0  # shrunk
    assert len(list(out.glob("*/scene.json"))) == 2
    ensure_scenes(out, 2, res=72, seed=1, shape="box", progress=False, regenerate=True)  # another resolution
    scene = json.loads(next(out.glob("*/scene.json")).read_text())
    assert scene["camera"]["width"] == 72 and len(list(out.glob("*/scene.json"))) == 2
    assert json.loads((out / "manifest.json").read_text())["res"] == 72


def test_a_folder_made_by_effgrasp_synth_is_reused_not_emptied(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                                               ) -> None:
    """`effgrasp-synth` writes the manifest that `make pretrain`'s and the int8 calibration's `ensure_scenes`
    read: the same randomised set is reused as it is (it used to be deleted and generated again, silently)."""
    import sys

    from effgrasp.synth.cli import main
    from effgrasp.synth.generate import ensure_scenes
    from effgrasp.synth.randomize import Randomization

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["effgrasp-synth", "out=made", "scenes=2", "res=64", "randomize=true",
                                      "progress=false"])
    main()
    stamps = {str(p): p.stat().st_mtime_ns for p in (tmp_path / "made").rglob("*") if p.is_file()}
    assert len(stamps) == 2 * 6 + 1  # six files a scene and the manifest
    # what pretrain.py asks for (its defaults: shape urdf, the default ranges)
    assert ensure_scenes(tmp_path / "made", 2, res=64, seed=0, objects="train", shape="urdf", randomize=True,
                         randomization=Randomization(), progress=False) == 0.0
    assert {str(p): p.stat().st_mtime_ns for p in (tmp_path / "made").rglob("*") if p.is_file()} == stamps


def test_a_folder_of_scenes_without_manifest_or_of_another_set_is_never_emptied(tmp_path: Path,
                                                                                 monkeypatch: pytest.MonkeyPatch
                                                                                 ) -> None:
    import sys

    from effgrasp.errors import DatasetError
    from effgrasp.synth.cli import main
    from effgrasp.synth.generate import ensure_scenes

    out = tmp_path / "mine"
    generate_scenes(out, 2, res=64, seed=4, shape="box", progress=False)  # scenes of the user's, no manifest
    (out / "notes.txt").write_text("keep me")
    before = sorted(p.name for p in out.iterdir())
    with pytest.raises(DatasetError, match=r"mine: it holds 2 scene folders and no manifest.json"):
        ensure_scenes(out, 2, res=64, seed=4, shape="box", progress=False)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["effgrasp-synth", f"out={out}", "scenes=2", "res=64", "seed=4", "shape=box",
                                      "progress=false"])
    with pytest.raises(SystemExit) as exit_code:  # the CLI: one line, status 2
        main()
    assert exit_code.value.code == 2 and sorted(p.name for p in out.iterdir()) == before
    monkeypatch.setattr(sys, "argv", [*sys.argv, "regenerate=true"])
    main()
    assert (out / "manifest.json").is_file() and (out / "notes.txt").read_text() == "keep me"
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["seed"] == 4 and manifest["shape"] == "box" and len(manifest["content"]["scenes"]) == 2


def test_the_same_randomised_set_under_other_cpu_kernels_and_threads(tmp_path: Path) -> None:
    """Reproducible across hosts: the same seed regenerated in a process that uses other CPU kernels (OpenBLAS's
    SSE3 kernels instead of this CPU's, numpy without its AVX2 loops where this host has them, OpenCV without
    AVX, one thread) gives the same bytes and the same content hash in ``manifest.json``.  The generator of before
    differed here (settled poses in the last bits: BLAS products) in 2 of these 3 scenes."""
    import os
    import subprocess
    import sys

    import numpy

    from effgrasp.synth.generate import content_hash, ensure_scenes

    settings = dict(res=160, seed=1, objects="test", randomize=True, progress=False)
    ensure_scenes(tmp_path / "here", 3, **settings)
    other_host = {**os.environ, "OPENBLAS_CORETYPE": "Prescott", "OMP_NUM_THREADS": "1",
                  "OPENBLAS_NUM_THREADS": "1", "OPENCV_CPU_DISABLE": "AVX,AVX2,FMA3"}
    if numpy._core._multiarray_umath.__cpu_features__.get("X86_V3"):
        other_host["NPY_DISABLE_CPU_FEATURES"] = "X86_V3"
    script = ("import sys; from effgrasp.synth.generate import ensure_scenes; "
              f"ensure_scenes(sys.argv[1], 3, **{settings!r})")
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path / "there")], env=other_host,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert _hashes(tmp_path / "here").keys() == _hashes(tmp_path / "there").keys()
    differing = [name for name, value in _hashes(tmp_path / "here").items()
                 if name != "manifest.json" and _hashes(tmp_path / "there")[name] != value]
    assert not differing, differing
    here, there = (json.loads((tmp_path / part / "manifest.json").read_text()) for part in ("here", "there"))
    assert here["content"] == there["content"] == content_hash(tmp_path / "here")
    assert len(here["content"]["scenes"]) == 3 and len(here["content"]["sha256"]) == 64


def test_mixed_shape_lays_flat_cylinders_rods_and_slabs_grasped_across(tmp_path: Path) -> None:
    from effgrasp.synth.objects import MIXED_SHARES, sample_object_records

    # the kinds are drawn by MIXED_SHARES (rods and slabs are boxes), the rest random_urdfs
    rng = np.random.default_rng(0)
    kinds = [sample_object_records(rng, object_family("train"), 1, "mixed")[0]["kind"] for _ in range(400)]
    assert abs(kinds.count("box") / 400 - MIXED_SHARES["rod"] - MIXED_SHARES["slab"]) < 0.07
    assert abs(kinds.count("cylinder") / 400 - MIXED_SHARES["cylinder"]) < 0.06
    assert kinds.count("urdf") + kinds.count("box") + kinds.count("cylinder") == 400

    directories = generate_scenes(tmp_path, 24, seed=5, shape="mixed", progress=False)
    cylinders = 0
    for directory in directories:
        assert directory.name.startswith("trainmixed")
        scene = json.loads((directory / "scene.json").read_text())
        (record,) = scene["objects"]
        if record["kind"] != "cylinder":
            continue
        cylinders += 1
        # settled lying flat: the axis (local z) stays in the table plane
        axis = np.asarray(pybullet.getMatrixFromQuaternion(record["orientation"])).reshape(3, 3)[:, 2]
        assert abs(axis[2]) < 0.1
        polygons = _reader_grasps(directory)
        assert len(polygons) >= 5
        opening = polygons[:, 1] - polygons[:, 0]
        grasp_angle = np.arctan2(-opening[:, 1], opening[:, 0])
        difference = np.abs((grasp_angle - math.atan2(axis[1], axis[0]) + np.pi / 2) % np.pi - np.pi / 2)
        assert np.median(np.degrees(difference)) > 70.0, "grasps do not run across the cylinder"
        # the openings (750 px/m at res 300) hold the diameter, plus at most a few clearances
        openings_m = np.linalg.norm(opening, axis=1) / 750.0
        diameter = 2.0 * record["radius"]
        assert np.all(openings_m > diameter), (openings_m.min(), diameter)
        assert np.median(openings_m) < diameter + 0.03
    assert cylinders >= 2
