"""`experiments.background_decode`: on a ray-cast wall the top-1 gives way to the next peak, the box at the table's
edge (zeroing q before decoding instead leaves it at the wall's foot); the labelled height is the box's analytic
one; the bookkeeping of where a top-1 went; and on generated scenes the plain top-1 is effgrasp-eval's figure,
the masked top-1 the plain one wherever that is off the mask, and a table smaller than the floor in view (the
plane fitted to the floor) shows up as labels inside the mask."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from test_depth_norm import _wall_scene

from effgrasp.decoding import decode
from effgrasp.eval import evaluate_all
from experiments import background_decode
from experiments.real_figures import datasets

REPO = Path(__file__).resolve().parents[1]


def _bump(size: int, row: int, column: int, peak: float, sigma: float = 3.0) -> torch.Tensor:
    rows, columns = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    return peak * torch.exp(-((rows - row) ** 2 + (columns - column) ** 2) / (2 * sigma**2))


def test_a_peak_on_the_wall_gives_way_to_the_one_on_the_box_at_the_tables_edge():
    scene = _wall_scene()
    mask, height = background_decode.background_of(scene["depth"])
    assert mask.shape == height.shape == (224, 224)
    wall_above_table = scene["wall"] & (scene["plane"] - scene["depth"] > 0.05)
    assert mask[wall_above_table].mean() > 0.99 and not mask[scene["box"]].any()
    np.testing.assert_allclose(height[scene["table"]], 0.0, atol=2e-3)  # the table plane is fitted exactly
    box_rows, box_columns = np.nonzero(scene["box"])
    box = int(np.median(box_rows)), int(np.median(box_columns))
    # a wall pixel next to the mask's lower edge: zeroing q there leaves its blurred response beside the mask
    column = next(c for c in range(30, 200) if abs(c - box[1]) > 40)
    wall = int(np.nonzero(mask[:, column])[0].max()) - 1, column
    assert scene["wall"][wall] and mask[wall] and not mask[wall[0] + 3, column]
    q = torch.maximum(_bump(224, *wall, 0.9), _bump(224, *box, 0.3))[None, None]
    maps = {"q": q, "cos": torch.ones_like(q), "sin": torch.zeros_like(q), "width": torch.full_like(q, 0.2)}
    grasps = decode(maps, k=background_decode.CANDIDATES)[0]
    moved = background_decode.first_off_mask(grasps, mask)
    assert background_decode.centre_pixel(grasps[0], 224) == wall
    assert moved == 1 and background_decode.centre_pixel(grasps[moved], 224) == box
    zeroed = decode({**maps, "q": q * torch.from_numpy(~mask)[None, None].float()}, k=1)[0, 0]
    foot = background_decode.centre_pixel(zeroed, 224)  # the smoothed wall's foot wins instead, beside the mask
    assert foot != box and cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)[foot] <= 4
    assert background_decode.centre_pixel(torch.zeros(6), 224) is None  # no grasp: no pixel
    assert background_decode.first_off_mask(grasps[:1], mask) is None  # only the wall's peak: no grasp left
    # a labelled rectangle on the box's top face reads the box's height along the view ray (the analytic oracle)
    rows, columns = box[0] + np.array([-2, -2, 2, 2]), box[1] + np.array([-3, 3, 3, -3])
    polygon = np.stack([columns, rows], axis=1)[None].astype(np.float32)
    oracle = (scene["plane"] - scene["depth"])[box[0] - 2:box[0] + 3, box[1] - 3:box[1] + 4]
    assert background_decode.label_height(height, polygon) == pytest.approx(np.percentile(oracle, 95), abs=3e-3)
    assert background_decode.label_height(height, np.zeros((0, 4, 2), np.float32)) is None
    # an all-holes crop has no background and reads 0
    empty_mask, empty_height = background_decode.background_of(np.zeros((8, 8), np.float32))
    assert not empty_mask.any() and not empty_height.any()


def test_where_a_top1_went_is_counted_from_the_record_and_a_depthless_checkpoint_is_refused():
    flags = {"top1_on_background": [True, True, True, True, True, False],
             "masked_top1_height_m": [0.05, 0.01, -0.01, -0.2, None, 0.3]}
    assert background_decode.moved_to({"per_image": flags}) == {"raised": 1, "table": 2, "beyond": 1, "none": 1}
    with pytest.raises(ValueError, match="model.ckpt.*reads no depth"):
        background_decode.check_reads_depth({"data": {"modality": "rgb"}}, Path("model.ckpt"))
    background_decode.check_reads_depth({"data": {"modality": "d"}}, Path("model.ckpt"))


def test_per_image_record_matches_eval_and_the_masked_top1_is_the_plain_one_off_the_mask(tmp_path, monkeypatch):
    """The shipped depth file on six randomised scenes of the unseen family (a finite table, walls beyond it in
    some; in one, seed 9's fourth, the table is smaller than the floor in view, the plane is fitted to the floor
    and the mask takes the table with the object on it: labels in the mask)."""
    from effgrasp.synth.generate import generate_scenes

    monkeypatch.setenv("EFFGRASP_CACHE", str(tmp_path / "cache"))
    ckpt = REPO / "weights" / "effgrasp_lite-d.ckpt"
    scenes = generate_scenes(tmp_path / "test", 6, res=224, seed=9, objects="test", randomize=True, progress=False)
    record = background_decode.main([str(ckpt), "--synthetic", str(scenes[0].parent),
                                     "--out", str(tmp_path / "out")])
    saved = json.loads((tmp_path / "out" / "background_decode.json").read_text())
    assert saved["results"] == json.loads(json.dumps(record["results"]))
    result = saved["results"][ckpt.name]["synthetic"]
    flags = result["per_image"]
    assert len(result["paths"]) == 6 and all(len(values) == 6 for values in flags.values())
    assert flags["labels_on_background"][3] > 0 and flags["top1_on_background"][3]  # the floor-fitted scene
    assert sum(count > 0 for count in flags["labels_on_background"]) == 1
    for i in range(6):
        if not flags["top1_on_background"][i]:
            assert flags["masked"][i] == flags["plain"][i]
        if flags["masked_top1"][i] is not None and flags["background_px"][i]:
            assert flags["masked_top1_mask_distance_px"][i] > 0  # off the mask
        rank = flags["first_correct_rank"][i]
        assert (rank == 1) == flags["plain"][i]
    pair = result["paired"]
    assert pair["n"] == 6
    assert pair["correct_a"] == sum(flags["masked"]) and pair["correct_b"] == sum(flags["plain"])
    overrides = datasets(argparse.Namespace(cornell=None, jacquard=None, synthetic=scenes[0].parent))["synthetic"]
    evaluated = evaluate_all(ckpt, overrides, tmp_path / "eval")
    assert evaluated["n"] == 6 and sum(flags["plain"]) == evaluated["correct"]
    assert "masked − plain" in (tmp_path / "out" / "background_decode.md").read_text()
