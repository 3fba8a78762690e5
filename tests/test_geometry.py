"""Geometry: grasp <-> polygon conversion, angle arithmetic, and exact polygon IoU against shapely."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from effgrasp.geometry import (
    angle_difference,
    grasps_to_polygons,
    pairwise_polygon_iou,
    polygon_iou,
    polygons_to_grasps,
    wrap_angle,
)

K_MAX = 8  # vertex count of the random test polygons (convex hulls padded by repeating a vertex)


def _rectangle(rng: np.random.Generator, centre: np.ndarray | None = None) -> np.ndarray:
    """A random rotated rectangle (4, 2), sides 1..200 px, as corner coordinates written out by hand."""
    c = rng.uniform(-60, 360, 2) if centre is None else centre
    length, jaw = rng.uniform(1, 200, 2)
    a = rng.uniform(-math.pi, math.pi)
    eu = np.array([math.cos(a), -math.sin(a)])
    ev = np.array([math.sin(a), math.cos(a)])
    return np.stack(
        [c + s * length / 2 * eu + t * jaw / 2 * ev for s, t in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    )


def _hull(rng: np.random.Generator, centre: np.ndarray | None = None) -> np.ndarray:
    """Convex hull of random points (3..8 vertices) padded to K_MAX vertices by repeating the last one."""
    c = rng.uniform(-60, 360, 2) if centre is None else centre
    scale = rng.uniform(1, 200)
    while True:
        pts = c + rng.uniform(-0.5, 0.5, (rng.integers(3, 12), 2)) * scale * rng.uniform(0.3, 1.0, 2)
        try:
            hull = pts[ConvexHull(pts).vertices]
        except Exception:  # noqa: BLE001 - degenerate random draw, try again
            continue
        if len(hull) <= K_MAX:
            break
    return np.concatenate([hull, np.repeat(hull[-1:], K_MAX - len(hull), axis=0)])


def _pad(poly: np.ndarray) -> np.ndarray:
    return np.concatenate([poly, np.repeat(poly[-1:], K_MAX - len(poly), axis=0)])


def _random_polygon(rng: np.random.Generator, centre: np.ndarray | None = None) -> np.ndarray:
    return _pad(_rectangle(rng, centre)) if rng.random() < 0.5 else _hull(rng, centre)


def _random_pairs(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n pairs (n, K_MAX, 2) covering random, overlapping, identical, nested, disjoint, border and
    zero-area cases; each polygon's winding order is reversed with probability 1/2."""
    rng = np.random.default_rng(seed)
    a_list, b_list = [], []
    for i in range(n):
        kind = i % 7
        a = _random_polygon(rng)
        centroid = a.mean(axis=0)
        if kind == 0:  # independent
            b = _random_polygon(rng)
        elif kind == 1:  # overlapping: b near a
            b = _random_polygon(rng, centroid + rng.normal(0, 20, 2))
        elif kind == 2:  # identical
            b = a.copy()
        elif kind == 3:  # nested: a scaled about its centroid
            b = centroid + (a - centroid) * rng.uniform(0.1, 0.9)
        elif kind == 4:  # disjoint: far away
            b = _random_polygon(rng, centroid + np.array([1000.0, -700.0]))
        elif kind == 5:  # crossing the image border: centred near (0, 0) so coordinates go negative
            a = _random_polygon(rng, rng.uniform(-20, 20, 2))
            b = _random_polygon(rng, rng.uniform(-20, 20, 2))
        else:  # zero-area: a collinear or collapsed polygon against a normal one
            p, d = rng.uniform(-50, 250, 2), rng.normal(0, 1, 2)
            b = (
                p + np.outer(rng.uniform(-50, 50, K_MAX), d)
                if rng.random() < 0.5
                else np.repeat(p[None], K_MAX, 0)
            )
            if rng.random() < 0.5:
                a, b = b, a
        if rng.random() < 0.5:
            a = a[::-1]
        if rng.random() < 0.5:
            b = b[::-1]
        a_list.append(a)
        b_list.append(b)
    return np.asarray(a_list, dtype=np.float64), np.asarray(b_list, dtype=np.float64)


