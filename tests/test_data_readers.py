"""Readers on the real Cornell / Jacquard sample files: counts, values, angle sign, object ids."""

from __future__ import annotations

import logging
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile

from effgrasp.data import DatasetError
from effgrasp.data.cornell import CornellDataset
from effgrasp.data.files import read_pcd_depth
from effgrasp.data.jacquard import JacquardDataset, jacquard_polygons
from effgrasp.data.sample import network_input

# Objects of cornell/01 pcd0100-0149, labelled by looking at the images (first image number of each).
CORNELL_OBJECT_STARTS = [100, 106, 110, 114, 118, 122, 126, 129, 133, 137, 141, 145, 149]


def plain_rectangles(path: Path) -> tuple[int, int]:
    """(rectangles with finite vertices, rectangles with a NaN vertex) of a Cornell file, plain Python."""
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    good = bad = 0
    for k in range(len(lines) // 4):
        if any("nan" in line.lower() for line in lines[4 * k : 4 * k + 4]):
            bad += 1
        else:
            good += 1
    return good, bad


@pytest.fixture(scope="module")
def cornell(data_root: Path) -> CornellDataset:
    return CornellDataset(root=data_root / "cornell", cache="memory")


@pytest.fixture(scope="module")
def jacquard(data_root: Path) -> JacquardDataset:
    return JacquardDataset(root=data_root / "jacquard", modality="rgb", cache="memory")


def test_cornell_counts_match_the_text_files(cornell: CornellDataset, data_root: Path) -> None:
    label_files = sorted((data_root / "cornell").glob("*/pcd*cpos.txt"))
    expected = {p.name[:7]: plain_rectangles(p) for p in label_files}
    kept = {name: counts for name, counts in expected.items() if counts[0] > 0}
    assert len(cornell) == len(kept) == 50
    got = {cornell.read(i).path.name[:7]: len(cornell.read(i).polygons) for i in range(len(cornell))}
    assert got == {name: counts[0] for name, counts in kept.items()}
    assert expected["pcd0132"][1] == 2 and got["pcd0132"] == expected["pcd0132"][0]
    assert cornell.stats["rectangles"] == sum(c[0] for c in kept.values())
    assert cornell.stats["rectangles_dropped_nan"] == sum(c[1] for c in expected.values()) == 2
    assert cornell.stats["files_with_nan"] == 1
    # cornell/04 holds one RGB image without depth nor rectangles: counted, never read.
    assert cornell.stats["images_without_labels"] == 1
    assert not any("/04/" in str(cornell.read(i).path) for i in range(len(cornell)))
    negatives = {p.name[:7]: plain_rectangles(p)[0] for p in (data_root / "cornell").glob("*/pcd*cneg.txt")}
    assert all(
        len(cornell.read(i).negatives) == negatives[cornell.read(i).path.name[:7]]
        for i in range(len(cornell))
    )


def test_cornell_raw_values_are_the_files(cornell: CornellDataset, data_root: Path) -> None:
    index = next(i for i in range(len(cornell)) if cornell.read(i).path.name == "pcd0100r.png")
    raw = cornell.read(index)
    rows = [
        [float(v) for v in line.split()]
        for line in (data_root / "cornell/01/pcd0100cpos.txt").read_text().splitlines()
        if line.strip()
    ]
    np.testing.assert_allclose(raw.polygons.reshape(-1, 2), np.array(rows, dtype=np.float32))
    assert raw.rgb.shape == (480, 640, 3) and raw.rgb.dtype == np.uint8
    depth = tifffile.imread(data_root / "cornell/01/pcd0100d.tiff")
    np.testing.assert_array_equal(raw.depth, depth)  # no holes → unchanged
    assert raw.mask is None and raw.object_id.startswith("run")


def test_normalisation_formulas() -> None:
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (50, 60, 3), dtype=np.uint8)
    depth = rng.uniform(0.2, 3.5, (50, 60)).astype(np.float32)
    image = network_input(rgb, depth, "rgbd")
    expected_rgb = rgb.astype(np.float64) / 255.0
    expected_rgb = (expected_rgb - expected_rgb.mean()).transpose(2, 0, 1)
    np.testing.assert_allclose(image[1:], expected_rgb, atol=1e-6)
    np.testing.assert_allclose(image[0], np.clip(depth - depth.astype(np.float64).mean(), -1, 1), atol=1e-5)
    assert image.dtype == np.float32 and image.shape == (4, 50, 60)


