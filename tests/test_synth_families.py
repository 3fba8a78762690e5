"""The object families of the randomised scenes (`effgrasp.synth.families`, issue 41 item 2): every variant
builds from its record, rests in its height band, is labelled on the object and its labelled grasps succeed in
simulated trials; the randomised mix draws them at their shares; the band counter counts a hand-built folder."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pybullet
import pytest

from effgrasp.synth.families import FAMILY_VARIANTS, family_record
from effgrasp.synth.generate import generate_scenes
from effgrasp.synth.grasp_files import grasps_from_jacquard_lines
from effgrasp.synth.objects import MIXED_SHARES, object_family, object_mix, sample_object_records, settle
from effgrasp.synth.randomize import Randomization
from effgrasp.synth.trials import grasp_trials
from effgrasp.synth.world import add_object, build_scene, connect, reset_world
from experiments.synthetic_bands import band_of, folder_bands, object_height

SIZES = {"tall_height": [0.07, 0.20], "thin_length": [0.06, 0.18], "long_length": [0.12, 0.25]}
BAND = {"tall_box": "tall", "thin": "thin", "long_middle": "middle"}
# Least trial success of a family's labelled grasps: over 8 scenes x 8 grasps at 200² (camera tilt <= 5°) the
# tall boxes made 60/64, the long objects 56/63, the thin ones 47/64 (pens and plates slip out of the lift);
# at 300² 61, 61 and 52 of 64, the random_urdfs meshes 59 of 64.
LEAST_SUCCESS = {"tall_box": 0.8, "thin": 0.6, "long_middle": 0.8}


def _settled(client: int, record: dict) -> dict:
    reset_world(client)
    body = add_object(client, record)
    settle(client, [body])
    position, orientation = pybullet.getBasePositionAndOrientation(body, physicsClientId=client)
    return {**record, "position": list(position), "orientation": list(orientation)}


@pytest.mark.parametrize("family", sorted(FAMILY_VARIANTS))
def test_every_variant_builds_from_its_record_and_rests_in_its_band(family: str) -> None:
    """Each variant, dropped 2 cm with a random yaw, comes to rest on its bottom (not toppled, not sunk) in its
    family's band, and a record read back from JSON builds the same body (the trials rebuild scenes so)."""
    client, _ = connect()
    try:
        for variant in FAMILY_VARIANTS[family]:
            for seed in range(3):
                rng = np.random.default_rng([seed, len(variant)])
                record = family_record(rng, family, SIZES, [0.0, 0.0], 0.02, [0.5, 0.5, 0.5, 1.0], variant)
                assert record["family"] == family and record["variant"] == variant
                resting = _settled(client, json.loads(json.dumps(record)))
                dropped = object_height(record)
                assert object_height(resting) == pytest.approx(dropped, abs=2e-3), (variant, seed)
                assert band_of(object_height(resting)) == BAND[family], (variant, seed, object_height(resting))
                # it sits on the ground: its lowest point at z = 0 within a millimetre
                lowest = resting["position"][2] - (record["position"][2] - 0.02)
                assert abs(lowest) < 1e-3, (variant, seed, lowest)
                rebuilt = build_scene(client, {"objects": [resting]})
                position, _ = pybullet.getBasePositionAndOrientation(rebuilt[0], physicsClientId=client)
                assert np.allclose(position, resting["position"], atol=1e-9)
    finally:
        pybullet.disconnect(client)


def _family_ranges(family: str) -> Randomization:
    shares = {name: float(name == family) for name in FAMILY_VARIANTS}
    return replace(Randomization(), objects=(1, 1), distractors=(0, 0), tilt_deg=(0.0, 5.0), **shares)


@pytest.mark.parametrize("family", sorted(FAMILY_VARIANTS))
def test_family_scenes_are_labelled_on_the_object_and_their_labels_succeed_in_trials(family: str,
                                                                                     tmp_path: Path) -> None:
    """Randomised scenes of one family only: its records carry the family, the labelled grasp centres lie on
    the object's mask, and 8 random labelled grasps of each scene succeed in most simulated trials (the test of
    tests/test_sim.py for the random_urdfs scenes), the trials rebuilding the scenes from scene.json."""
    directories = generate_scenes(tmp_path, 3, res=200, seed=4, randomize=True, progress=False,
                                  randomization=_family_ranges(family))
    rng = np.random.default_rng(0)
    outcomes = []
    for directory in directories:
        scene = json.loads((directory / "scene.json").read_text())
        (record,) = [r for r in scene["objects"] if not r.get("distractor")]
        assert record["family"] == family and "look" in record
        grasps = grasps_from_jacquard_lines((directory / f"0_{directory.name}_grasps.txt").read_text())
        mask = cv2.imread(str(directory / f"0_{directory.name}_mask.png"), cv2.IMREAD_GRAYSCALE) > 0
        near = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        col, row = np.clip(np.rint(grasps[:, :2]).astype(int), 0, 199).T
        assert near[row, col].mean() > 0.95
        chosen = grasps[rng.choice(len(grasps), size=min(8, len(grasps)), replace=False)]
        outcomes += [trial.success for trial in grasp_trials(directory, chosen)]
    assert np.mean(outcomes) >= LEAST_SUCCESS[family], (family, np.mean(outcomes))