def _shapely_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    pa, pb = shapely.make_valid(shapely.polygons(a)), shapely.make_valid(shapely.polygons(b))
    inter = shapely.area(shapely.intersection(pa, pb))
    union = shapely.area(pa) + shapely.area(pb) - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 1e-10, inter / union, 0.0)
    return np.where((shapely.area(pa) > 1e-10) & (shapely.area(pb) > 1e-10), iou, 0.0)


def test_polygon_iou_matches_shapely_on_many_random_pairs() -> None:
    a, b = _random_pairs(10_500)
    ours = polygon_iou(torch.from_numpy(a), torch.from_numpy(b)).numpy()
    ref = _shapely_iou(a, b)
    assert ours.shape == (10_500,)
    assert np.isfinite(ours).all()
    kinds = np.arange(len(a)) % 7
    assert np.abs(ours - ref).max() <= 1e-6
    # the mix really contains every case
    assert (ref[kinds == 2] > 1 - 1e-9).all()  # identical
    assert ((ref[kinds == 3] > 0) & (ref[kinds == 3] < 1)).all()  # nested
    assert (ref[kinds == 4] == 0).all()  # disjoint
    assert (ours[kinds == 6] == 0).all()  # zero area
    assert (a[kinds == 5] < 0).any() and (0 < ref[kinds == 5]).mean() > 0.5  # border-crossing overlaps
    assert 0.1 < (ref[kinds == 1] > 0).mean()


def test_pairwise_polygon_iou_equals_elementwise() -> None:
    a, b = _random_pairs(40, seed=3)
    ta, tb = torch.from_numpy(a[:13]), torch.from_numpy(b[:9, :4])
    pair = pairwise_polygon_iou(ta, tb)
    assert pair.shape == (13, 9)
    for i in range(13):
        ref = _shapely_iou(np.repeat(a[i : i + 1], 9, 0), b[:9, :4])
        np.testing.assert_allclose(pair[i].numpy(), ref, atol=1e-6)
    small_chunks = pairwise_polygon_iou(ta, tb, chunk_pairs=10)
    torch.testing.assert_close(small_chunks, pair)
    assert pairwise_polygon_iou(ta[:0], tb).shape == (0, 9)


def test_polygon_iou_broadcasts_and_keeps_float32() -> None:
    a, b = _random_pairs(6, seed=4)
    out = polygon_iou(torch.from_numpy(a[:, None]).float(), torch.from_numpy(b[None]).float())
    assert out.shape == (6, 6) and out.dtype == torch.float32


def test_nan_polygon_gives_zero_not_nan() -> None:
    a = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [10.0, float("nan")], [0.0, 10.0]]])
    b = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]])
    assert polygon_iou(a, b).item() == 0.0


coord = st.floats(-300, 600, allow_nan=False)
size = st.floats(1.0, 200.0)
angle = st.floats(-math.pi, math.pi)


@st.composite
def rectangles(draw: st.DrawFn) -> torch.Tensor:
    g = torch.tensor([draw(coord), draw(coord), draw(angle), draw(size), draw(size)], dtype=torch.float64)
    return grasps_to_polygons(g)


@settings(max_examples=200, deadline=None)
@given(rectangles(), rectangles())
def test_iou_is_symmetric(a: torch.Tensor, b: torch.Tensor) -> None:
    assert abs(polygon_iou(a, b).item() - polygon_iou(b, a).item()) < 1e-9


@settings(max_examples=200, deadline=None)
@given(rectangles(), st.booleans())
def test_iou_with_itself_is_one(a: torch.Tensor, reverse: bool) -> None:
    b = a.flip(0) if reverse else a
    assert abs(polygon_iou(a, b).item() - 1.0) < 1e-9


