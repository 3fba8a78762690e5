"""Bad input on damaged copies of real files (in tmp_path), known dirt, logging, and the cache."""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile

import effgrasp.data.files as files
from effgrasp.data import DatasetError
from effgrasp.data.cornell import CornellDataset
from effgrasp.data.jacquard import JacquardDataset

SCENE = "1d7830c5d0322518d95aa859a460a9ec"


def cornell_copy(data_root: Path, tmp_path: Path, numbers: tuple[int, ...] = (100, 101, 132)) -> Path:
    folder = tmp_path / "cornell" / "01"
    folder.mkdir(parents=True)
    for number in numbers:
        for suffix in ("r.png", "d.tiff", "cpos.txt", "cneg.txt"):
            shutil.copy(data_root / f"cornell/01/pcd0{number}{suffix}", folder / f"pcd0{number}{suffix}")
    return tmp_path / "cornell"


def jacquard_copy(data_root: Path, tmp_path: Path) -> Path:
    target = tmp_path / "jacquard" / SCENE
    shutil.copytree(data_root / "jacquard" / SCENE, target)
    return tmp_path / "jacquard"


def test_nonexistent_and_empty_roots_name_the_path_and_layout(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"does-not-exist.*does not exist.*pcdXXXXcpos"):
        CornellDataset(tmp_path / "does-not-exist")
    (tmp_path / "empty" / "01").mkdir(parents=True)
    with pytest.raises(DatasetError, match=r"empty: no labelled samples.*pcdXXXXr.png"):
        CornellDataset(tmp_path / "empty")
    with pytest.raises(DatasetError, match=r"empty: no labelled samples.*_grasps.txt"):
        JacquardDataset(tmp_path / "empty")


def test_truncated_png_raises_naming_the_file(data_root: Path, tmp_path: Path) -> None:
    root = cornell_copy(data_root, tmp_path)
    dataset = CornellDataset(root, cache=None)
    png = root / "01" / "pcd0101r.png"
    png.write_bytes(png.read_bytes()[:5000])
    index = [r.rgb_path.name for r in dataset.records].index("pcd0101r.png")
    with pytest.raises(DatasetError, match=r"pcd0101r.png: RGB image cannot be decoded"):
        dataset[index]
    with pytest.raises(DatasetError, match=r"pcd0101r.png"):  # object-run signatures decode at construction
        CornellDataset(root, cache=None)


def test_missing_depth_raises_at_construction_only_when_needed(data_root: Path, tmp_path: Path) -> None:
    root = cornell_copy(data_root, tmp_path)
    (root / "01" / "pcd0100d.tiff").unlink()
    with pytest.raises(DatasetError, match=r"pcd0100d.tiff: depth missing.*'rgbd' needs depth"):
        CornellDataset(root)
    assert len(CornellDataset(root, modality="rgb", cache=None)) == 3
    jroot = jacquard_copy(data_root, tmp_path)
    (jroot / SCENE / f"1_{SCENE}_stereo_depth.tiff").unlink()
    assert len(JacquardDataset(jroot, depth="perfect")) == 3
    with pytest.raises(DatasetError, match=rf"1_{SCENE}_stereo_depth.tiff: depth missing"):
        JacquardDataset(jroot, depth="stereo")


def test_depth_of_the_wrong_shape_raises_naming_the_file(data_root: Path, tmp_path: Path) -> None:
    root = cornell_copy(data_root, tmp_path)
    tifffile.imwrite(root / "01" / "pcd0100d.tiff", np.ones((240, 320), np.float32))
    dataset = CornellDataset(root, cache=None)
    with pytest.raises(
        DatasetError, match=r"pcd0100d.tiff: depth has shape \(240, 320\), expected \(480, 640\)"
    ):
        dataset.read(0)
    jroot = jacquard_copy(data_root, tmp_path)
    tifffile.imwrite(jroot / SCENE / f"0_{SCENE}_perfect_depth.tiff", np.ones((1024, 1000), np.float32))
    with pytest.raises(DatasetError, match=r"perfect_depth.tiff: depth has shape"):
        JacquardDataset(jroot, cache=None).read(0)