def test_cornell_item_channels_and_normalisation(data_root: Path) -> None:
    item = {m: CornellDataset(data_root / "cornell", modality=m, cache=None)[0] for m in ("d", "rgb", "rgbd")}
    assert [item[m]["image"].shape[0] for m in ("d", "rgb", "rgbd")] == [1, 3, 4]
    np.testing.assert_array_equal(item["rgbd"]["image"][:1], item["d"]["image"])  # order [d, r, g, b]
    np.testing.assert_array_equal(item["rgbd"]["image"][1:], item["rgb"]["image"])
    assert abs(float(item["rgb"]["image"].mean())) < 1e-5
    depth = item["d"]["image"]
    assert depth.abs().max() <= 1.0 and abs(float(depth.mean())) < 1e-3
    for key in ("q", "cos", "sin", "width"):
        assert item["rgbd"][key].shape == (1, 300, 300)
    assert item["rgbd"]["polygons"].shape[1:] == (4, 2)


def test_jacquard_counts_and_groups(jacquard: JacquardDataset, data_root: Path) -> None:
    root = data_root / "jacquard"
    grasp_files = sorted(root.glob("*/*_grasps.txt"))
    rgb_files = sorted(root.glob("*/*_RGB.png"))
    assert len(jacquard) == len(grasp_files) == 23
    assert jacquard.stats["images_without_labels"] == len(rgb_files) - len(grasp_files) == 10
    expected = {
        p.name[: -len("_grasps.txt")]: len([x for x in p.read_text().splitlines() if x.strip()])
        for p in grasp_files
    }
    got = {
        jacquard.read(i).path.name[: -len("_RGB.png")]: len(jacquard.read(i).polygons)
        for i in range(len(jacquard))
    }
    assert got == expected
    assert jacquard.stats["grasps"] == sum(expected.values())
    assert jacquard.groups == [jacquard.read(i).path.parent.name for i in range(len(jacquard))]
    assert len(set(jacquard.groups)) == 5
    assert "1a1ec1cfe633adcdebbf11b1629fc16a" not in jacquard.groups  # scene without grasps files


def _coverage(mask: np.ndarray, a: np.ndarray, b: np.ndarray, n: int = 25) -> tuple[np.ndarray, np.ndarray]:
    """Mean and max of the mask sampled at n points on the segments a→b ``(N, 2)`` each."""
    t = np.linspace(0.0, 1.0, n)[None, :, None]
    points = a[:, None] * (1 - t) + b[:, None] * t
    x = np.clip(np.round(points[..., 0]).astype(int), 0, mask.shape[1] - 1)
    y = np.clip(np.round(points[..., 1]).astype(int), 0, mask.shape[0] - 1)
    values = mask[y, x].astype(float)
    return values.mean(axis=1), values.max(axis=1)


