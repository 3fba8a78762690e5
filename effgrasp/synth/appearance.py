"""The look of a randomised scene (``effgrasp-synth randomize=true``): procedural textures, the per-object and
per-surface looks, and the white specular highlights that TinyRenderer does not draw.

- :func:`texture_bank` writes ``len(TEXTURE_KINDS) × VARIANTS`` textures (PNG, 256²) once per generated set,
  from the set's seed: ``stripes`` (2-3 colours, any of four directions), ``checks``, ``printed`` (a packaging
  print: colour blocks, a disk and rows of dark text-like dashes), ``wood`` (grain that wobbles), ``cloth`` (a
  fine weave of two close colours, mottled, sometimes plaid) and ``speckle`` (granite, carpet).  Texture
  ``k`` is of kind ``TEXTURE_KINDS[k // VARIANTS]``.
- :func:`draw_look` draws one object's look (:class:`effgrasp.synth.randomize.Randomization`'s
  ``object_texture``, ``dark_object``, ``shiny_object``, ``specular``, ``shininess``); :func:`draw_surfaces`
  the textures of the table, the floor and the background boxes.  Both are plain data, stored in ``scene.json``
  under ``"randomization"``.
- :func:`dress` applies them in the pybullet world (TinyRenderer multiplies a texture by the body's
  ``rgbaColor``, so a textured body gets a light tint, a dark one a dark tint).
- :func:`highlights` adds the shiny objects' highlights to the rendered RGB: Phong's ``strength ·
  max(0, r · v)^shininess`` in white, ``r`` the light direction mirrored about the surface normal (from the
  perfect depth, back-projected), ``v`` the direction to the eye.  TinyRenderer's own specular term
  (``lightSpecularCoeff``, drawn per scene) is one coefficient for every body and tinted by the body's colour.

Every step is host-independent (`effgrasp.synth.arithmetic`): textures use numpy's exactly rounded arithmetic and a
sine table from ``math``; the highlights' power comes from `effgrasp.synth.arithmetic.power`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pybullet

from effgrasp.synth.arithmetic import cos_sin, power

TEXTURE_KINDS = ("stripes", "checks", "printed", "wood", "cloth", "speckle")
VARIANTS = 8
TEXTURE_SIZE = 256
_SINE_STEPS = 4096
_SINE = cos_sin(2.0 * math.pi * np.arange(_SINE_STEPS) / _SINE_STEPS)[1]  # sin(2π k / 4096), from math


def _sine(cycles: np.ndarray) -> np.ndarray:
    """``sin(2π · cycles)`` (float64, any shape) from a 4096-step table: the same bits on every host."""
    return _SINE[np.floor(np.asarray(cycles) * _SINE_STEPS).astype(np.int64) % _SINE_STEPS]


def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """``(size, size)`` float64 in [0, 1]: a ``cells``² grid of uniform values, interpolated (smoothstep)."""
    grid = rng.random((cells + 1, cells + 1))
    t = np.arange(size, dtype=np.float64) * cells / size
    i = np.floor(t).astype(np.int64)
    f = t - i
    f = f * f * (3.0 - 2.0 * f)
    rows = grid[i] * (1.0 - f)[:, None] + grid[i + 1] * f[:, None]  # (size, cells + 1)
    return rows[:, i] * (1.0 - f)[None, :] + rows[:, i + 1] * f[None, :]


def _colour(rng: np.random.Generator, low: float = 0.05, high: float = 0.95) -> np.ndarray:
    """An RGB colour (3,) in [0, 1]: any hue, brightness uniform in [low, high], saturation leaning to muted
    (the square of a uniform: half the colours below 0.25)."""
    hue, saturation, value = rng.random() * 6.0, rng.random() ** 2, rng.uniform(low, high)
    sector = int(hue) % 6
    f = hue - int(hue)
    p, q, t = value * (1.0 - saturation), value * (1.0 - saturation * f), value * (1.0 - saturation * (1.0 - f))
    return np.array([(value, q, p, p, t, value)[sector], (t, value, value, q, p, p)[sector],
                     (p, p, t, value, value, q)[sector]])


def _mix(a: np.ndarray, b: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """``(H, W, 3)``: colour ``a`` where ``weight`` (H, W) is 0, ``b`` where it is 1."""
    return a[None, None, :] * (1.0 - weight[..., None]) + b[None, None, :] * weight[..., None]


def make_texture(rng: np.random.Generator, kind: str, size: int = TEXTURE_SIZE) -> np.ndarray:
    """One procedural texture of ``kind`` (one of ``TEXTURE_KINDS``): ``(size, size, 3)`` float64 RGB in [0, 1]."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    if kind == "stripes":
        along = (xx, yy, xx + yy, xx - yy + size)[int(rng.integers(4))]
        colours = [_colour(rng) for _ in range(int(rng.integers(2, 4)))]
        period = float(rng.uniform(0.03, 0.25)) * size
        phase = (along / period) % 1.0
        image = np.empty((size, size, 3))
        for index, colour in enumerate(colours):
            image[(phase * len(colours) >= index) & (phase * len(colours) < index + 1)] = colour
        return image
    if kind == "checks":
        cells = int(rng.integers(2, 17))
        return _mix(_colour(rng), _colour(rng), ((xx * cells // size + yy * cells // size) % 2))
    if kind == "printed":
        image = np.ones((size, size, 3)) * _colour(rng, 0.3, 1.0)
        for _ in range(int(rng.integers(2, 7))):  # colour blocks
            x0, y0 = (int(v) for v in rng.integers(0, size - size // 16, size=2))
            w, h = (int(v) for v in rng.integers(size // 16, size // 2, size=2))
            image[y0:y0 + h, x0:x0 + w] = _colour(rng)
        cx, cy, radius = (float(v) for v in rng.uniform(0.2 * size, 0.8 * size, size=3) * (1.0, 1.0, 0.25))
        image[(xx - cx) ** 2 + (yy - cy) ** 2 < radius * radius] = _colour(rng)
        ink = _colour(rng, 0.0, 0.25)
        for _ in range(int(rng.integers(2, 9))):  # lines of "text": dashes 2-6 px tall
            row, height = int(rng.integers(0, size - 6)), int(rng.integers(2, 7))
            x = int(rng.integers(0, size // 2))
            while x < size - 2:
                width = int(rng.integers(2, 9))
                image[row:row + height, x:x + width] = ink
                x += width + int(rng.integers(1, 4))
        return image
    if kind == "wood":
        red = rng.uniform(0.35, 0.85)
        green = red * rng.uniform(0.55, 0.75)
        base = np.array([red, green, green * rng.uniform(0.4, 0.7)])
        wobble = _smooth_noise(rng, size, int(rng.integers(2, 5))) * rng.uniform(0.5, 2.5)
        grain = 0.5 + 0.5 * _sine(rng.uniform(6.0, 20.0) * yy / size + wobble)
        fine = _smooth_noise(rng, size, 64)
        shade = 1.0 - rng.uniform(0.15, 0.45) * grain - 0.08 * fine
        return base[None, None, :] * shade[..., None]
    if kind == "cloth":
        base = _colour(rng)
        other = np.clip(base * rng.uniform(0.75, 1.25, size=3), 0.0, 1.0)
        thread = int(rng.integers(1, 4))
        image = _mix(base, other, ((xx // thread + yy // thread) % 2))
        image *= (0.85 + 0.3 * _smooth_noise(rng, size, 8))[..., None]
        if rng.random() < 0.5:  # plaid: bands of a third colour both ways
            period = int(rng.integers(max(4, size // 16), max(5, size // 4)))
            width = int(rng.integers(2, max(3, size // 32)))
            band = ((xx % period) < width) | ((yy % period) < width)
            image[band] = image[band] * 0.4 + _colour(rng) * 0.6
        return np.clip(image, 0.0, 1.0)
    if kind == "speckle":
        base, dots = _colour(rng), _colour(rng)
        mottle = _smooth_noise(rng, size, int(rng.integers(4, 33)))
        image = base[None, None, :] * (0.75 + 0.5 * mottle)[..., None]
        image[rng.random((size, size)) < rng.uniform(0.05, 0.35)] = dots
        return np.clip(image, 0.0, 1.0)
    raise ValueError(f"texture kind must be one of {TEXTURE_KINDS}, got {kind!r}")


def texture_bank(directory: str | Path, seed: int = 0, size: int = TEXTURE_SIZE) -> list[str]:
    """Write the ``len(TEXTURE_KINDS) × VARIANTS`` textures of a set (``texture_<k>.png``, ``size``², texture ``k``
    of kind ``TEXTURE_KINDS[k // VARIANTS]``) into ``directory`` (made if missing); returns their paths.  The same ``seed``
    gives the same images."""
    rng = np.random.default_rng(seed)
    Path(directory).mkdir(parents=True, exist_ok=True)
    paths = []
    for index in range(len(TEXTURE_KINDS) * VARIANTS):
        image = make_texture(rng, TEXTURE_KINDS[index // VARIANTS], size)
        path = str(Path(directory) / f"texture_{index}.png")
        cv2.imwrite(path, np.rint(image[..., ::-1] * 255.0).astype(np.uint8))
        paths.append(path)
    return paths


def draw_texture(rng: np.random.Generator, kinds: tuple[str, ...] = TEXTURE_KINDS) -> int:
    """A texture index of :func:`texture_bank`, its kind uniform among ``kinds``."""
    kind = TEXTURE_KINDS.index(kinds[int(rng.integers(len(kinds)))])
    return kind * VARIANTS + int(rng.integers(VARIANTS))


def draw_look(rng: np.random.Generator, ranges: Any) -> dict[str, Any]:
    """One object's look from ``ranges`` (:class:`effgrasp.synth.randomize.Randomization`): ``texture`` (an index of
    :func:`texture_bank` with probability ``object_texture``, else -1), ``dark`` (probability ``dark_object``),
    ``rgba`` (a dark tint 0.02-0.15 for a dark object, a light one 0.55-1.0 for a textured one, else None: the
    record's own colour), ``shiny`` (probability ``shiny_object``) with its highlight ``specular`` (0-1 of
    white) and ``shininess`` (Phong exponent)."""
    texture = draw_texture(rng) if rng.random() < ranges.object_texture else -1
    dark = bool(rng.random() < ranges.dark_object)
    rgba = None
    if dark:
        rgba = [float(v) for v in rng.uniform(0.02, 0.15, size=3)] + [1.0]
    elif texture >= 0:
        rgba = [float(v) for v in rng.uniform(0.55, 1.0, size=3)] + [1.0]
    shiny = bool(rng.random() < ranges.shiny_object)
    return {"texture": texture, "texture_kind": TEXTURE_KINDS[texture // VARIANTS] if texture >= 0 else None,
            "dark": dark, "rgba": rgba, "shiny": shiny, "specular": float(rng.uniform(*ranges.specular)),
            "shininess": float(rng.uniform(*ranges.shininess))}


def draw_surfaces(rng: np.random.Generator, ranges: Any, background_boxes: int, finite: bool) -> dict[str, Any]:
    """Textures of the table, the floor and each background box (indices of :func:`texture_bank`, -1 =
    plain): a ``finite`` table's with probability ``table_texture`` (the endless plane stays plain: its mesh,
    ``plane100.obj``, stretches a texture over 2 m, 8 mm a texel), the others each with ``background_texture``."""
    table = draw_texture(rng) if rng.random() < ranges.table_texture and finite else -1
    floor = draw_texture(rng) if rng.random() < ranges.background_texture else -1
    boxes = [draw_texture(rng) if rng.random() < ranges.background_texture else -1 for _ in range(background_boxes)]
    return {"table": table, "floor": floor, "background": boxes}


def dress(client: int, support: int, bodies: list[int], records: list[dict[str, Any]], look: dict[str, Any],
          textures: list[str]) -> None:
    """Colour and texture the world of a randomised scene: the support (``support``: the endless plane or the
    finite table's slab; bodies below its id are the floor, then the background boxes, in the order of
    :func:`effgrasp.synth.world.reset_world`) from ``look`` (the ``rgb`` values of
    :func:`effgrasp.synth.randomize.draw`: ``table_rgba`` and the ``surfaces`` of :func:`draw_surfaces`; a
    textured floor or box keeps its colour as the tint, a plain floor loses plane.urdf's checker) and each object
    body from its record's ``look`` (:func:`draw_look`)."""
    loaded: dict[int, int] = {}

    def texture(index: int) -> int:
        if index < 0 or not textures:
            return -1
        if index not in loaded:
            loaded[index] = pybullet.loadTexture(textures[index % len(textures)], physicsClientId=client)
        return loaded[index]

    surfaces = look["surfaces"]
    pybullet.changeVisualShape(support, -1, rgbaColor=look["table_rgba"], textureUniqueId=texture(surfaces["table"]),
                               physicsClientId=client)
    if support > 0:  # a finite table: body 0 is the floor, then the background boxes
        for body, index in enumerate([surfaces["floor"], *surfaces["background"]][:support]):
            pybullet.changeVisualShape(body, -1, textureUniqueId=texture(index), physicsClientId=client)
    for body, record in zip(bodies, records, strict=True):
        own = record.get("look")
        if own is None:
            continue
        rgba = own["rgba"] if own["rgba"] is not None else record.get("rgba", [0.8, 0.3, 0.2, 1.0])
        pybullet.changeVisualShape(body, -1, rgbaColor=rgba, textureUniqueId=texture(own["texture"]),
                                   physicsClientId=client)


def surface_normals(points: np.ndarray) -> np.ndarray:
    """Unit normals ``(H, W, 3)`` of the surface through the back-projected pixels ``points (H, W, 3)``
    (central differences; the sign is not fixed)."""
    du = np.zeros_like(points)
    dv = np.zeros_like(points)
    du[:, 1:-1] = points[:, 2:] - points[:, :-2]
    dv[1:-1] = points[2:] - points[:-2]
    normal = np.stack([du[..., 1] * dv[..., 2] - du[..., 2] * dv[..., 1],
                       du[..., 2] * dv[..., 0] - du[..., 0] * dv[..., 2],
                       du[..., 0] * dv[..., 1] - du[..., 1] * dv[..., 0]], axis=-1)
    length = np.sqrt(normal[..., 0] * normal[..., 0] + normal[..., 1] * normal[..., 1] + normal[..., 2] * normal[..., 2])
    return normal / np.maximum(length, 1e-12)[..., None]


def highlights(rgb: np.ndarray, depth: np.ndarray, segmentation: np.ndarray, camera: Any, bodies: list[int],
               records: list[dict[str, Any]], light_direction: list[float]) -> np.ndarray:
    """``rgb (H, W, 3) uint8`` with the white highlights of the shiny objects (records whose ``look`` has
    ``shiny``; module doc), from the perfect ``depth (H, W)`` metres, ``segmentation (H, W)`` body ids, the
    ``camera`` (:class:`effgrasp.synth.world.Camera`) and the unit ``light_direction`` (toward the light, world)."""
    shiny = [(body, record["look"]) for body, record in zip(bodies, records, strict=True)
             if record.get("look", {}).get("shiny")]
    if not shiny:
        return rgb
    v, u = np.mgrid[0:depth.shape[0], 0:depth.shape[1]]
    points = camera.back_project(u, v, depth.astype(np.float64))
    normals = surface_normals(points)
    view = np.asarray(camera.eye, dtype=np.float64) - points
    view = view / np.sqrt(view[..., 0] ** 2 + view[..., 1] ** 2 + view[..., 2] ** 2)[..., None]
    facing = normals[..., 0] * view[..., 0] + normals[..., 1] * view[..., 1] + normals[..., 2] * view[..., 2]
    normals = np.where((facing < 0)[..., None], -normals, normals)  # toward the camera
    light = np.asarray(light_direction, dtype=np.float64)
    light = light / math.sqrt(math.fsum(float(c) * float(c) for c in light))
    lit = normals[..., 0] * light[0] + normals[..., 1] * light[1] + normals[..., 2] * light[2]
    out = rgb.astype(np.float64)
    for body, look in shiny:
        where = (segmentation == body) & (lit > 0)
        if not where.any():
            continue
        n, e, d = normals[where], view[where], lit[where]
        mirrored = 2.0 * d[:, None] * n - light[None, :]
        cosine = np.clip(mirrored[:, 0] * e[:, 0] + mirrored[:, 1] * e[:, 1] + mirrored[:, 2] * e[:, 2], 0.0, 1.0)
        out[where] += (255.0 * look["specular"] * power(cosine, look["shininess"]))[:, None]
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