def test_garbage_rectangle_lines_raise_naming_file_and_line(data_root: Path, tmp_path: Path) -> None:
    root = cornell_copy(data_root, tmp_path)
    path = root / "01" / "pcd0101cpos.txt"
    lines = path.read_text().splitlines()
    lines[5] = "12.5 banana"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"pcd0101cpos.txt:6: cannot parse"):
        CornellDataset(root)
    path.write_text("\n".join(lines[:4] + lines[6:7]) + "\n")  # five vertex lines: a truncated rectangle
    with pytest.raises(DatasetError, match=r"pcd0101cpos.txt: 5 vertex lines"):
        CornellDataset(root)
    jroot = jacquard_copy(data_root, tmp_path)
    grasps = jroot / SCENE / f"2_{SCENE}_grasps.txt"
    grasps.write_text(grasps.read_text() + "1;2;3;4\n")
    with pytest.raises(DatasetError, match=rf"2_{SCENE}_grasps.txt:\d+: expected 'x;y;theta;w;h'"):
        JacquardDataset(jroot)


def test_nan_rectangles_are_dropped_and_empty_samples_warned_once(
    data_root: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    root = cornell_copy(data_root, tmp_path)
    (root / "01" / "pcd0100cpos.txt").write_text("NaN NaN\n1 2\n3 4\n5 6\n")  # its only rectangle has a NaN
    with caplog.at_level(logging.INFO, logger="effgrasp.data"):
        dataset = CornellDataset(root, cache=None)
    assert len(dataset) == 2 and dataset.stats["images_without_rectangles"] == 1
    assert dataset.stats["rectangles_dropped_nan"] == 1 + 2 and dataset.stats["files_with_nan"] == 2
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "pcd0100cpos.txt" in warnings[0].getMessage()
    summary = [r.getMessage() for r in caplog.records if r.levelno == logging.INFO]
    assert summary == ["cornell: 2 images, " + summary[0].split("images, ", 1)[1]]
    assert "3 rectangles dropped (NaN vertex) in 2 file(s)" in summary[0]
    assert "1 images dropped (no valid rectangle)" in summary[0]


def count_decodes(monkeypatch: pytest.MonkeyPatch) -> dict[str, int]:
    calls = {"imread": 0, "tiff": 0}
    real_imread, real_tiff = cv2.imread, tifffile.imread

    def imread(*args, **kwargs):
        calls["imread"] += 1
        return real_imread(*args, **kwargs)

    def tiff(*args, **kwargs):
        calls["tiff"] += 1
        return real_tiff(*args, **kwargs)

    monkeypatch.setattr(files.cv2, "imread", imread)
    monkeypatch.setattr(files.tifffile, "imread", tiff)
    return calls


def test_memory_cache_decodes_once(data_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = jacquard_copy(data_root, tmp_path)
    dataset = JacquardDataset(root, cache="memory")
    calls = count_decodes(monkeypatch)
    first = dataset[1]
    assert calls == {"imread": 2, "tiff": 1}  # rgb + mask, depth
    second = dataset[1]
    assert calls == {"imread": 2, "tiff": 1}
    assert dataset.cache.hits == 1 and dataset.cache.misses == 1
    assert np.array_equal(first["image"].numpy(), second["image"].numpy())
    uncached = JacquardDataset(root, cache=None)
    uncached[1], uncached[1]
    assert calls == {"imread": 6, "tiff": 3}


def test_disk_cache_is_shared_across_instances_and_keyed_by_mtime(
    data_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = cornell_copy(data_root, tmp_path)
    cache_dir = tmp_path / "cache"
    reference = CornellDataset(root, cache=None).read(0)
    CornellDataset(root, cache="disk", cache_dir=cache_dir).read(0)
    assert len(list(cache_dir.glob("*.npz"))) == 1
    calls = count_decodes(monkeypatch)
    later = CornellDataset(root, cache="disk", cache_dir=cache_dir)  # e.g. a new run or another worker
    calls.update(imread=0, tiff=0)  # construction decodes RGB for the object-run signatures
    raw = later.read(0)
    assert calls == {"imread": 0, "tiff": 0}
    np.testing.assert_array_equal(raw.rgb, reference.rgb)
    np.testing.assert_array_equal(raw.depth, reference.depth)
    depth_path = later.records[0].depth_path
    stat = depth_path.stat()
    os.utime(depth_path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))  # "edited" file → decoded again
    later.read(0)
    assert calls == {"imread": 1, "tiff": 1}
