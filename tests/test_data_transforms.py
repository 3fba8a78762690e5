"""Sample transforms: eval crop against cv2.resize; the albumentations augmentation keeps images and labels
together, is reproducible by (seed, epoch, index), and its photometric part touches only values."""

from __future__ import annotations

import functools
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from effgrasp.data.cornell import CornellDataset
from effgrasp.data.datamodule import GraspDataModule
from effgrasp.data.jacquard import JacquardDataset
from effgrasp.data.transforms import SampleTransform
from effgrasp.data.warp import apply_matrix, crop_resize_matrix
from effgrasp.decoding import decode
from effgrasp.geometry import angle_difference, polygons_to_grasps
from effgrasp.representation import GaussianEncoder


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


# --- the albumentations train transform ---------------------------------------------------------------------
SOURCE = (480, 640)
# A grasp at 30° (counter-clockwise as seen), opening 120 px, jaw 24 px, centred at source (380, 240).
GRASP = np.array(
    [
        [
            380 - 60 * math.cos(math.pi / 6) - 12 * math.sin(math.pi / 6),
            240 + 60 * math.sin(math.pi / 6) - 12 * math.cos(math.pi / 6),
        ],
        [
            380 + 60 * math.cos(math.pi / 6) - 12 * math.sin(math.pi / 6),
            240 - 60 * math.sin(math.pi / 6) - 12 * math.cos(math.pi / 6),
        ],
        [
            380 + 60 * math.cos(math.pi / 6) + 12 * math.sin(math.pi / 6),
            240 - 60 * math.sin(math.pi / 6) + 12 * math.cos(math.pi / 6),
        ],
        [
            380 - 60 * math.cos(math.pi / 6) + 12 * math.sin(math.pi / 6),
            240 + 60 * math.sin(math.pi / 6) + 12 * math.cos(math.pi / 6),
        ],
    ],
    np.float32,
)
EVAL_CENTRE = ((380 - 79.5) * 300 / 480 - 0.5, (240 + 0.5) * 300 / 480 - 0.5)  # (187.3125, 149.8125)