@settings(max_examples=200, deadline=None)
@given(rectangles(), rectangles(), angle, coord, coord)
def test_iou_is_invariant_under_rigid_motion(
    a: torch.Tensor, b: torch.Tensor, t: float, dx: float, dy: float
) -> None:
    rot = torch.tensor([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]], dtype=torch.float64)
    shift = torch.tensor([dx, dy], dtype=torch.float64)
    moved = polygon_iou(a @ rot.T + shift, b @ rot.T + shift).item()
    assert abs(moved - polygon_iou(a, b).item()) < 1e-7


@settings(max_examples=100, deadline=None)
@given(rectangles(), coord, coord, st.floats(-1, 1), st.floats(-1, 1), st.floats(0, 300))
def test_zero_area_gives_zero(a: torch.Tensor, x: float, y: float, dx: float, dy: float, span: float) -> None:
    t = torch.linspace(-0.5, 0.5, 4, dtype=torch.float64)[:, None]
    segment = torch.tensor([x, y], dtype=torch.float64) + t * span * torch.tensor(
        [dx, dy], dtype=torch.float64
    )
    for first, second in ((a, segment), (segment, a), (segment, segment)):
        value = polygon_iou(first, second)
        assert not torch.isnan(value) and value.item() == 0.0


def test_corner_order_by_hand() -> None:
    # angle 0: opening along +x; p0 -> p1 along +x, p1 -> p2 along +y (down the image).
    p = grasps_to_polygons(torch.tensor([10.0, 20.0, 0.0, 40.0, 20.0]))
    expected = torch.tensor([[-10.0, 10.0], [30.0, 10.0], [30.0, 30.0], [-10.0, 30.0]])
    torch.testing.assert_close(p, expected)
    # angle +90 deg: opening points to image UP (negative y).
    p = grasps_to_polygons(torch.tensor([10.0, 20.0, math.pi / 2, 40.0, 20.0], dtype=torch.float64))
    expected = torch.tensor([[0.0, 40.0], [0.0, 0.0], [20.0, 0.0], [20.0, 40.0]], dtype=torch.float64)
    torch.testing.assert_close(p, expected)
    assert p[1, 1] < p[0, 1]  # p0 -> p1 goes up
    # and back: a Cornell-style quad p0 -> p1 pointing up-right at 45 deg
    quad = torch.tensor([[0.0, 0.0], [3.0, -3.0], [4.0, -2.0], [1.0, 1.0]], dtype=torch.float64)
    g = polygons_to_grasps(quad)
    torch.testing.assert_close(
        g, torch.tensor([2.0, -1.0, math.pi / 4, 3 * math.sqrt(2), math.sqrt(2)], dtype=torch.float64)
    )


@settings(max_examples=300, deadline=None)
@given(coord, coord, angle, size, size)
def test_grasp_polygon_round_trip(cx: float, cy: float, a: float, length: float, jaw: float) -> None:
    g = torch.tensor([cx, cy, a, length, jaw], dtype=torch.float64)
    back = polygons_to_grasps(grasps_to_polygons(g))
    torch.testing.assert_close(back[[0, 1, 3, 4]], g[[0, 1, 3, 4]], atol=1e-9, rtol=0)
    assert angle_difference(back[2], g[2]).item() < 1e-9
    assert -math.pi / 2 <= back[2].item() < math.pi / 2


def test_round_trip_is_batched() -> None:
    g = torch.tensor([[[1.0, 2.0, 0.3, 10.0, 5.0], [4.0, -3.0, -1.2, 30.0, 7.0]]], dtype=torch.float64)
    p = grasps_to_polygons(g)
    assert p.shape == (1, 2, 4, 2)
    torch.testing.assert_close(polygons_to_grasps(p), g)