def test_jacquard_theta_sign_jaws_straddle_the_object(jacquard: JacquardDataset) -> None:
    """The angle sign: with it the jaws (p1→p2, p3→p0) sit off the object, the opening axis crosses it.

    Measured on the 23 real images (2496 grasps): 89 % of grasp centres lie on the mask (the rest are
    grasps of two parallel rods at once, whose centre is between the rods); with the chosen sign 80 % of
    grasps have both jaws mostly off the object with an opening axis that crosses it, against 61 % with
    the opposite sign, and the jaws cover the object 11 % of their length against 31 %.
    """
    centres_on, straddle, jaw_cover = [], {1.0: [], -1.0: []}, {1.0: [], -1.0: []}
    for i in range(len(jacquard)):
        raw = jacquard.read(i)
        grasps = np.array(
            [
                [float(v) for v in line.split(";")]
                for line in Path(str(raw.path).replace("_RGB.png", "_grasps.txt")).read_text().split()
            ]
        )
        centre = np.round(grasps[:, :2]).astype(int)
        centres_on.append(raw.mask[centre[:, 1], centre[:, 0]])
        np.testing.assert_allclose(raw.polygons.mean(axis=1), grasps[:, :2], atol=1e-3)
        for sign in (1.0, -1.0):
            polygons = jacquard_polygons(grasps, theta_sign=sign)
            jaw_a, _ = _coverage(raw.mask, polygons[:, 1], polygons[:, 2])
            jaw_b, _ = _coverage(raw.mask, polygons[:, 3], polygons[:, 0])
            _, crossed = _coverage(
                raw.mask, (polygons[:, 0] + polygons[:, 3]) / 2, (polygons[:, 1] + polygons[:, 2]) / 2
            )
            straddle[sign].append((jaw_a < 0.5) & (jaw_b < 0.5) & (crossed > 0))
            jaw_cover[sign].append((jaw_a + jaw_b) / 2)
        if i == 0:  # the reader's polygons are the ones of the chosen sign
            np.testing.assert_allclose(raw.polygons, jacquard_polygons(grasps, theta_sign=-1.0), atol=1e-4)
    assert np.concatenate(centres_on).mean() >= 0.85
    chosen, flipped = np.concatenate(straddle[-1.0]).mean(), np.concatenate(straddle[1.0]).mean()
    assert chosen >= 0.75 and chosen > flipped + 0.1
    assert np.concatenate(jaw_cover[-1.0]).mean() < 0.5 * np.concatenate(jaw_cover[1.0]).mean()
    # a pure length-along-x grasp at theta = +30° opens towards image up-right in this convention
    polygon = jacquard_polygons(np.array([[100.0, 100.0, 30.0, 40.0, 10.0]]))[0]
    opening = polygon[1] - polygon[0]
    assert math.isclose(math.degrees(math.atan2(-opening[1], opening[0])), -30.0, abs_tol=1e-3)


def test_point_cloud_to_depth_the_ggcnn_way(tmp_path: Path, data_root: Path) -> None:
    folder = tmp_path / "cornell" / "01"
    folder.mkdir(parents=True)
    for name in ("pcd0100r.png", "pcd0100cpos.txt"):
        shutil.copy(data_root / "cornell/01" / name, folder / name)
    points = [
        (100.0, -50.0, 600.0, 4.2e6, 123 * 640 + 45),
        (0.0, 0.0, 700.0, 4.2e6, 200 * 640 + 300),
        (-30.0, 20.0, 650.0, 4.2e6, 200 * 640 + 302),
    ]
    header = [
        "# .PCD v.7 - Point Cloud Data file format",
        "FIELDS x y z rgb index",
        "SIZE 4 4 4 4 4",
        "TYPE F F F F U",
        "COUNT 1 1 1 1 1",
        "WIDTH 3",
        "HEIGHT 1",
        "POINTS 3",
        "DATA ascii",
    ]
    (folder / "pcd0100.txt").write_text(
        "\n".join(header + [" ".join(f"{v:g}" for v in p) for p in points]) + "\n"
    )
    depth = read_pcd_depth(folder / "pcd0100.txt")
    assert depth.shape == (480, 640) and int((depth > 0).sum()) == 3
    for x, y, z, _, index in points:
        assert depth[int(index) // 640, int(index) % 640] == pytest.approx(
            math.sqrt(x * x + y * y + z * z) / 1000, rel=1e-6
        )
    dataset = CornellDataset(tmp_path / "cornell", cache=None)
    raw = dataset.read(0)
    assert dataset.records[0].depth_path.name == "pcd0100.txt"
    assert np.isfinite(raw.depth).all() and (raw.depth > 0).all()  # holes inpainted
    assert raw.depth[200, 300] == pytest.approx(0.7, rel=1e-4)
    assert 0.64 < raw.depth[200, 301] < 0.71  # a hole between two points gets a value between theirs


