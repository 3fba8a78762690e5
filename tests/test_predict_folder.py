"""`effgrasp-predict` on folders and globs: the pairing rule, batches, one JSON per image + a summary,
metric fields with a camera file, and no overwriting. The checkpoint comes from a tiny training run."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile
from compose import compose_config
from test_detector import bar_scenes, scene_arrays, tiny_checkpoint

from effgrasp.errors import InputError
from effgrasp.predict import pair_inputs, predict, split_role


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("folder")
    scenes = bar_scenes(tmp / "bars", count=5)
    return {"tmp": tmp, "scenes": scenes, "ckpt": tiny_checkpoint(tmp, tmp / "bars")}


def run(setup, tmp_path: Path, *overrides: str):
    cfg = compose_config("predict", [f"ckpt_path={setup['ckpt']}", "threshold=-10", "k=2", "progress=false",
                                     *overrides], tmp_path)
    return predict(cfg)


def test_pairing_rule(tmp_path):
    assert split_role(Path("pcd0100r.png")) == ("rgb", "pcd0100")
    assert split_role(Path("pcd0100d.tiff")) == ("depth", "pcd0100")
    assert split_role(Path("0_a_RGB.png")) == ("rgb", "0_a")
    assert split_role(Path("0_a_perfect_depth.tiff")) == ("depth", "0_a")
    assert split_role(Path("frame_depth.png")) == ("depth", "frame")
    assert split_role(Path("frame.npy")) == ("depth", "frame")
    assert split_role(Path("0_a_mask.png"))[0] is None and split_role(Path("x_grasps.png"))[0] is None
    for name in ("a_rgb.png", "a_depth.png", "b_color.jpg", "b.npy", "c.png", "c_mask.png", "notes.txt"):
        (tmp_path / name).write_bytes(b"")
    with pytest.raises(InputError, match="c.png: no depth file pairs with it"):
        pair_inputs(str(tmp_path), str(tmp_path))
    (tmp_path / "c.png").unlink()
    pairs = pair_inputs(str(tmp_path), str(tmp_path))
    assert [(stem, r.name, d.name) for stem, r, d in pairs] == [("a_rgb", "a_rgb.png", "a_depth.png"),
                                                               ("b_color", "b_color.jpg", "b.npy")]
    (tmp_path / "b_depth.tiff").write_bytes(b"")
    with pytest.raises(InputError, match="select one depth file per image with a glob"):
        pair_inputs(str(tmp_path), str(tmp_path))


def test_folder_of_scenes_with_camera_file(setup, tmp_path):
    """Jacquard-layout scenes by glob: one JSON per image with metric fields, a summary, images/s."""
    root = setup["scenes"][0].parent
    (tmp_path / "camera.yaml").write_text(
        "\n".join(f"{key}: {value}" for key, value in scene_arrays(setup["scenes"][0])[3]["camera"].items()
                  if key in ("fx", "fy", "cx", "cy")) + "\n")
    out = tmp_path / "out"
    summary = run(setup, tmp_path, f"rgb={root}/*/*_RGB.png", f"depth={root}/*/*_perfect_depth.tiff",
                  f"camera={tmp_path / 'camera.yaml'}", "batch_size=2", f"out={out}")
    assert summary["images"] == len(setup["scenes"]) and summary["images_per_s"] > 0
    assert json.loads((out / "predict_summary.json").read_text())["files"] == summary["files"]
    for entry, directory in zip(summary["files"], setup["scenes"], strict=True):
        records = json.loads(Path(entry["json"]).read_text())
        assert Path(entry["json"]).name == f"0_{directory.name}_RGB_grasps.json"
        assert 1 <= len(records) <= 2 and records[0] == entry["best"]
        assert {"position_m", "yaw_deg", "opening_m", "jaw_m", "approach"} <= set(records[0])
        assert 0.5 < records[0]["position_m"][2] < 0.62  # the table is 0.6 m below the camera
    assert not list(out.glob("*.png"))  # PNGs only with save_images=true in folder mode
    # a second run into the same folder refuses before any work and leaves the results alone
    before = (out / "predict_summary.json").read_bytes()
    with pytest.raises(InputError, match="predict_summary.json: already exists"):
        run(setup, tmp_path, f"rgb={root}/*/*_RGB.png", f"depth={root}/*/*_perfect_depth.tiff", f"out={out}")
    assert (out / "predict_summary.json").read_bytes() == before


def test_folder_matches_single_image_mode(setup, tmp_path):
    """A flat folder of driver-style files (uint16 mm PNG) gives the grasps of one-image mode."""
    folder = tmp_path / "frames"
    folder.mkdir()
    for index, directory in enumerate(setup["scenes"][:3]):
        rgb, depth, _, _ = scene_arrays(directory)
        cv2.imwrite(str(folder / f"f{index}_rgb.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(folder / f"f{index}_depth.png"), np.round(depth * 1000).astype(np.uint16))
    summary = run(setup, tmp_path, f"rgb={folder}", f"depth={folder}", "depth_scale=0.001", "batch_size=2",
                  f"out={tmp_path / 'many'}", "save_images=true")
    assert summary["images"] == 3 and (tmp_path / "many" / "f0_rgb_maps.png").is_file()
    single = run(setup, tmp_path, f"rgb={folder / 'f1_rgb.png'}", f"depth={folder / 'f1_depth.png'}",
                 "depth_scale=0.001", f"out={tmp_path / 'one'}")
    many = json.loads((tmp_path / "many" / "f1_rgb_grasps.json").read_text())
    assert len(many) == len(single)
    for a, b in zip(many, single, strict=True):
        assert a == pytest.approx(b, rel=1e-4, abs=1e-4)
    # a depth file without RGB is ignored; an RGB file without depth is refused, naming it
    tifffile.imwrite(folder / "f9_depth.tiff", np.full((10, 10), 0.6, np.float32))
    shutil.copy(folder / "f0_rgb.png", folder / "f8_rgb.png")
    with pytest.raises(InputError, match="f8_rgb.png: no depth file pairs with it"):
        run(setup, tmp_path, f"rgb={folder}", f"depth={folder}", f"out={tmp_path / 'x'}", "depth_scale=0.001")
    assert not (tmp_path / "x").exists()
