"""`experiments.background_decode`: the decode-time background rule moves a top-1 grasp off a ray-cast wall onto
the box at the table's edge; on generated scenes its plain top-1 is effgrasp-eval's figure, and an image with no
background pixel decodes the same both ways."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from test_depth_norm import _wall_scene

from effgrasp.decoding import decode
from experiments import background_decode
from experiments.real_figures import evaluate_all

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
    wall = next((r, c) for r, c in zip(*np.nonzero(wall_above_table), strict=True) if r > 8 and 40 < c < 184)
    q = torch.maximum(_bump(224, *wall, 0.9), _bump(224, *box, 0.5))[None, None]
    maps = {"q": q, "cos": torch.ones_like(q), "sin": torch.zeros_like(q), "width": torch.full_like(q, 0.2)}
    plain = decode(maps, k=1)[0, 0]
    moved = decode(background_decode.masked_maps(maps, mask), k=1)[0, 0]
    assert background_decode.centre_pixel(plain, 224) == wall
    assert background_decode.centre_pixel(moved, 224) == box
    assert moved[5] < plain[5]
    assert background_decode.centre_pixel(torch.zeros(6), 224) is None  # no grasp: no pixel
    # an all-holes crop has no background and reads 0
    empty_mask, empty_height = background_decode.background_of(np.zeros((8, 8), np.float32))
    assert not empty_mask.any() and not empty_height.any()


def test_per_image_record_matches_eval_and_an_image_without_background_decodes_the_same(tmp_path, monkeypatch):
    """The shipped depth file on six randomised scenes of the unseen family (a finite table, walls beyond it in
    some): its plain top-1 count is effgrasp-eval's, the paired table counts the two decodings, and an image the
    rule leaves alone (no background pixel) decodes the same both ways."""
    from effgrasp.synth.generate import generate_scenes

    monkeypatch.setenv("EFFGRASP_CACHE", str(tmp_path / "cache"))
    ckpt = REPO / "weights" / "effgrasp_lite-d.ckpt"
    scenes = generate_scenes(tmp_path / "test", 6, res=224, seed=9, objects="test", randomize=True, progress=False)
    record = background_decode.main([str(ckpt), "--synthetic", str(scenes[0].parent), "--out", str(tmp_path / "out")])
    saved = json.loads((tmp_path / "out" / "background_decode.json").read_text())
    assert saved["results"] == json.loads(json.dumps(record["results"]))
    result = saved["results"][ckpt.name]["synthetic"]
    flags = result["per_image"]
    assert len(result["paths"]) == 6 and all(len(values) == 6 for values in flags.values())
    assert any(share > 0.05 for share in flags["background"])  # a wall in view: the rule has something to drop
    for plain, masked, share, on_background in zip(flags["plain"], flags["masked"], flags["background"],
                                                   flags["top1_on_background"], strict=True):
        if share == 0:
            assert masked == plain and not on_background
    pair = result["paired"]
    assert pair["n"] == 6 and pair["correct_a"] == sum(flags["masked"]) and pair["correct_b"] == sum(flags["plain"])
    assert sum(background_decode.moved_to(result).values()) == sum(flags["top1_on_background"])
    overrides = ["data=synthetic", f"data.root={scenes[0].parent}", "data.test_root=null", "data.dataset.depth=stereo"]
    evaluated = evaluate_all(ckpt, overrides, tmp_path / "eval")
    assert evaluated["n"] == 6 and sum(flags["plain"]) == evaluated["correct"]
    assert "masked − plain" in (tmp_path / "out" / "background_decode.md").read_text()