def test_cornell_object_runs_never_split_an_object(cornell: CornellDataset) -> None:
    numbers = [int(cornell.read(i).path.name[3:7]) for i in range(len(cornell))]
    group_of = dict(zip(numbers, cornell.groups, strict=True))
    assert cornell.object_source == "runs"
    bounds = CORNELL_OBJECT_STARTS + [150]
    for start, stop in zip(bounds[:-1], bounds[1:], strict=True):
        assert len({group_of[n] for n in range(start, stop)}) == 1, f"object starting at {start} split"
    ordered = [group_of[n] for n in sorted(numbers)]
    runs = [g for k, g in enumerate(ordered) if k == 0 or g != ordered[k - 1]]
    assert len(runs) == len(set(runs)) >= 5  # contiguous runs, several groups
    assert CornellDataset(cornell.root, cache=None).groups == cornell.groups  # deterministic


def test_cornell_object_ids_from_z_txt(
    tmp_path: Path, data_root: Path, caplog: pytest.LogCaptureFixture
) -> None:
    folder = tmp_path / "01"
    folder.mkdir()
    for number in (100, 101, 102):
        for suffix in ("r.png", "d.tiff", "cpos.txt"):
            shutil.copy(data_root / f"cornell/01/pcd0{number}{suffix}", folder / f"pcd0{number}{suffix}")
    (tmp_path / "z.txt").write_text("100 7 stapler\n101 7 stapler\n102 9 stapler2\n")
    with caplog.at_level(logging.INFO, logger="effgrasp.data"):
        dataset = CornellDataset(tmp_path, cache=None)
    assert dataset.object_source == "z.txt"
    assert dataset.groups == ["7", "7", "9"]
    assert any(
        r.getMessage().startswith("cornell: 3 images, ") and r.getMessage().endswith("object ids from z.txt")
        for r in caplog.records
    )


def test_jacquard_format_at_300px_without_stereo_depth(tmp_path: Path) -> None:
    """The synthetic data's shape: 300×300 images, no stereo depth, one image without a grasps file."""
    scene = tmp_path / "synthetic" / "obj_a"
    scene.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for n in range(2):
        cv2.imwrite(str(scene / f"{n}_obj_a_RGB.png"), rng.integers(0, 255, (300, 300, 3), dtype=np.uint8))
        cv2.imwrite(str(scene / f"{n}_obj_a_mask.png"), np.full((300, 300), 255, np.uint8))
        tifffile.imwrite(scene / f"{n}_obj_a_perfect_depth.tiff", np.full((300, 300), 0.5, np.float32))
    (scene / "0_obj_a_grasps.txt").write_text("150.0;140.0;30.0;60.0;20.0\n100;100;-45;40;10\n")
    dataset = JacquardDataset(tmp_path / "synthetic", cache=None)
    assert len(dataset) == 1 and dataset.stats["images_without_labels"] == 1 and dataset.groups == ["obj_a"]
    item = dataset[0]
    assert item["image"].shape == (4, 300, 300)
    expected = jacquard_polygons(np.array([[150.0, 140.0, 30.0, 60.0, 20.0], [100, 100, -45, 40, 10]]))
    np.testing.assert_allclose(item["polygons"].numpy(), expected, atol=1e-4)  # 300 → 300: identity
    assert float(item["q"][0, 140, 150]) == pytest.approx(1.0, abs=1e-3)
    with pytest.raises(DatasetError, match="stereo_depth.tiff: depth missing"):
        JacquardDataset(tmp_path / "synthetic", depth="stereo")