def _scene(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A textured rgb, a depth plane with a bump, and the GRASP's filled polygon as the mask and red channel."""
    rng = np.random.default_rng(seed)
    rgb = cv2.GaussianBlur(rng.integers(0, 255, (*SOURCE, 3), dtype=np.uint8), (0, 0), 3)
    mask = np.zeros(SOURCE, np.uint8)
    cv2.fillPoly(mask, [np.round(GRASP * 16).astype(np.int32)], 1, shift=4)
    rgb[..., 0] = mask * 255
    yy, xx = np.mgrid[: SOURCE[0], : SOURCE[1]]
    depth = (0.7 - 0.05 * np.exp(-((xx - 320) ** 2 + (yy - 240) ** 2) / 5000.0)).astype(np.float32)
    return rgb, depth, mask


def _raster(polygon: np.ndarray, size: int = 300) -> np.ndarray:
    out = np.zeros((size, size), np.uint8)
    cv2.fillPoly(out, [np.round(polygon * 16).astype(np.int32)], 1, shift=4)
    return out


def _orientation(binary: np.ndarray) -> tuple[float, float, float]:
    """``(cx, cy, angle)`` of a bar from image moments; angle counter-clockwise as seen, modulo π."""
    m = cv2.moments(binary.astype(np.uint8), binaryImage=True)
    theta = 0.5 * math.atan2(2 * m["mu11"], m["mu20"] - m["mu02"])  # y down
    return m["m10"] / m["m00"], m["m01"] / m["m00"], -theta


def _wrap(angle: float) -> float:
    return (angle + math.pi / 2) % math.pi - math.pi / 2


@pytest.mark.parametrize("key", [(0, 0, 1.0), (1, 3, 1.0), (2, 7, 1.0), (5, 11, 2.0), (9, 2, 2.0)])
def test_warped_polygon_covers_the_warped_mask(key: tuple[int, int, float]) -> None:
    """The polygon drawn into the mask and the red channel before augmentation: IoU >= 0.9 after."""
    rgb, depth, mask = _scene()
    transform = SampleTransform(300, 480, augment=True, seed=4, resolution=key[2])
    warped = transform(rgb, depth, mask, GRASP[None], index=key[1], epoch=key[0])
    assert len(warped.polygons) == 1
    drawn = _raster(warped.polygons[0]).astype(bool)
    for image in (warped.mask > 0, warped.rgb[..., 0] > 127):
        iou = (drawn & image).sum() / (drawn | image).sum()
        assert iou >= 0.9, f"IoU {iou:.3f} at key {key}"
    # the recovered matrix is the map the image went through
    reference = cv2.warpAffine(mask, warped.matrix[:2], (300, 300), flags=cv2.INTER_NEAREST)
    assert (reference != warped.mask).mean() < 0.01
    np.testing.assert_allclose(apply_matrix(GRASP, warped.matrix), warped.polygons[0], atol=0.05)


def test_pure_rotation_moves_centre_and_angle_as_worked_by_hand() -> None:
    """No zoom, shift or flip: the centre turns about the output centre by the image's own rotation φ
    (measured on the warped bar), and the grasp angle becomes 30° + φ."""
    rgb, depth, mask = _scene()
    transform = SampleTransform(
        300, 480, augment=True, zoom_range=(1.0, 1.0), max_translation=0.0, flip=False
    )
    rotations = []
    for index in range(6):
        warped = transform(rgb, None, mask, GRASP[None], index)
        if len(warped.polygons) == 0:
            continue
        cx, cy, bar_angle = _orientation(warped.mask)
        phi = _wrap(bar_angle - math.pi / 6)
        if abs(abs(phi) - math.pi / 2) < 0.2:
            continue  # φ and φ ± π are the same bar; keep the test unambiguous
        # φ is only known modulo π from the bar; the centre decides between φ and φ + π
        dx, dy = EVAL_CENTRE[0] - 149.5, EVAL_CENTRE[1] - 149.5
        candidates = []
        for turn in (phi, phi + math.pi):
            c, s = math.cos(turn), math.sin(turn)
            candidates.append((149.5 + c * dx + s * dy, 149.5 - s * dx + c * dy))
        centre = warped.polygons[0].mean(axis=0)
        error = min(math.hypot(centre[0] - x, centre[1] - y) for x, y in candidates)
        assert error < 1.0
        assert math.hypot(centre[0] - cx, centre[1] - cy) < 1.0
        grasp = polygons_to_grasps(torch.from_numpy(warped.polygons))[0]
        assert abs(_wrap(float(grasp[2]) - (math.pi / 6 + phi))) < math.radians(1.0)
        assert float(grasp[3]) == pytest.approx(120 * 300 / 480, abs=0.05)  # no zoom: length scales by 0.625
        rotations.append(phi)
    assert len(rotations) >= 3 and np.ptp(rotations) > 0.5


def test_flip_mirrors_centre_and_negates_angle() -> None:
    """Flip only: x → 299 - x about the output centre, 30° → -30°; unflipped items equal the eval map."""
    rgb, depth, mask = _scene()
    transform = SampleTransform(
        300, 480, augment=True, zoom_range=(1.0, 1.0), max_translation=0.0, rotate=False
    )
    seen = set()
    for index in range(12):
        warped = transform(rgb, depth, None, GRASP[None], index)
        grasp = polygons_to_grasps(torch.from_numpy(warped.polygons.astype(np.float64)))[0].numpy()
        flipped = np.linalg.det(warped.matrix[:2, :2]) < 0
        seen.add(bool(flipped))
        if flipped:
            np.testing.assert_allclose(grasp[:2], [299 - EVAL_CENTRE[0], EVAL_CENTRE[1]], atol=0.02)
            assert grasp[2] == pytest.approx(-math.pi / 6, abs=1e-4)
        else:
            np.testing.assert_allclose(grasp[:2], EVAL_CENTRE, atol=0.02)
            assert grasp[2] == pytest.approx(math.pi / 6, abs=1e-4)
        cx, _, bar = _orientation(warped.rgb[..., 0] > 127)
        assert cx == pytest.approx(grasp[0], abs=1.0) and _wrap(bar - grasp[2]) == pytest.approx(0, abs=0.02)
    assert seen == {True, False}


def test_zoom_rotation_flip_and_shift_ranges() -> None:
    transform = SampleTransform(300, 480, augment=True, seed=0, photometric=False)
    image = np.zeros((*SOURCE, 3), np.uint8)
    base = crop_resize_matrix(SOURCE, 300, 480)
    scales, angles, shifts, flips = [], [], [], 0
    for index in range(200):
        random_part = transform(
            image, None, None, np.zeros((0, 4, 2), np.float32), index
        ).matrix @ np.linalg.inv(base)
        linear = random_part[:2, :2]
        scales.append(math.sqrt(abs(np.linalg.det(linear))))
        flips += np.linalg.det(linear) < 0
        angles.append(math.atan2(-linear[1, 0], linear[0, 0]))
        shifts.append(np.abs(apply_matrix(np.array([149.5, 149.5]), random_part) - 149.5).max())
    assert 1.0 - 1e-3 <= min(scales) and max(scales) <= 2.0 + 1e-3 and max(scales) > 1.9  # zoom z in [0.5, 1]
    assert min(scales) < 1.1
    assert min(angles) < -2.8 and max(angles) > 2.8  # any angle
    assert 60 < flips < 140
    assert max(shifts) <= 0.1 * 300 + 0.5 and max(shifts) > 20  # up to 10 % of the output side per axis


def test_augmented_drop_rule_uses_the_warped_centre() -> None:
    """Grasps spread over the image: kept ⇔ the mapped centre lies in [-½, S-½)²; some of each."""
    rng = np.random.default_rng(0)
    centres = rng.uniform([0, 0], [640, 480], size=(60, 2))
    offsets = np.array([[-10, -4], [10, -4], [10, 4], [-10, 4]], np.float32)
    polygons = (centres[:, None, :] + offsets).astype(np.float32)
    transform = SampleTransform(300, 480, augment=True, seed=2, photometric=False)
    kept_total = dropped_total = 0
    for index in range(8):
        warped = transform(np.zeros((*SOURCE, 3), np.uint8), None, None, polygons, index)
        moved = apply_matrix(polygons.reshape(-1, 2), warped.matrix).reshape(-1, 4, 2)
        mean = moved.mean(axis=1)
        inside = (mean >= -0.5).all(axis=1) & (mean < 299.5).all(axis=1)
        np.testing.assert_allclose(warped.polygons, moved[inside], atol=0.05)
        kept_total += int(inside.sum())
        dropped_total += int((~inside).sum())
    assert kept_total > 50 and dropped_total > 50


def test_same_key_is_byte_identical_and_other_keys_differ() -> None:
    rgb, depth, mask = _scene()
    polygons = GRASP[None]

    def item(seed: int, epoch: int, index: int) -> bytes:
        warped = SampleTransform(300, 480, augment=True, seed=seed)(rgb, depth, mask, polygons, index, epoch)
        return b"".join(a.tobytes() for a in (warped.rgb, warped.depth, warped.mask, warped.polygons))

    first = item(5, 2, 7)
    assert item(5, 2, 7) == first  # a fresh transform, as in another worker
    transform = SampleTransform(300, 480, augment=True, seed=5)
    transform(rgb, depth, mask, polygons, 3, 1)  # an earlier call leaves no state behind
    again = transform(rgb, depth, mask, polygons, 7, 2)
    assert b"".join(a.tobytes() for a in (again.rgb, again.depth, again.mask, again.polygons)) == first
    assert len({first, item(5, 3, 7), item(5, 2, 8), item(6, 2, 7)}) == 4


def test_photometric_changes_values_not_geometry() -> None:
    rgb, depth, mask = _scene()
    for index in range(4):
        on = SampleTransform(300, 480, augment=True, seed=1, depth_holes=0)(
            rgb, depth, mask, GRASP[None], index
        )
        off = SampleTransform(300, 480, augment=True, seed=1, photometric=False)(
            rgb, depth, mask, GRASP[None], index
        )
        assert on.polygons.tobytes() == off.polygons.tobytes() and np.array_equal(on.matrix, off.matrix)
        assert np.array_equal(on.mask, off.mask)
        assert np.abs(on.rgb.astype(int) - off.rgb.astype(int)).mean() > 1.0  # colours moved...
        edges = lambda image: cv2.Canny(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), 50, 150) > 0  # noqa: E731
        red_on, red_off = on.rgb[..., 0] > 127, off.rgb[..., 0] > 127  # ...the drawn polygon did not
        assert (red_on ^ red_off).mean() < 0.01
        assert edges(on.rgb).sum() > 0 and edges(off.rgb).sum() > 0
        noise = on.depth - off.depth
        assert noise.std() == pytest.approx(0.002, rel=0.2) and abs(noise.mean()) < 2e-4


