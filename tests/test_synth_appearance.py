"""The look of the randomised scenes (`effgrasp.synth.appearance`, `effgrasp.synth.sensors.camera_rgb`, issue 41
item 1): cast shadows fall away from the light, blur removes fine detail, exposure is a gain before the gamma
that clips, textured objects vary in colour, dark ones are dark and shiny ones carry a white highlight; the
drawn values cover their ranges and are stored; the same seed gives the same bytes here and under other CPU
kernels; randomised folders of the generator before are refused."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pybullet
import pytest

from effgrasp.synth.appearance import TEXTURE_KINDS, VARIANTS, dress, highlights, make_texture, texture_bank
from effgrasp.synth.generate import (
    RANDOMIZED_GENERATOR,
    generate_scenes,
    generation_manifest,
    manifest_differences,
)
from effgrasp.synth.randomize import Randomization, draw
from effgrasp.synth.sensors import camera_rgb
from effgrasp.synth.world import Camera, add_object, connect, render, reset_world

CAMERA = Camera(width=128, height=128, eye=(0.0, 0.0, 0.6))
PLAIN = {"white_balance": [1.0, 1.0, 1.0], "gamma": 1.0, "noise": 0.0}


def _box(client: int, x: float, half: tuple[float, float, float] = (0.03, 0.03, 0.06), **extra: object) -> int:
    return add_object(client, dict(kind="box", half_extents=list(half), mass=0.0, position=[x, 0.0, half[2]],
                                   orientation=[0, 0, 0, 1], rgba=[0.6, 0.6, 0.6, 1.0], **extra))


def _columns(x0: float, x1: float) -> slice:
    """Image columns of world x in [x0, x1] on the table seen by ``CAMERA``."""
    scale = CAMERA.fx / CAMERA.eye[2]
    return slice(int(CAMERA.cx + x0 * scale), int(CAMERA.cx + x1 * scale))


def test_a_cast_shadow_darkens_the_table_on_the_side_away_from_the_light() -> None:
    """A 12 cm box lit from +x at 45°: with ``shadow=1`` the table 4-9 cm beyond its -x side is darker than the
    table as far beyond its +x side; without shadows the two sides match."""
    client, _ = connect()
    try:
        plane = reset_world(client)
        pybullet.changeVisualShape(plane, -1, rgbaColor=[0.8, 0.8, 0.8, 1.0], textureUniqueId=-1, physicsClientId=client)
        _box(client, 0.0)
        sides = {}
        for shadow in (0, 1):
            light = {"lightDirection": [1.0, 0.0, 1.0], "shadow": shadow, "lightAmbientCoeff": 0.3,
                     "lightDiffuseCoeff": 0.8}
            rgb = render(client, CAMERA, light=light)[0].astype(np.float64)
            rows = slice(54, 74)
            sides[shadow] = (rgb[rows, _columns(-0.09, -0.04)].mean(), rgb[rows, _columns(0.04, 0.09)].mean())
    finally:
        pybullet.disconnect(client)
    away, toward = sides[1]
    assert away < 0.9 * toward
    assert abs(sides[0][0] - sides[0][1]) < 1.0 and sides[1][1] == pytest.approx(sides[0][1], abs=1.0)


def test_blur_lowers_the_high_frequency_energy_and_keeps_the_mean() -> None:
    yy, xx = np.mgrid[0:96, 0:96]
    checker = (((xx // 3 + yy // 3) % 2) * 200 + 20).astype(np.uint8)
    rgb = np.repeat(checker[..., None], 3, axis=2)
    rng = np.random.default_rng(0)
    sharp = camera_rgb(rgb, {**PLAIN, "blur_px": 0.0}, rng)
    blurred = camera_rgb(rgb, {**PLAIN, "blur_px": 1.5}, rng)
    assert np.array_equal(sharp, rgb)  # no blur, unit gains, gamma 1, no noise: the image itself

    def energy(image: np.ndarray) -> float:
        return float(np.mean(cv2.Laplacian(image[..., 0].astype(np.float64), cv2.CV_64F) ** 2))

    assert energy(blurred) < 0.1 * energy(sharp)
    assert abs(float(blurred.mean()) - float(sharp.mean())) < 1.0


def test_exposure_is_a_gain_before_the_gamma_that_clips_at_white() -> None:
    rng = np.random.default_rng(0)
    grey = np.full((8, 8, 3), 80, np.uint8)
    assert set(np.unique(camera_rgb(grey, {**PLAIN, "exposure": 1.5}, rng))) == {120}
    assert set(np.unique(camera_rgb(grey, {**PLAIN, "exposure": 4.0}, rng))) == {255}  # 320: clipped
    ramp = np.repeat(np.tile(np.arange(0, 160, 2, dtype=np.uint8), (4, 1))[..., None], 3, axis=2)
    brighter = camera_rgb(ramp, {**PLAIN, "exposure": 1.25}, rng).astype(np.float64)
    assert brighter.mean() == pytest.approx(1.25 * ramp.mean(), abs=0.5)  # below white: the mean scales
    # the gain comes before the gamma: 255 (2 · 64 / 255)^0.5 = 181, not 2 · 255 (64 / 255)^0.5 (clipped)
    level = camera_rgb(np.full((2, 2, 3), 64, np.uint8), {**PLAIN, "gamma": 0.5, "exposure": 2.0}, rng)
    assert set(np.unique(level)) == {181}


@pytest.fixture(scope="module")
def bank(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    return texture_bank(tmp_path_factory.mktemp("bank"), seed=3)


def _look(texture: int = -1, rgba: list[float] | None = None, shiny: bool = False) -> dict:
    return {"texture": texture, "texture_kind": None, "dark": False, "rgba": rgba, "shiny": shiny,
            "specular": 0.5, "shininess": 10.0}


def test_textured_objects_vary_in_colour_and_dark_ones_are_dark(bank: list[str]) -> None:
    """Side by side under one light: a box with a printed texture has several times the colour spread of a
    plain box (whose top face is one colour), and a dark-tinted box reads darker than the plain one."""
    printed = TEXTURE_KINDS.index("printed") * VARIANTS
    records = [{"look": _look(printed, [0.9, 0.9, 0.9, 1.0])}, {"look": _look()},
               {"look": _look(-1, [0.08, 0.08, 0.08, 1.0]), "rgba": [0.6, 0.6, 0.6, 1.0]}]
    client, _ = connect()
    try:
        plane = reset_world(client)
        bodies = [_box(client, x, (0.025, 0.025, 0.02)) for x in (-0.08, 0.0, 0.08)]
        look = {"table_rgba": [0.5, 0.5, 0.5, 1.0], "surfaces": {"table": -1, "floor": -1, "background": []}}
        dress(client, plane, bodies, records, look, bank)
        rgb, _, segmentation = render(client, CAMERA, light={"lightDirection": [0.0, 0.0, 1.0]})
    finally:
        pybullet.disconnect(client)
    pixels = [rgb[segmentation == body].astype(np.float64) for body in bodies]
    spread = [float(p.std(axis=0).mean()) for p in pixels]
    assert spread[0] > 3.0 * spread[1] + 5.0
    assert pixels[2].mean() < 0.3 * pixels[1].mean()


def test_a_shiny_object_gets_a_white_highlight_where_the_light_mirrors_into_the_camera() -> None:
    """Light and camera straight above a flat top: the mirrored light meets the eye (5° off, the top being 5 cm
    off the axis: cos(5°)^10 = 0.96), so the top brightens by nearly ``specular`` · 255 in every channel; a
    plain object is untouched; with the light 60° off the mirror direction misses the eye and a shininess of
    60 leaves almost nothing."""
    client, _ = connect()
    try:
        reset_world(client)
        bodies = [_box(client, x, (0.03, 0.03, 0.02)) for x in (-0.05, 0.05)]
        rgb, depth, segmentation = render(client, CAMERA)
    finally:
        pybullet.disconnect(client)
    records = [{"look": {**_look(shiny=True), "specular": 0.3}}, {"look": _look()}]
    top = [(segmentation == body) & cv2.erode((segmentation == body).astype(np.uint8), np.ones((5, 5))).astype(bool)
           for body in bodies]
    lit = highlights(rgb, depth, segmentation, CAMERA, bodies, records, [0.0, 0.0, 1.0]).astype(np.float64)
    gain = lit - rgb.astype(np.float64)
    assert 0.9 * 0.3 * 255 < np.median(gain[top[0]]) <= 0.3 * 255 + 0.5
    assert np.ptp(gain[top[0]], axis=0).max() < 0.1 * 255 and (gain[top[0]].std(axis=0) < 5.0).all()
    assert not gain[segmentation != bodies[0]].any()
    records[0]["look"]["shininess"] = 60.0
    aside = highlights(rgb, depth, segmentation, CAMERA, bodies, records, [0.866, 0.0, 0.5]).astype(np.float64)
    assert np.median((aside - rgb)[top[0]]) < 1.0


def test_the_texture_bank_is_a_function_of_its_seed(tmp_path: Path) -> None:
    first, again, other = (texture_bank(tmp_path / name, seed=seed, size=32) for name, seed in
                           (("a", 5), ("b", 5), ("c", 6)))
    assert len(first) == len(TEXTURE_KINDS) * VARIANTS
    digest = [[hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in paths] for paths in (first, again, other)]
    assert digest[0] == digest[1] and not set(digest[0]) & set(digest[2])
    for kind in TEXTURE_KINDS:
        image = make_texture(np.random.default_rng(0), kind, 64)
        assert image.shape == (64, 64, 3) and image.min() >= 0.0 and image.max() <= 1.0 and image.std() > 0.01
    with pytest.raises(ValueError, match="texture kind must be one of"):
        make_texture(np.random.default_rng(0), "marble")


def test_drawn_looks_cover_their_ranges_and_every_value_is_stored() -> None:
    ranges = Randomization()
    drawn = [draw(np.random.default_rng(i), ranges, 300) for i in range(300)]
    rgb = [d["rgb"] for d in drawn]
    exposures = np.array([v["exposure"] for v in rgb])
    assert exposures.min() >= 0.6 and exposures.max() <= 1.6 and np.ptp(exposures) > 0.8
    blurred = np.array([v["blur_px"] for v in rgb])
    assert 0.4 < (blurred > 0).mean() < 0.6 and blurred.max() <= 1.5
    assert 0.6 < np.mean([v["light"]["shadow"] for v in rgb]) < 0.8
    elevations = np.degrees(np.arcsin([v["light"]["lightDirection"][2] for v in rgb]))
    assert elevations.min() >= 20.0 - 1e-9 and elevations.min() < 30.0
    looks = [look for d in drawn for look in d["objects"]["looks"]]
    assert all(len(d["objects"]["looks"]) == d["objects"]["count"] for d in drawn)
    assert 0.5 < np.mean([look["texture"] >= 0 for look in looks]) < 0.7
    assert 0.08 < np.mean([look["dark"] for look in looks]) < 0.22
    assert {look["texture_kind"] for look in looks if look["texture"] >= 0} == set(TEXTURE_KINDS)
    for d in drawn:
        surfaces = d["rgb"]["surfaces"]
        assert len(surfaces["background"]) == len(d["table"].get("background", []))
        if "size" not in d["table"]:
            assert surfaces["table"] == -1  # the endless plane stays plain
    assert json.loads(json.dumps(drawn)) == drawn  # plain data: what scene.json stores


EVERY_LOOK = replace(Randomization(), blur=1.0, shiny_object=1.0, object_texture=1.0, shadow=1.0,
                     background_texture=1.0, table_texture=1.0, table_finite=1.0, objects=(2, 2))


def _hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_the_same_seed_gives_the_same_bytes_twice_and_under_other_cpu_kernels(tmp_path: Path) -> None:
    """Every look switched on (textures, highlights, shadows, blur): two runs here and one with OpenCV's and
    numpy's AVX paths and OpenBLAS's kernel choice switched off write the same bytes."""
    settings = dict(res=96, seed=2, randomize=True, progress=False, randomization=EVERY_LOOK)
    generate_scenes(tmp_path / "here", 2, **settings)
    generate_scenes(tmp_path / "again", 2, **settings)
    scene = json.loads(next((tmp_path / "here").glob("*/scene.json")).read_text())
    assert scene["randomization"]["rgb"]["blur_px"] > 0 and all(
        o["look"]["shiny"] and o["look"]["texture"] >= 0 for o in scene["objects"] if "look" in o)
    other_host = {**os.environ, "OPENBLAS_CORETYPE": "Prescott", "OMP_NUM_THREADS": "1",
                  "OPENBLAS_NUM_THREADS": "1", "OPENCV_CPU_DISABLE": "AVX,AVX2,FMA3"}
    if np._core._multiarray_umath.__cpu_features__.get("X86_V3"):
        other_host["NPY_DISABLE_CPU_FEATURES"] = "X86_V3"
    script = ("import sys; from dataclasses import replace; from effgrasp.synth.generate import generate_scenes; "
              "from effgrasp.synth.randomize import Randomization; "
              f"generate_scenes(sys.argv[1], 2, res=96, seed=2, randomize=True, progress=False, "
              f"randomization=Randomization.from_dict({EVERY_LOOK.to_dict()!r}))")
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path / "there")], env=other_host,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    here = _hashes(tmp_path / "here")
    assert len(here) == 12 and here == _hashes(tmp_path / "again") == _hashes(tmp_path / "there")


def test_a_randomised_folder_of_the_generator_before_is_refused_and_a_fixed_one_is_not(tmp_path: Path) -> None:
    from effgrasp.errors import DatasetError
    from effgrasp.synth.generate import GENERATOR, ensure_scenes

    randomised = generation_manifest(4, {"randomize": True})
    assert randomised["generator"] == RANDOMIZED_GENERATOR > GENERATOR
    assert generation_manifest(4, {})["generator"] == GENERATOR  # fixed sets keep their version, and bytes
    older = {**randomised, "generator": GENERATOR}
    assert f"generator: {GENERATOR!r} -> {RANDOMIZED_GENERATOR!r}" in manifest_differences(older, randomised)
    (tmp_path / "manifest.json").write_text(json.dumps(older))
    with pytest.raises(DatasetError, match="generator"):
        ensure_scenes(tmp_path, 4, randomize=True)
