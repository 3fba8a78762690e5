"""`experiments.flip_average`: undoing a flip on predicted maps gives back the maps of the unflipped grasp
(oracle: the Gaussian encoder's target maps of the mirrored rectangle), an equivariant net's averaged maps are
its plain ones, and on generated scenes the plain top-1 is effgrasp-eval's figure."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from effgrasp.eval import evaluate_all
from effgrasp.geometry import grasps_to_polygons
from effgrasp.representation import encode_gaussian
from experiments import flip_average
from experiments.real_figures import datasets

REPO = Path(__file__).resolve().parents[1]
SIZE = 48


def _maps(polygons: torch.Tensor) -> dict[str, torch.Tensor]:
    return {key: value.reshape(1, 1, SIZE, SIZE) for key, value in encode_gaussian(polygons, (SIZE, SIZE)).items()}


def _mirrored(polygons: torch.Tensor, dims: tuple[int, ...]) -> torch.Tensor:
    """The polygons in the frame of an image flipped along ``dims`` (pixel centres at integer coordinates)."""
    x, y = polygons[..., 0], polygons[..., 1]
    return torch.stack([SIZE - 1 - x if 3 in dims else x, SIZE - 1 - y if 2 in dims else y], dim=-1)


@settings(max_examples=60, deadline=None)
@given(cx=st.floats(12, 36), cy=st.floats(12, 36), angle=st.floats(-math.pi, math.pi), length=st.floats(6, 20),
       jaw=st.floats(3, 10), dims=st.sampled_from([(3,), (2,), (2, 3)]))
def test_unflipping_the_maps_of_a_mirrored_grasp_gives_the_grasps_maps(cx, cy, angle, length, jaw, dims):
    polygons = grasps_to_polygons(torch.tensor([[cx, cy, angle, length, jaw]], dtype=torch.float64)).float()
    expected = _maps(polygons)
    back = flip_average.unflip_maps(_maps(_mirrored(polygons, dims)), dims)
    for key in expected:
        torch.testing.assert_close(back[key], expected[key], atol=1e-5, rtol=0, msg=key)


def test_an_equivariant_nets_average_is_its_plain_maps():
    """A 'net' whose maps mirror with its input (q and width read the image, the angle maps hold θ = 0 whose
    sin 2θ = 0 is unchanged by negation): averaging over the flips gives its plain maps."""
    def net(image: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"q": image[:, :1].sigmoid(), "cos": torch.ones_like(image[:, :1]), "sin": torch.zeros_like(image[:, :1]),
                "width": image[:, :1].abs()}

    image = torch.randn(1, 1, SIZE, SIZE)
    plain = flip_average.averaged_maps(net, image, flip_average.VARIANTS["plain"])
    for flips in (flip_average.VARIANTS["h"], flip_average.VARIANTS["hv"]):
        averaged = flip_average.averaged_maps(net, image, flips)
        for key in plain:
            torch.testing.assert_close(averaged[key], plain[key])


def test_flip_record_matches_eval_on_generated_scenes(tmp_path, monkeypatch):
    from effgrasp.synth.generate import generate_scenes

    monkeypatch.setenv("EFFGRASP_CACHE", str(tmp_path / "cache"))
    ckpt = REPO / "weights" / "effgrasp_lite-d.ckpt"
    scenes = generate_scenes(tmp_path / "test", 4, res=224, seed=9, objects="test", randomize=True, progress=False)
    argv = [str(ckpt), "--synthetic", str(scenes[0].parent), "--out", str(tmp_path / "out")]
    results = flip_average.main(argv)["results"]
    saved = json.loads((tmp_path / "out" / "flip_average.json").read_text())["results"]
    assert saved == json.loads(json.dumps(results))
    record = saved[ckpt.name]["synthetic"]
    assert set(record["per_image"]) == set(flip_average.VARIANTS) and len(record["paths"]) == 4
    for variant, pair in record["paired"].items():
        assert pair["correct_a"] == sum(record["per_image"][variant])
        assert pair["correct_b"] == sum(record["per_image"]["plain"]) and pair["n"] == 4
    overrides = datasets(argparse.Namespace(cornell=None, jacquard=None, synthetic=scenes[0].parent))["synthetic"]
    evaluated = evaluate_all(ckpt, overrides, tmp_path / "eval")
    assert sum(record["per_image"]["plain"]) == evaluated["correct"]
    assert "h − plain" in (tmp_path / "out" / "flip_average.md").read_text()
