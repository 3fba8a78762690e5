"""Sample transforms: eval crop against cv2.resize, augmentation consistency of images and labels."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from effgrasp.data.cornell import CornellDataset
from effgrasp.data.jacquard import JacquardDataset
from effgrasp.data.transforms import SampleTransform, apply_matrix, crop_resize_matrix
from effgrasp.geometry import angle_difference, polygons_to_grasps
from effgrasp.representation import GaussianEncoder, decode


def test_eval_crop_matches_cv2_resize_of_the_crop() -> None:
    rng = np.random.default_rng(3)
    image = cv2.GaussianBlur(rng.integers(0, 255, (480, 640, 3), dtype=np.uint8), (0, 0), 3)
    transform = SampleTransform(output_size=300, crop_size=480)
    warped = transform(image, None, None, np.zeros((0, 4, 2), np.float32), index=0)
    expected = cv2.resize(image[:, 80:560], (300, 300), interpolation=cv2.INTER_LINEAR)
    assert np.abs(warped.rgb.astype(int) - expected.astype(int)).max() <= 2
    # pixel centres: the crop's outer corners (79.5, -0.5), (559.5, 479.5) map to the output's corners
    matrix = crop_resize_matrix((480, 640), 300, 480)
    np.testing.assert_allclose(
        apply_matrix(np.array([[79.5, -0.5], [559.5, 479.5]]), matrix),
        [[-0.5, -0.5], [299.5, 299.5]],
        atol=1e-5,
    )


def test_full_square_resize_for_jacquard_sizes() -> None:
    for size in (1024, 300):
        matrix = crop_resize_matrix((size, size), 300, None)
        np.testing.assert_allclose(
            apply_matrix(np.array([[-0.5, -0.5], [size - 0.5, size - 0.5]]), matrix),
            [[-0.5, -0.5], [299.5, 299.5]],
            atol=1e-4,
        )


def test_strong_reduction_matches_an_area_resize() -> None:
    """1024² → 300²: the prescaled warp agrees with cv2.resize(INTER_AREA) of the image (no aliasing)."""
    rng = np.random.default_rng(4)
    image = rng.integers(0, 255, (1024, 1024, 3), dtype=np.uint8)  # white noise: worst case for aliasing
    warped = SampleTransform(output_size=300)(image, None, None, np.zeros((0, 4, 2), np.float32), index=0)
    expected = cv2.resize(image, (300, 300), interpolation=cv2.INTER_AREA).astype(float)
    error = np.abs(warped.rgb.astype(float) - expected)
    aliased = cv2.resize(image, (300, 300), interpolation=cv2.INTER_LINEAR).astype(float)
    assert error.mean() < 0.4 * np.abs(aliased - expected).mean()
    assert abs(warped.rgb.astype(float).std() - expected.std()) < 0.2 * expected.std()


def test_same_seed_same_item_and_epochs_differ() -> None:
    polygons = np.array([[[100, 100], [140, 100], [140, 110], [100, 110]]], np.float32)
    image = np.zeros((480, 640, 3), np.uint8)
    a = SampleTransform(300, 480, augment=True, seed=5)
    b = SampleTransform(300, 480, augment=True, seed=5)
    np.testing.assert_array_equal(a.matrix((480, 640), polygons, 7, 2), b.matrix((480, 640), polygons, 7, 2))
    assert not np.allclose(a.matrix((480, 640), polygons, 7, 2), a.matrix((480, 640), polygons, 7, 3))
    assert not np.allclose(
        a.matrix((480, 640), polygons, 7, 2),
        SampleTransform(300, 480, augment=True, seed=6).matrix((480, 640), polygons, 7, 2),
    )
    assert (
        a(image, None, None, polygons, 7, 2).polygons.tobytes()
        == b(image, None, None, polygons, 7, 2).polygons.tobytes()
    )


def test_zoom_and_rotation_ranges() -> None:
    transform = SampleTransform(300, 480, augment=True, seed=0)
    base = crop_resize_matrix((480, 640), 300, 480)[:2, :2]
    scales, angles, flips = [], [], 0
    for index in range(300):
        linear = transform.matrix((480, 640), np.zeros((0, 4, 2)), index)[:2, :2] @ np.linalg.inv(base)
        scales.append(math.sqrt(abs(np.linalg.det(linear))))
        flips += np.linalg.det(linear) < 0
        angles.append(math.atan2(-linear[1, 0], linear[0, 0]))
    assert 1.0 <= min(scales) and max(scales) <= 2.0 and max(scales) > 1.8  # zoom z in [0.5, 1] → ×1/z
    assert min(angles) < -2.8 and max(angles) > 2.8  # any angle
    assert 100 < flips < 200


def test_grasps_whose_centre_leaves_the_output_are_dropped() -> None:
    polygons = np.array(
        [
            [[10, 240], [30, 240], [30, 250], [10, 250]],  # x < 80: outside the crop
            [[300, 240], [340, 240], [340, 250], [300, 250]],  # inside
            [[520, 10], [580, 10], [580, 20], [520, 20]],
        ],
        np.float32,
    )  # centre x = 550: inside
    warped = SampleTransform(300, 480)(np.zeros((480, 640, 3), np.uint8), None, None, polygons, 0)
    assert len(warped.polygons) == 2
    np.testing.assert_allclose(
        warped.polygons.mean(axis=1)[0],
        [(320 - 79.5) * 300 / 480 - 0.5, (245 + 0.5) * 300 / 480 - 0.5],
        atol=1e-4,
    )


def test_gt_center_crop_centres_the_labels() -> None:
    """The legacy crop (label leak): the mean ground-truth centre maps to the output centre."""
    polygons = np.array(
        [[[200, 200], [240, 200], [240, 210], [200, 210]], [[260, 260], [300, 260], [300, 270], [260, 270]]],
        np.float32,
    )
    warped = SampleTransform(200, 200, crop="gt_center")(
        np.zeros((480, 640, 3), np.uint8), None, None, polygons, 0
    )
    np.testing.assert_allclose(warped.polygons.mean(axis=(0, 1)), [99.5, 99.5], atol=1e-4)


@pytest.fixture(scope="module")
def jacquard_aug(data_root: Path) -> JacquardDataset:
    return JacquardDataset(data_root / "jacquard", modality="rgb", augment=True, seed=11, cache="memory")


@pytest.mark.parametrize("epoch", [0, 1, 2])
def test_augmented_targets_decode_to_a_transformed_polygon(jacquard_aug: JacquardDataset, epoch: int) -> None:
    index = 5 + epoch  # scene 1d7830c5: a compact object, few grasps
    item = jacquard_aug[(epoch, index)]
    maps = {key: item[key][None] for key in ("q", "cos", "sin", "width")}
    top = decode(maps, k=1, smooth_sigma=0.0)[0, 0]
    grasps = polygons_to_grasps(item["polygons"].double())
    centre_error = torch.linalg.norm(grasps[:, :2] - top[:2].double(), dim=1)
    angle_error = angle_difference(grasps[:, 2], top[2].double())
    match = (centre_error <= 2.0) & (angle_error <= math.radians(5.0))
    assert bool(match.any()), f"top grasp {top.tolist()} matches no transformed polygon"


def test_augmented_polygons_stay_on_the_transformed_mask(jacquard_aug: JacquardDataset) -> None:
    agree = total = 0
    for epoch, index in [(0, 0), (1, 8), (2, 13), (3, 18)]:
        raw = jacquard_aug.read(index)
        transform = jacquard_aug.transform
        warped = transform(raw.rgb, None, raw.mask, raw.polygons, index, epoch)
        points = raw.polygons.reshape(-1, 2)
        points = np.concatenate([points, raw.polygons.mean(axis=1)])
        moved = apply_matrix(points, warped.matrix)
        inside = (
            (moved >= 1).all(axis=1)
            & (moved < 298).all(axis=1)
            & (points >= 0).all(axis=1)
            & (points < 1023).all(axis=1)
        )
        before = raw.mask[np.round(points[inside, 1]).astype(int), np.round(points[inside, 0]).astype(int)]
        after = warped.mask[np.round(moved[inside, 1]).astype(int), np.round(moved[inside, 0]).astype(int)]
        agree += int((before == after).sum())
        total += int(inside.sum())
        # dataset item polygons are exactly the warped ones
        np.testing.assert_allclose(jacquard_aug[(epoch, index)]["polygons"].numpy(), warped.polygons)
    assert total > 500 and agree / total >= 0.95


def test_cornell_augmented_item_decodes_to_its_polygons(data_root: Path) -> None:
    dataset = CornellDataset(
        data_root / "cornell", augment=True, seed=3, cache=None, representation=GaussianEncoder()
    )
    hits = 0
    for index in (0, 10, 20, 30):
        item = dataset[(4, index)]
        if len(item["polygons"]) == 0:
            continue
        top = decode({key: item[key][None] for key in ("q", "cos", "sin", "width")}, k=1, smooth_sigma=0.0)[
            0, 0
        ]
        grasps = polygons_to_grasps(item["polygons"].double())
        match = (torch.linalg.norm(grasps[:, :2] - top[:2].double(), dim=1) <= 2.0) & (
            angle_difference(grasps[:, 2], top[2].double()) <= math.radians(5.0)
        )
        hits += int(bool(match.any()))
    assert hits >= 3