def test_depth_holes_are_inpainted_and_never_reach_the_network_as_nan_or_zero() -> None:
    rgb, depth, mask = _scene()
    depth[100:140, 300:360] = (
        np.nan
    )  # a hole the reader did not fill (readers inpaint; NaN stays NaN when warped)
    holes_seen = 0
    for index in range(8):
        kwargs = dict(augment=True, seed=0, depth_noise=0.0, depth_holes=8, hole_size=8)
        on = SampleTransform(300, 480, **kwargs)(rgb, depth, None, GRASP[None], index)
        assert np.isfinite(on.depth).all() and (on.depth > 0.5).all()
        off = SampleTransform(300, 480, augment=True, seed=0, photometric=False)(
            rgb, depth, None, GRASP[None], index
        )
        changed = np.abs(on.depth - np.nan_to_num(off.depth)) > 1e-6
        holes_seen += bool(changed.any())
        if (
            np.isfinite(off.depth).all() and (off.depth > 0).all()
        ):  # holes only: small, filled near the surface
            assert changed.mean() < 0.01 and np.abs(on.depth - off.depth).max() < 0.05
    assert holes_seen >= 2


def test_eval_reader_never_augments_train_reader_does(data_root: Path) -> None:
    module = GraspDataModule(
        functools.partial(CornellDataset, crop_size=480),
        root=str(data_root / "cornell"),
        augment=True,
        photometric=True,
        cache=None,
    )
    train, evaluation = module.train_dataset.transform, module.eval_dataset.transform
    assert train.augment and train.photometric
    assert not evaluation.augment and not evaluation.photometric
    item = module.eval_dataset[(3, 0)]
    assert torch.equal(item["image"], module.eval_dataset[(0, 0)]["image"])  # eval: epoch-independent
    assert torch.isfinite(module.train_dataset[(3, 0)]["image"]).all()


