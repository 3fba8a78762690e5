"""The batched decoder (effgrasp/decoding.py): top-k order and padding, NMS radius and threshold, smoothing
and peaks against scipy, exact ties, no autograd."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import ndimage

from effgrasp.decoding import decode
from effgrasp.geometry import angle_difference, grasps_to_polygons
from effgrasp.representation import encode_gaussian

SHAPE = (120, 140)


def _polys(*grasps: tuple[float, float, float, float, float]) -> torch.Tensor:
    return grasps_to_polygons(torch.tensor(grasps, dtype=torch.float64))


def _maps_batch(*maps: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {key: torch.stack([m[key] for m in maps])[:, None] for key in ("q", "cos", "sin", "width")}


def _assert_found_in_order(out: torch.Tensor, values: np.ndarray, peak: np.ndarray):
    """The rows of ``out`` ``(k, 6)`` with a score sit exactly on the ``peak`` pixels ``(H, W)`` bool, by
    descending ``values`` (ties by flat index); returns ``(those rows, their ys, their xs)``."""
    ys, xs = np.nonzero(peak)
    order = np.argsort(-values[ys, xs], kind="stable")
    found = out[out[:, 5] > 0]
    np.testing.assert_array_equal(found[:, :2].numpy(), np.stack([xs[order], ys[order]], 1).astype(np.float32))
    return found, ys[order], xs[order]


def test_decode_batch_topk_order_and_padding() -> None:
    images = [
        [(30.0, 30.0, 0.1, 40.0, 20.0), (100.0, 80.0, -0.6, 50.0, 24.0)],
        [(90.0, 40.0, 1.0, 30.0, 16.0)],
        [],
    ]
    maps = []
    for grasps in images:
        m = encode_gaussian(_polys(*grasps) if grasps else torch.zeros(0, 4, 2), SHAPE, T=8.0)
        maps.append(m)
    maps[0]["q"][60:, :] *= 0.6  # the second grasp of image 0 has the lower score
    out = decode(_maps_batch(*maps), k=3, smooth_sigma=0.0)
    assert out.shape == (3, 3, 6)
    np.testing.assert_allclose(out[0, 0, :2].numpy(), [30.0, 30.0])
    np.testing.assert_allclose(out[0, 1, :2].numpy(), [100.0, 80.0])
    assert out[0, 0, 5] == pytest.approx(1.0) and out[0, 1, 5] == pytest.approx(0.6)
    assert out[0, 1, 2].item() == pytest.approx(-0.6, abs=1e-5)
    assert (out[0, 2] == 0).all()
    np.testing.assert_allclose(out[1, 0, :3].numpy(), [90.0, 40.0, 1.0], atol=1e-5)
    assert out[1, 0, 3].item() == pytest.approx(30.0, abs=1e-4)
    assert (out[1, 1:] == 0).all()
    assert (out[2] == 0).all()  # no peak above the threshold
    assert (out[:, :-1, 5] >= out[:, 1:, 5]).all()  # sorted by score


def test_decode_min_distance_and_threshold() -> None:
    q = torch.zeros(1, 1, 60, 60)
    q[0, 0, 20, 20] = 0.9
    q[0, 0, 20, 26] = 0.8  # within min_distance=10 of a higher peak: suppressed
    q[0, 0, 45, 45] = 0.7
    q[0, 0, 5, 50] = 0.05  # below threshold
    maps = {"q": q, "cos": torch.ones_like(q), "sin": torch.zeros_like(q), "width": torch.full_like(q, 0.2)}
    out = decode(maps, k=4, min_distance=10, threshold=0.1, smooth_sigma=0.0)
    np.testing.assert_allclose(out[0, :2, :2].numpy(), [[20.0, 20.0], [45.0, 45.0]])
    assert (out[0, 2:] == 0).all()
    out = decode(maps, k=4, min_distance=3, threshold=0.01, smooth_sigma=0.0)
    np.testing.assert_allclose(out[0, :, :2].numpy(), [[20, 20], [26, 20], [45, 45], [50, 5]])
    np.testing.assert_allclose(out[0, :, 3].numpy(), 30.0, rtol=1e-6)


def test_decode_smoothing_matches_scipy() -> None:
    gen = torch.Generator().manual_seed(0)
    raw = {key: torch.rand(2, 1, 64, 80, generator=gen) for key in ("q", "cos", "sin", "width")}
    raw["cos"] = raw["cos"] * 2 - 1
    raw["sin"] = raw["sin"] * 2 - 1
    out = decode(raw, k=5, min_distance=6, threshold=0.0, smooth_sigma=2.5, max_width_px=100.0, jaw_ratio=0.3)
    smooth = {
        key: ndimage.gaussian_filter(
            val.numpy()[:, 0].astype(np.float64), sigma=(0, 2.5, 2.5), mode="mirror", truncate=4.0
        )
        for key, val in raw.items()
    }
    for b in range(2):
        rows = out[b].numpy()
        assert (rows[:, 5] > 0).all()
        xs, ys = rows[:, 0].astype(int), rows[:, 1].astype(int)
        np.testing.assert_allclose(rows[:, 5], smooth["q"][b, ys, xs], atol=1e-5)
        angle = 0.5 * np.arctan2(smooth["sin"][b, ys, xs], smooth["cos"][b, ys, xs])
        np.testing.assert_allclose(
            angle_difference(torch.from_numpy(rows[:, 2]).double(), torch.from_numpy(angle)).numpy(),
            0,
            atol=1e-4,
        )
        np.testing.assert_allclose(rows[:, 3], smooth["width"][b, ys, xs] * 100.0, atol=1e-3)
        np.testing.assert_allclose(rows[:, 4], rows[:, 3] * 0.3, rtol=1e-6)
        # each is a local maximum of the smoothed q in its window (up to the 1e-3 tie-break weight)
        local_max = ndimage.maximum_filter(smooth["q"][b], size=13, mode="constant", cval=-np.inf)
        assert (smooth["q"][b, ys, xs] >= local_max[ys, xs] - 2e-3).all()
        # and no two chosen peaks lie within min_distance of each other
        d = np.maximum(np.abs(xs[:, None] - xs[None]), np.abs(ys[:, None] - ys[None]))
        assert (d[~np.eye(5, dtype=bool)] > 6).all()


def test_decode_isolated_peaks_match_maximum_filter() -> None:
    """Distinct smooth peaks: the decoder finds exactly the scipy maximum-filter peaks, in score order."""
    rng = np.random.default_rng(1)
    grasps = [(float(x), float(y), 0.0, 30.0, 30.0) for x, y in rng.uniform(5, 115, (12, 2)).round()]
    maps = encode_gaussian(_polys(*grasps), (120, 120), T=6.0)
    q = maps["q"].numpy() * np.linspace(0.5, 1.0, 120)[None, :]  # distinct heights
    maps["q"] = torch.from_numpy(q.astype(np.float32))
    out = decode(_maps_batch(maps), k=20, min_distance=4, threshold=0.1, smooth_sigma=0.0)[0]
    peak = (q == ndimage.maximum_filter(q, size=9, mode="constant", cval=-np.inf)) & (q >= 0.1)
    _assert_found_in_order(out, q, peak)


def test_decode_runs_without_grad() -> None:
    q = torch.rand(1, 1, 32, 32, requires_grad=True)
    maps = {"q": q, "cos": q * 0 + 1, "sin": q * 0, "width": q * 0 + 0.1}
    assert not decode(maps).requires_grad


def test_decode_breaks_an_exact_tie_by_the_surroundings() -> None:
    """Two pixels with exactly the same q in one window: the one on the higher surroundings wins, once."""
    q = torch.zeros(1, 1, 60, 60)
    q[0, 0, 20:40, 20:40] = 0.3  # a raised block
    q[0, 0, 30, 30] = 0.9  # inside the block
    q[0, 0, 30, 19] = 0.9  # just outside it, same value, 11 px away: in the same window
    maps = {"q": q, "cos": torch.ones_like(q), "sin": torch.zeros_like(q), "width": torch.full_like(q, 0.2)}
    out = decode(maps, k=3, min_distance=12, threshold=0.5, smooth_sigma=0.0)
    np.testing.assert_allclose(out[0, 0, :2].numpy(), [30.0, 30.0])
    assert (out[0, 1:] == 0).all()
    # far apart (beyond min_distance) both are peaks, the lower flat index first on equal scores
    out = decode(maps, k=3, min_distance=5, threshold=0.5, smooth_sigma=0.0)
    np.testing.assert_allclose(out[0, :2, :2].numpy(), [[19.0, 30.0], [30.0, 30.0]])


def test_decode_smoothed_peaks_match_scipy_maximum_filter() -> None:
    """Well separated bumps with distinct heights, smoothed: the same peaks as scipy's blur + maximum filter."""
    rng = np.random.default_rng(2)
    centres = [(float(x), float(y)) for x in range(15, 140, 30) for y in range(15, 120, 30)]
    grasps = [(x + rng.uniform(-3, 3), y + rng.uniform(-3, 3), 0.3, 24.0, 24.0) for x, y in centres]
    q = encode_gaussian(_polys(*grasps), SHAPE, T=5.0)["q"].numpy() * np.linspace(0.4, 1.0, SHAPE[1])[None]
    maps = {"q": torch.from_numpy(q.astype(np.float32))[None, None]}
    maps.update({key: torch.zeros_like(maps["q"]) for key in ("cos", "sin", "width")})
    out = decode(maps, k=40, min_distance=8, threshold=0.1, smooth_sigma=2.0)[0]
    s = ndimage.gaussian_filter(q.astype(np.float64), 2.0, mode="mirror", truncate=4.0)
    peak = (s == ndimage.maximum_filter(s, size=17, mode="constant", cval=-np.inf)) & (s >= 0.1)
    found, ys, xs = _assert_found_in_order(out, s, peak)
    np.testing.assert_allclose(found[:, 5].numpy(), s[ys, xs], atol=1e-5)