def test_angle_difference_and_wrap() -> None:
    assert angle_difference(
        torch.tensor(math.radians(89.0), dtype=torch.float64),
        torch.tensor(math.radians(-89.0), dtype=torch.float64),
    ).item() == pytest.approx(math.radians(2.0))
    a = torch.linspace(-10, 10, 101, dtype=torch.float64)
    b = torch.linspace(3, -7, 101, dtype=torch.float64)
    d = angle_difference(a, b)
    assert (d >= 0).all() and (d <= math.pi / 2 + 1e-12).all()
    torch.testing.assert_close(angle_difference(a + math.pi, b), d)
    torch.testing.assert_close(angle_difference(a, b - 3 * math.pi), d)
    torch.testing.assert_close(angle_difference(b, a), d)
    w = wrap_angle(a)
    assert (w >= -math.pi / 2).all() and (w < math.pi / 2).all()
    assert (angle_difference(w, a) < 1e-9).all()
    assert wrap_angle(torch.tensor(math.pi / 2)).item() == pytest.approx(-math.pi / 2)
    assert wrap_angle(torch.tensor(-1e-20, dtype=torch.float64)).item() < math.pi / 2


BELOW_MINUS_HALF_PI = math.nextafter(-math.pi / 2, -math.inf)  # one ulp below -pi/2


@pytest.mark.parametrize("angle, wrapped", [
    (0.0, 0.0), (0.25, 0.25), (math.pi / 2, -math.pi / 2), (-math.pi / 2, -math.pi / 2),
    (math.pi, 0.0), (3 * math.pi / 4, -math.pi / 4), (-3 * math.pi / 4, math.pi / 4),
    (5 * math.pi / 4, math.pi / 4), (-5 * math.pi / 4, -math.pi / 4), (10 * math.pi + 0.3, 0.3),
    # pi/2 - 1 ulp is the true answer; it rounds to +pi/2, outside the half-open interval: -pi/2
    (BELOW_MINUS_HALF_PI, -math.pi / 2), (-1e-20, -1e-20),
])
def test_wrap_angle_hand_worked(angle: float, wrapped: float) -> None:
    """One wrap for floats, numpy arrays and torch tensors, in [-pi/2, pi/2) with +pi/2 -> -pi/2."""
    as_float = wrap_angle(angle)
    assert isinstance(as_float, float) and as_float == pytest.approx(wrapped, abs=1e-12)
    assert -math.pi / 2 <= as_float < math.pi / 2
    as_array = wrap_angle(np.array([angle, angle]))
    assert isinstance(as_array, np.ndarray) and as_array.dtype == np.float64
    np.testing.assert_allclose(as_array, [wrapped, wrapped], atol=1e-12)
    as_tensor = wrap_angle(torch.tensor([angle], dtype=torch.float64))
    assert as_tensor.dtype == torch.float64 and as_tensor.item() == pytest.approx(wrapped, abs=1e-12)


def test_wrap_angle_keeps_float32_and_the_guard_in_float32() -> None:
    half_pi32 = np.float32(math.pi / 2)  # rounds above pi/2
    assert wrap_angle(np.array([half_pi32, -half_pi32])).dtype == np.float32
    assert (wrap_angle(np.array([half_pi32, -half_pi32])) == np.float32(-math.pi / 2)).all()
    assert wrap_angle(torch.tensor([math.pi / 2], dtype=torch.float32)).item() == pytest.approx(-math.pi / 2)
    assert wrap_angle(torch.tensor([3], dtype=torch.int64)).dtype == torch.float64


def test_detector_yaw_uses_the_guarded_wrap() -> None:
    """A grasp angle one ulp above +pi/2 (-angle rounds past -pi/2): the yaw stays in [-pi/2, pi/2)."""
    from effgrasp.camera import Intrinsics, metric_grasp
    from effgrasp.geometry import Grasp

    depth = np.full((8, 8), 0.5, np.float32)
    grasp = metric_grasp(Grasp(4.0, 4.0, -BELOW_MINUS_HALF_PI, 10.0, 4.0, 1.0), depth, Intrinsics(100, 100, 4, 4))
    assert grasp.yaw == -math.pi / 2
