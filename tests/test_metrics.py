"""The rectangle metric: hand-worked cases, an independent shapely oracle, and DDP-style state merging."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
import torch

from effgrasp.geometry import grasps_to_polygons
from effgrasp.metrics import GraspSuccessRate, grasp_success


def _poly(cx: float, cy: float, a: float, length: float, jaw: float) -> torch.Tensor:
    return grasps_to_polygons(torch.tensor([cx, cy, a, length, jaw], dtype=torch.float64))


def _row(cx: float, cy: float, a: float, length: float, jaw: float, score: float = 1.0) -> list[float]:
    return [cx, cy, a, length, jaw, score]


def test_exact_copy_succeeds_and_turn_fails() -> None:
    gt = _poly(50.0, 40.0, 0.3, 60.0, 30.0)[None]
    pred = torch.tensor([_row(50.0, 40.0, 0.3, 60.0, 30.0), _row(50.0, 40.0, 0.3 + math.pi / 4, 60.0, 30.0)])
    assert grasp_success(pred, gt).tolist() == [True, False]
    # the angle is taken modulo pi: a half turn is the same grasp
    assert grasp_success(torch.tensor([_row(50.0, 40.0, 0.3 - math.pi, 60.0, 30.0)]), gt).tolist() == [True]
    # 29 deg passes, 31 deg fails (a square gt keeps the IoU high under rotation)
    square = _poly(50.0, 40.0, 0.0, 40.0, 40.0)[None]
    turned = torch.tensor([_row(50.0, 40.0, math.radians(d), 40.0, 40.0) for d in (29.0, 31.0)])
    assert grasp_success(turned, square).tolist() == [True, False]


@pytest.mark.parametrize("angle", [0.0, 0.7, -1.2])
def test_iou_threshold_by_closed_form(angle: float) -> None:
    # Shifting an L x J rectangle by s along its opening: IoU = (L - s) / (L + s); 0.25 at s = 0.6 L.
    length, jaw = 50.0, 20.0
    gt = _poly(80.0, 70.0, angle, length, jaw)[None]
    eu = np.array([math.cos(angle), -math.sin(angle)])
    rows = []
    for s in (0.6 * length - 0.05, 0.6 * length + 0.05):
        c = np.array([80.0, 70.0]) + s * eu
        rows.append(_row(c[0], c[1], angle, length, jaw))
        assert ((length - s) / (length + s) > 0.25) == (s < 0.6 * length)
    assert grasp_success(torch.tensor(rows, dtype=torch.float64), gt).tolist() == [True, False]


def test_uses_the_rows_own_jaw_and_one_gt_for_both_conditions() -> None:
    gt = _poly(50.0, 50.0, 0.0, 60.0, 30.0)[None]
    # same centre and angle, but a tiny jaw: IoU = 60 * 3 / (60 * 30) = 0.1 -> fails
    assert grasp_success(torch.tensor([_row(50.0, 50.0, 0.0, 60.0, 3.0)]), gt).tolist() == [False]
    # angle matches gt A, IoU matches gt B, no single gt satisfies both -> fails
    gt_a = _poly(300.0, 300.0, 0.0, 60.0, 30.0)
    gt_b = _poly(50.0, 50.0, math.pi / 2, 60.0, 30.0)
    pred = torch.tensor([_row(50.0, 50.0, 0.0, 60.0, 30.0)])
    assert grasp_success(pred, torch.stack([gt_a, gt_b])).tolist() == [False]
    assert grasp_success(pred, torch.stack([gt_a, gt_b, gt[0]])).tolist() == [True]


def test_padding_rows_and_empty_gt_fail() -> None:
    gt = _poly(50.0, 40.0, 0.3, 60.0, 30.0)[None]
    pred = torch.tensor([_row(50.0, 40.0, 0.3, 60.0, 30.0, score=0.0)])
    assert grasp_success(pred, gt).tolist() == [False]
    assert grasp_success(
        torch.tensor([_row(50.0, 40.0, 0.3, 60.0, 30.0)]), torch.zeros(0, 4, 2)
    ).tolist() == [False]
    metric = GraspSuccessRate()
    metric.update(torch.tensor([[_row(50.0, 40.0, 0.3, 60.0, 30.0)]]), [torch.zeros(0, 4, 2)])
    metric.update(torch.tensor([[_row(50.0, 40.0, 0.3, 60.0, 30.0)]]), [gt])
    out = metric.compute()
    assert out["top1"].item() == pytest.approx(0.5) and metric.total.item() == 2


def test_top1_and_topk() -> None:
    gt = [_poly(50.0, 40.0, 0.3, 60.0, 30.0)[None]] * 3
    good, bad = _row(50.0, 40.0, 0.3, 60.0, 30.0), _row(150.0, 40.0, 0.3, 60.0, 30.0)
    pred = torch.tensor([[good, bad], [bad, good], [bad, bad]])
    metric = GraspSuccessRate()
    metric.update(pred, gt)
    out = metric.compute()
    assert out["top1"].item() == pytest.approx(1 / 3)
    assert out["topk"].item() == pytest.approx(2 / 3)
    assert metric.top1_correct.item() == 1 and metric.topk_correct.item() == 2
    with pytest.raises(ValueError):
        metric.update(pred, gt[:2])


def _random_case(rng: np.random.Generator, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    n = int(rng.integers(0, 6))
    centre = rng.uniform(40, 260, 2)
    gt_grasps = np.column_stack(
        [
            centre + rng.normal(0, 10, (n, 2)),
            rng.uniform(-1.6, 1.6, n),
            rng.uniform(20, 80, n),
            rng.uniform(10, 40, n),
        ]
    )
    gt = grasps_to_polygons(torch.from_numpy(gt_grasps).reshape(-1, 5))
    gt = gt + torch.from_numpy(rng.normal(0, 1.0, gt.shape))  # Cornell quads are not exact rectangles
    pred = np.column_stack(
        [
            centre + rng.normal(0, 15, (k, 2)),
            rng.uniform(-1.6, 1.6, k),
            rng.uniform(20, 80, k),
            rng.uniform(10, 40, k),
            rng.choice([0.0, 0.5, 1.0], k, p=[0.2, 0.4, 0.4]),
        ]
    )
    return torch.from_numpy(pred), gt


def test_grasp_success_matches_shapely_oracle() -> None:
    rng = np.random.default_rng(7)
    checked = positives = 0
    for _ in range(300):
        pred, gt = _random_case(rng, k=4)
        ours = grasp_success(pred, gt).tolist()
        pred_polys = grasps_to_polygons(pred[:, :5]).numpy()
        for i in range(4):
            ok = False
            for j in range(gt.shape[0]):
                a, b = shapely.Polygon(pred_polys[i]), shapely.Polygon(gt[j].numpy())
                iou = a.intersection(b).area / a.union(b).area
                d = gt[j, 1] - gt[j, 0]
                gt_angle = math.atan2(-d[1].item(), d[0].item())
                diff = abs(pred[i, 2].item() - gt_angle) % math.pi
                diff = min(diff, math.pi - diff)
                ok = ok or (iou > 0.25 and math.degrees(diff) < 30.0)
            expected = ok and pred[i, 5].item() > 0
            assert ours[i] == expected
            checked += 1
            positives += expected
    assert checked == 1200 and 50 < positives < 1100  # both outcomes are well represented


def test_merged_halves_equal_one_pass() -> None:
    rng = np.random.default_rng(3)
    cases = [_random_case(rng, k=3) for _ in range(40)]
    preds = torch.stack([p for p, _ in cases]).float()
    gts = [g.float() for _, g in cases]
    whole = GraspSuccessRate()
    whole.update(preds, gts)
    first, second = GraspSuccessRate(), GraspSuccessRate()
    first.update(preds[:17], gts[:17])
    second.update(preds[17:], gts[17:])
    first.merge_state(second)
    for key in ("top1", "topk"):
        assert first.compute()[key].item() == whole.compute()[key].item()
    assert first.total.item() == 40
    total_top1 = sum(int(grasp_success(p, g)[0]) for p, g in zip(preds, gts, strict=True))
    assert whole.top1_correct.item() == total_top1
    whole.reset()
    assert whole.total.item() == 0
    with pytest.warns(UserWarning, match="before the ``update``"):
        assert whole.compute()["top1"].item() == 0.0


def test_wilson_interval_against_hand_worked_values() -> None:
    """7/9 by hand: p = 0.7778, 1 + z²/n = 1.4268, centre (0.7778 + 0.2134) / 1.4268 = 0.6947, half
    1.96 √(0.01920 + 0.01186) / 1.4268 = 0.2421 → [0.4526, 0.9368]; 0/10 → [0, 0.2775] (z² / (n + z²))."""
    from effgrasp.metrics import rate_with_interval, wilson_interval

    low, high = wilson_interval(7, 9)
    assert low == pytest.approx(0.4526, abs=5e-4) and high == pytest.approx(0.9368, abs=5e-4)
    low, high = wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(1.959964**2 / (10 + 1.959964**2), abs=1e-9)
    assert wilson_interval(10, 10) == pytest.approx((1 - 1.959964**2 / (10 + 1.959964**2), 1.0), abs=1e-9)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    assert rate_with_interval(7, 9) == "77.8 % (7/9; 95 % CI 45.3-93.7)"
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(11, 10)