def test_flip_zoom_rotation_and_shift_are_drawn_independently() -> None:
    """One random stream for the whole pipeline: the flip's coin is not the affine's first draw."""
    transform = SampleTransform(300, 480, augment=True, seed=1, photometric=False)
    base = crop_resize_matrix(SOURCE, 300, 480)
    rows = []
    for index in range(300):
        warped = transform(
            np.zeros((*SOURCE, 3), np.uint8), None, None, np.zeros((0, 4, 2), np.float32), index
        )
        random_part = warped.matrix @ np.linalg.inv(base)
        linear = random_part[:2, :2]
        shift = apply_matrix(np.array([149.5, 149.5]), random_part) - 149.5
        flipped = float(np.linalg.det(linear) < 0)
        rows.append(
            [flipped, math.sqrt(abs(np.linalg.det(linear))), math.atan2(-linear[1, 0], linear[0, 0]), *shift]
        )
    rows = np.array(rows)
    correlation = np.corrcoef(rows.T)[0, 1:]
    assert np.abs(correlation).max() < 0.2, correlation


@pytest.mark.parametrize("modality", ["rgbd", "d"])
def test_depth_is_warped_like_rgb_without_clipping_or_border_values(modality: str) -> None:
    """Depth in metres above 1 survives (no [0, 1] clipping); the border repeats edge values (replicate)."""
    rgb, _, _ = _scene()
    yy, xx = np.mgrid[: SOURCE[0], : SOURCE[1]]
    depth = (1.2 + 0.3 * xx / 639.0).astype(np.float32)  # a ramp 1.2 .. 1.5 m
    transform = SampleTransform(300, 480, augment=True, seed=3, photometric=False)
    for index in range(6):
        warped = transform(rgb if modality == "rgbd" else None, depth, None, GRASP[None], index)
        assert warped.depth.min() >= 1.2 - 1e-4 and warped.depth.max() <= 1.5 + 1e-4
        reference = cv2.warpAffine(
            depth, warped.matrix[:2], (300, 300), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        assert np.abs(warped.depth - reference).max() < 0.01


def test_gt_center_crop_under_augmentation_still_centres_the_labels() -> None:
    """Legacy crop + augmentation: with the random part switched off the labels' mean centre lands on the
    output centre (to the ½ px the canvas is rounded to), and the image agrees with the eval warp."""
    rgb, _, mask = _scene()
    kwargs = dict(zoom_range=(1.0, 1.0), max_translation=0.0, rotate=False, flip=False, photometric=False)
    augmented = SampleTransform(300, 480, crop="gt_center", augment=True, **kwargs)(
        rgb, None, mask, GRASP[None], 0
    )
    plain = SampleTransform(300, 480, crop="gt_center")(rgb, None, mask, GRASP[None], 0)
    np.testing.assert_allclose(
        augmented.polygons.mean(axis=(0, 1)), plain.polygons.mean(axis=(0, 1)), atol=0.5
    )
    assert (augmented.mask != plain.mask).mean() < 0.01
