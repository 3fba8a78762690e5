"""Depth-map operations (effgrasp/data/depth.py): noise only where depth is valid, hole filling (whole map
and hole by hole), resampling a frame with holes from its valid pixels, the ggcnn inpainting, and the seeded
training holes (``punch_holes``)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from effgrasp.data.depth import add_depth_noise, fill_holes, inpaint_depth, punch_holes, resample_depth
from effgrasp.data.transforms import SampleTransform


def test_depth_noise_only_where_depth_is_valid() -> None:
    depth = np.full((100, 120), 0.8, np.float32)
    depth[10:30, 10:40] = 0.0
    depth[50:60, 70:90] = np.nan
    noisy = add_depth_noise(depth, 0.002, seed=3)
    valid = np.isfinite(depth) & (depth > 0)
    assert np.array_equal(noisy[~valid & np.isfinite(depth)], depth[~valid & np.isfinite(depth)])
    assert np.isnan(noisy[50:60, 70:90]).all()
    assert (noisy[valid] - 0.8).std() == pytest.approx(0.002, rel=0.1)
    assert np.array_equal(add_depth_noise(depth, 0.002, seed=3), noisy, equal_nan=True)


def test_many_holes_fill_as_one_whole_map_inpainting() -> None:
    depth = np.full((120, 160), 0.6, np.float32)
    depth[np.random.default_rng(0).random(depth.shape) < 0.05] = 0.0  # hundreds of 1-px holes
    np.testing.assert_array_equal(fill_holes(depth), inpaint_depth(depth))


@pytest.mark.parametrize("shape", [(480, 640), (1080, 1440)])  # a direct warp; an area reduction first
def test_depth_with_holes_resamples_from_its_valid_pixels(shape: tuple[int, int]) -> None:
    """A tilted plane with isolated holes, a 40 px block of them, NaN / inf / 0 holes: the eval resampling
    lands on the plane itself (the analytic depth at each output pixel's source point) and leaves no hole;
    without holes it is the plain resampling."""
    height, width = shape
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)

    def plane(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return 0.6 + 1e-4 * x - 5e-5 * y

    depth = plane(xs, ys).astype(np.float32)
    transform = SampleTransform(300)
    clean = transform(None, depth, None, np.zeros((0, 4, 2), np.float32), 0)
    holey = depth.copy()
    rng = np.random.default_rng(1)
    holey[rng.random(shape) < 0.03] = 0.0
    holey[100:140, 300:340] = np.nan
    holey[5, 5], holey[7, 9] = np.inf, -1.0
    warped = transform(None, holey, None, np.zeros((0, 4, 2), np.float32), 0)
    assert np.isfinite(warped.depth).all() and (warped.depth > 0).all()
    out_y, out_x = np.mgrid[0:300, 0:300].astype(np.float64)
    inverse = np.linalg.inv(warped.matrix)
    source_x = inverse[0, 0] * out_x + inverse[0, 2]
    source_y = inverse[1, 1] * out_y + inverse[1, 2]
    truth = plane(np.clip(source_x, 0, width - 1), np.clip(source_y, 0, height - 1))
    error = np.abs(warped.depth - truth)
    block = (source_x > 290) & (source_x < 350) & (source_y > 90) & (source_y < 150)
    assert error[~block].max() < 2e-4  # metres: the isolated holes vanish
    inpainted_first = transform(None, inpaint_depth(holey), None, np.zeros((0, 4, 2), np.float32), 0).depth
    assert error[block].max() < 1.5 * np.abs(inpainted_first - truth)[block].max() + 1e-4  # as good as before
    assert error.max() < 3e-3
    assert np.abs(clean.depth - truth).max() < 2e-4
    size = (300, 300)
    np.testing.assert_array_equal(resample_depth(depth, warped.matrix, None, size) if shape == (480, 640) else
                                  clean.depth, clean.depth)
    assert not resample_depth(np.full(shape, np.nan, np.float32), warped.matrix, None, size).any()  # all holes


def test_inpaint_fills_holes_of_a_smooth_ramp() -> None:
    ramp = np.add.outer(np.linspace(0.5, 0.8, 60), np.linspace(0.0, 0.1, 80)).astype(np.float32)
    holed = ramp.copy()
    holed[20:24, 30:35] = np.nan
    holed[40, 10:12] = 0.0
    filled = inpaint_depth(holed)
    keep = np.isfinite(holed) & (holed > 0)
    np.testing.assert_allclose(filled[keep], ramp[keep], rtol=1e-5)
    np.testing.assert_allclose(filled[~keep], ramp[~keep], atol=0.01)


def _bump_plane() -> np.ndarray:
    """A 0.7 m plane with a 5 cm Gaussian bump, made at 480 x 640 and resized to (300, 300) float32 metres."""
    yy, xx = np.mgrid[:480, :640]
    depth = (0.7 - 0.05 * np.exp(-((xx - 320) ** 2 + (yy - 240) ** 2) / 5000.0)).astype(np.float32)
    return cv2.resize(depth, (300, 300))


def test_windowed_hole_filling_matches_inpainting_the_whole_map() -> None:
    depth = _bump_plane()
    depth[40:48, 60:66] = 0.0
    depth[200:203, 100:108] = np.nan
    depth[0:5, 295:300] = 0.0  # at the border
    np.testing.assert_allclose(fill_holes(depth), inpaint_depth(depth), atol=1e-4)
    assert np.isfinite(fill_holes(depth)).all()


def test_punched_holes_are_seeded_rectangles_and_their_boxes_fill_as_the_search_does() -> None:
    depth = _bump_plane()
    punched_any = 0
    for seed in range(12):
        holed, boxes = punch_holes(depth, max_holes=4, max_size=8, seed=seed)
        again, boxes_again = punch_holes(depth, max_holes=4, max_size=8, seed=seed)
        assert np.array_equal(holed, again) and np.array_equal(boxes, boxes_again)
        zeros = holed == 0
        drawn = np.zeros_like(zeros)
        for x0, y0, x1, y1 in boxes:
            assert 2 <= x1 - x0 <= 8 and 2 <= y1 - y0 <= 8 and x0 >= 0 and y0 >= 0 and x1 <= 300 and y1 <= 300
            drawn[y0:y1, x0:x1] = True
        assert np.array_equal(zeros, drawn) and len(boxes) <= 4  # holes exactly on the boxes, depth untouched
        assert np.array_equal(holed[~drawn], depth[~drawn])
        np.testing.assert_array_equal(fill_holes(holed, boxes=boxes), fill_holes(holed))
        punched_any += bool(len(boxes))
    assert 3 <= punched_any <= 9  # probability ½
    assert not len(punch_holes(depth, max_holes=0, max_size=8, seed=0)[1])