def test_the_randomised_mix_draws_the_families_at_their_shares() -> None:
    """One sampler: ``object_mix`` gives the families' shares (plus MIXED_SHARES' primitives scaled into what
    they leave for ``mixed``) and ``sample_object_records`` draws each kind at its share."""
    families = {"tall_box": 0.2, "thin": 0.3, "long_middle": 0.25}
    assert object_mix(families, "urdf") == families
    mixed = object_mix(families, "mixed")
    assert mixed["rod"] == pytest.approx(MIXED_SHARES["rod"] * 0.25) and math.fsum(mixed.values()) < 1.0
    assert object_mix(families, "bar") is None
    rng = np.random.default_rng(0)
    drawn = [sample_object_records(rng, object_family("train"), 1, "mixed", (0.04, 0.1), 0.03, families, SIZES)[0]
             for _ in range(800)]
    kinds = [record.get("family", "urdf") for record in drawn]
    for name, share in families.items():
        assert abs(kinds.count(name) / 800 - share) < 0.05, name
    assert abs(kinds.count("urdf") / 800 - 0.25) < 0.05
    with pytest.raises(ValueError, match="object family 'thin' needs the sizes"):
        sample_object_records(np.random.default_rng(1), object_family("train"), 4, "mixed", shares={"thin": 1.0})
    with pytest.raises(ValueError, match="tall_box \\+ thin \\+ long_middle"):
        Randomization(tall_box=0.5, thin=0.4, long_middle=0.3)


def _write_scene(root: Path, name: str, objects: list[dict], table: dict | None = None) -> None:
    (root / name).mkdir(parents=True)
    scene = {"id": name, "objects": objects, **({"table": table} if table else {})}
    (root / name / "scene.json").write_text(json.dumps(scene))


def test_the_band_tool_counts_a_hand_built_folder(tmp_path: Path) -> None:
    """Boxes of known heights (flat and turned on their side), a lying cylinder, a compound, a distractor plate
    (not counted) and a tilted table: each counted in its band and under its family."""
    flat = [0.0, 0.0, 0.0, 1.0]
    side = list(pybullet.getQuaternionFromEuler([math.pi / 2, 0.0, 0.3]))  # a 1 x 4 x 12 cm box on its side
    lying = list(pybullet.getQuaternionFromEuler([0.0, math.pi / 2, 0.7]))

    def box(half: list[float], orientation: list[float], **extra: object) -> dict:
        return {"kind": "box", "half_extents": half, "position": [0, 0, 0.1], "orientation": orientation, **extra}

    _write_scene(tmp_path, "a", [box([0.05, 0.02, 0.0075], flat), box([0.05, 0.02, 0.0125], flat, family="tall_box"),
                                 box([0.01, 0.01, 0.001], flat, distractor=True)])
    _write_scene(tmp_path, "b", [box([0.005, 0.02, 0.06], side),  # on its side: 4 cm tall
                                 {"kind": "cylinder", "radius": 0.006, "length": 0.12, "position": [0, 0, 0.006],
                                  "orientation": lying, "family": "thin"}])
    parts = [{"shape": "box", "half_extents": [0.05, 0.01, 0.01], "position": [0, 0, -0.02], "orientation": flat},
             {"shape": "box", "half_extents": [0.02, 0.03, 0.03], "position": [0.07, 0, 0.0], "orientation": flat}]
    _write_scene(tmp_path, "c", [{"kind": "compound", "parts": parts, "position": [0, 0, 0.03], "orientation": flat,
                                  "family": "long_middle"}, box([0.03, 0.03, 0.05], flat)],
                 table={"height": 0.0, "tilt_deg": 2.0, "azimuth_deg": 30.0})
    (tmp_path / "not_a_scene").mkdir()
    counts = folder_bands(tmp_path)
    assert counts["scenes"] == 3 and counts["objects"] == 6
    assert counts["bands"] == {"thin": 2, "middle": 3, "tall": 1}
    assert counts["families"]["box"] == {"thin": 1, "middle": 1, "tall": 1}
    assert counts["families"]["tall_box"] == {"thin": 0, "middle": 1, "tall": 0}  # 2.5 cm: named tall, is not
    assert counts["families"]["thin"] == {"thin": 1, "middle": 0, "tall": 0}
    assert counts["families"]["long_middle"] == {"thin": 0, "middle": 1, "tall": 0}
    assert band_of(0.016) == "middle" and band_of(0.07) == "tall" and band_of(0.0159) == "thin"
    with pytest.raises(FileNotFoundError, match="no scene folder"):
        folder_bands(tmp_path / "not_a_scene")
