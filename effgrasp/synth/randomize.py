"""Domain randomisation of the synthetic scenes (``effgrasp-synth randomize=true``): the ranges and the draws.

:class:`Randomization` holds the ranges (``conf/synth.yaml``'s ``randomization`` node mirrors it);
:func:`draw` turns them into one scene's values from the scene's random generator (all of them are stored in
``scene.json`` under ``"randomization"``, so a scene can be replayed).  The models that apply the drawn values
live in :mod:`effgrasp.synth.sensors`: :func:`effgrasp.synth.sensors.sensor_depth` turns the perfect depth
into the sensor depth written as ``0_<id>_stereo_depth.tiff`` (kinds ``clean``, ``stereo`` and ``kinect``),
and :func:`effgrasp.synth.sensors.camera_rgb` applies the camera's blur, white balance, exposure, gamma and
noise to the RGB; the textures, object looks and highlights are :mod:`effgrasp.synth.appearance`'s, the
object families :mod:`effgrasp.synth.families`'.

Sizes are given at ``res = 300`` and scale with the image side: ``px_per_m`` is the image scale at the table
(pixels per metre at the look-at point), drawn log-uniformly.  At 300² the default [200, 1700] px/m puts a
2.5-8.5 cm gripper opening at 5-145 px: Cornell's 480→300 crop (median ≈ 25 px), Jacquard resized to 300
(10th-90th percentile 6-53 px) and close-ups larger than both.  The camera distance follows from the scale
and the drawn field of view (``distance = fx / px_per_m``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from effgrasp.synth.appearance import draw_look, draw_surfaces

Range = tuple[float, float]


@dataclass(frozen=True)
class Randomization:
    """Ranges of the randomised scene parameters (uniform in [low, high] unless said otherwise).

    Camera: ``px_per_m`` (log-uniform, at res 300), ``fov_deg``, ``tilt_deg`` (optical axis off the table
    normal, random azimuth), ``principal_px`` (principal point offset, each axis, at res 300).
    Table: ``table_height`` (m), ``table_tilt_deg``; with probability ``table_finite`` a finite table of
    ``table_size`` (m, each side) whose edges may be in view, the floor ``floor_drop`` m below it, with
    probability ``wall`` a wall ``wall_gap`` m beyond its far edge, and ``floor_clutter`` boxes on the floor
    (else the endless plane).  Objects: ``objects`` (count, integers, at most one per
    12 cm of view width), ``extent`` (m, largest side, capped at 45 % of the view and 35 % of the camera distance), ``distractors`` (count of
    flat 1.5-3.5 mm plates of ``distractor_size`` m: visible clutter too low to grasp).
    Depth sensor (:mod:`effgrasp.synth.sensors`): with probability ``clean_sensor`` no model (``clean``: the
    sensor file holds the perfect depth, as Jacquard's perfect-depth files do); else with probability
    ``kinect`` the structured-light model (projector shadows, Nguyen et al.'s axial noise ×
    ``kinect_noise_scale``, 1/8-pixel disparity steps, a ``flying`` fraction of edge pixels mixed between the
    surfaces), otherwise the ``stereo`` model (``noise_sigma0`` m, ``noise_sigma2`` m per m², ``quant_step2``
    m per m²); both drop pixels at discontinuities (``edge_drop`` probability, ``edge_dilate_px`` integers)
    and in ``holes`` random disks (count, integers) of up to ``hole_radius_px``.  Whatever the kind, with
    probability ``range_depth`` the sensor depth is written as Euclidean range instead of z.

    Object families (:mod:`effgrasp.synth.families`; shares of all objects, summing to at most 1, the rest
    ``random_urdfs`` meshes of ``extent``): ``tall_box`` (standing boxes ``tall_height`` m tall), ``thin``
    (plates, sticks, pens, cables, glasses and flat tools under 1.6 cm tall, ``thin_length`` m long),
    ``long_middle`` (bars ``long_length`` m long with a bulky end, a crossbar or an arm: graspable in the
    middle).  Each size is capped by the view as ``extent`` is (its low end then at most 60 % of the cap).

    Appearance (:mod:`effgrasp.synth.appearance`, :func:`effgrasp.synth.sensors.camera_rgb`): ``table_rgb``
    (each channel, 0-1; with probability ``table_neutral`` one grey level with ±0.04 of tint per channel: white,
    grey, beige tables), ``table_texture`` (probability of a texture on a finite table, any kind of
    :data:`effgrasp.synth.appearance.TEXTURE_KINDS`), ``background_texture`` (probability, for the floor and each
    background box of a finite table); per object ``object_texture``, ``dark_object`` and ``shiny_object``
    (probabilities) with the highlight's ``specular`` (0-1 of white) and ``shininess`` (Phong exponent).
    Lighting: ``light_elevation_deg`` (degrees above the table, the azimuth uniform), ``light_intensity``
    (diffuse coefficient), ``ambient``, ``light_specular`` (TinyRenderer's specular coefficient), ``shadow``
    (probability of cast shadows).  Camera: ``white_balance`` (gain per channel), ``exposure`` (one gain before
    the gamma, clipped at white), ``gamma``, ``blur`` (probability of a Gaussian defocus blur) of ``blur_px``
    (σ, pixels at res 300), ``rgb_noise`` (σ, 0-255 scale).
    """

    px_per_m: Range = (200.0, 1700.0)
    fov_deg: Range = (40.0, 70.0)
    tilt_deg: Range = (0.0, 50.0)
    principal_px: Range = (-6.0, 6.0)
    table_height: Range = (-0.05, 0.05)
    table_tilt_deg: Range = (0.0, 2.0)
    table_finite: float = 0.7
    table_size: Range = (0.3, 1.4)
    floor_drop: Range = (0.3, 1.5)
    wall: float = 0.7
    wall_gap: Range = (0.0, 0.4)
    floor_clutter: Range = (0, 4)
    objects: Range = (1, 2)
    extent: Range = (0.03, 0.15)
    distractors: Range = (0, 3)
    distractor_size: Range = (0.01, 0.04)
    noise_sigma0: Range = (0.0005, 0.0015)
    noise_sigma2: Range = (0.0005, 0.0025)
    quant_step2: Range = (0.0005, 0.002)
    edge_drop: Range = (0.5, 1.0)
    edge_dilate_px: Range = (0, 2)
    holes: Range = (0, 20)
    hole_radius_px: Range = (1.0, 4.0)
    kinect: float = 0.4
    clean_sensor: float = 0.25
    kinect_noise_scale: Range = (0.7, 1.5)
    flying: Range = (0.2, 0.8)
    range_depth: float = 0.4
    tall_box: float = 0.22
    thin: float = 0.3
    long_middle: float = 0.33
    tall_height: Range = (0.07, 0.20)
    thin_length: Range = (0.06, 0.18)
    long_length: Range = (0.12, 0.25)
    table_rgb: Range = (0.2, 0.95)
    table_neutral: float = 0.5
    table_texture: float = 0.5
    background_texture: float = 0.7
    object_texture: float = 0.6
    dark_object: float = 0.15
    shiny_object: float = 0.25
    specular: Range = (0.3, 0.9)
    shininess: Range = (8.0, 60.0)
    light_elevation_deg: Range = (20.0, 90.0)
    light_intensity: Range = (0.3, 1.0)
    ambient: Range = (0.2, 0.7)
    light_specular: Range = (0.0, 0.5)
    shadow: float = 0.7
    white_balance: Range = (0.85, 1.15)
    exposure: Range = (0.6, 1.6)
    gamma: Range = (0.8, 1.25)
    blur: float = 0.5
    blur_px: Range = (0.3, 1.5)
    rgb_noise: Range = (0.0, 4.0)

    def __post_init__(self) -> None:
        shares = self.tall_box + self.thin + self.long_middle
        if min(self.tall_box, self.thin, self.long_middle) < 0 or shares > 1.0 + 1e-9:
            raise ValueError(f"randomization: the object families' shares tall_box + thin + long_middle "
                             f"({self.tall_box:g} + {self.thin:g} + {self.long_middle:g}) must be >= 0 and sum to at most 1")

    @classmethod
    def from_dict(cls, record: dict[str, Any] | None) -> Randomization:
        """From a plain dict (a config node); lists become tuples; unknown keys raise ``TypeError``."""
        names = {f.name for f in fields(cls)}
        values = dict(record or {})
        unknown = set(values) - names
        if unknown:
            raise TypeError(f"unknown randomization keys {sorted(unknown)}; expected some of {sorted(names)}")
        return cls(**{k: tuple(v) if isinstance(v, list | tuple) else v for k, v in values.items()})

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def _uniform(rng: np.random.Generator, bounds: Range) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def _integer(rng: np.random.Generator, bounds: Range) -> int:
    return int(rng.integers(int(bounds[0]), int(bounds[1]) + 1))


def _capped(bounds: Range, cap: float) -> list[float]:
    """``[low, high]`` of ``bounds`` with ``high`` at most ``cap`` and ``low`` then at most 60 % of it (metres)."""
    high = min(bounds[1], cap)
    return [min(bounds[0], 0.6 * high), high]


def _exit_distance(offset: np.ndarray, half: np.ndarray, direction: np.ndarray) -> float:
    """Distance from the table origin along the unit ``direction`` (x, y) to the edge of the rectangle of
    half sides ``half`` centred at ``offset`` (the origin lies inside it)."""
    steps = [(offset[i] + math.copysign(half[i], direction[i])) / direction[i] for i in range(2)
             if abs(direction[i]) > 1e-9]
    return float(min(t for t in steps if t > 0))


def finite_table(rng: np.random.Generator, ranges: Randomization, margin: float, camera_azimuth_deg: float,
                 height: float) -> dict[str, Any]:
    """The finite-table fields of :class:`effgrasp.synth.world.Table`: ``size``, ``offset`` (the objects'
    area, ``margin`` m around the origin, stays on the table), ``drop``, ``floor_rgba`` and the
    ``background`` boxes (a wall beyond the edge the camera looks toward, clutter on the floor)."""
    size = np.array([max(_uniform(rng, ranges.table_size), 2.0 * margin + 0.02) for _ in range(2)])
    half = size / 2.0
    offset = np.array([_uniform(rng, (-(h - margin), h - margin)) for h in half])
    drop = _uniform(rng, ranges.floor_drop)
    floor_z = height - drop
    background: list[dict[str, Any]] = []
    away = math.radians(camera_azimuth_deg) + math.pi  # the camera sits toward its azimuth, looks the other way
    if rng.random() < ranges.wall:
        direction = np.array([math.cos(away), math.sin(away)])
        distance = _exit_distance(offset, half, direction) + _uniform(rng, ranges.wall_gap) + 0.03
        wall_height = drop + _uniform(rng, (0.1, 1.0))
        centre = direction * distance
        background.append({"half_extents": [0.025, _uniform(rng, (0.5, 1.5)), wall_height / 2.0],
                           "position": [float(centre[0]), float(centre[1]), floor_z + wall_height / 2.0],
                           "orientation": [0.0, 0.0, math.sin(away / 2.0), math.cos(away / 2.0)],
                           "rgba": [float(v) for v in rng.uniform(0.2, 0.95, size=3)] + [1.0]})
    for _ in range(_integer(rng, ranges.floor_clutter)):
        for _attempt in range(10):
            xy = rng.uniform(-1.5, 1.5, size=2)
            box = rng.uniform(0.03, 0.2, size=3)
            if np.any(np.abs(xy - offset) > half + box[:2] + 0.05):  # off the table (and not under it)
                yaw = _uniform(rng, (-math.pi, math.pi))
                background.append({"half_extents": [float(v) for v in box],
                                   "position": [float(xy[0]), float(xy[1]), floor_z + float(box[2])],
                                   "orientation": [0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)],
                                   "rgba": [float(v) for v in rng.uniform(0.1, 0.95, size=3)] + [1.0]})
                break
    return {"size": [float(v) for v in size], "offset": [float(v) for v in offset], "drop": drop,
            "background": background, "floor_rgba": [float(v) for v in rng.uniform(0.15, 0.8, size=3)] + [1.0]}


def sensor_kind(rng: np.random.Generator, ranges: Randomization) -> str:
    """``"clean"`` (probability ``clean_sensor``), else ``"kinect"`` (``kinect``) or ``"stereo"``."""
    if rng.random() < ranges.clean_sensor:
        return "clean"
    return "kinect" if rng.random() < ranges.kinect else "stereo"


def draw(rng: np.random.Generator, ranges: Randomization, res: int) -> dict[str, Any]:
    """One scene's randomised values (plain data, what ``scene.json`` stores under ``"randomization"``).

    Returns:
        ``camera`` (``fov_deg``, ``px_per_m`` at this ``res``, ``distance`` m from the look-at point, ``tilt_deg``,
        ``azimuth_deg``, ``principal_offset`` px, ``look_at`` (x, y) m), ``table``
        (:class:`effgrasp.synth.world.Table` fields),
        ``objects`` (count, ``extent_range`` m, ``spread`` m, the families' ``shares`` and ``sizes`` (m, capped
        by the view), one :func:`effgrasp.synth.appearance.draw_look` per object as ``looks``), ``distractors``
        (list of box half extents and yaw), ``sensor`` (the values of :func:`effgrasp.synth.sensors.sensor_depth`:
        ``kind`` from :func:`sensor_kind`, ``depth_as`` ``"z"`` or ``"range"``, the noise and hole parameters),
        ``rgb`` (table colour, the ``surfaces``' textures of :func:`effgrasp.synth.appearance.draw_surfaces`,
        ``getCameraImage``'s lighting arguments, white balance, exposure, gamma, ``blur_px`` (0: none), noise).
    """
    zoom = res / 300.0
    low, high = ranges.px_per_m
    px_per_m = float(math.exp(rng.uniform(math.log(low), math.log(high)))) * zoom
    fov = _uniform(rng, ranges.fov_deg)
    fx = res / (2.0 * math.tan(math.radians(fov) / 2.0))
    view = res / px_per_m  # metres of table across the image
    count = min(_integer(rng, ranges.objects), max(1, int(view / 0.12)))
    # objects stay within 45 % of the view and (so that perspective does not push a tall one out of a
    # close-up) 35 % of the camera distance
    cap = min(0.45 * view, 0.35 * fx / px_per_m)
    extent_high = min(ranges.extent[1], cap)
    extent_low = min(ranges.extent[0], 0.6 * extent_high)
    camera = {"fov_deg": fov, "px_per_m": px_per_m, "distance": fx / px_per_m,
              "tilt_deg": _uniform(rng, ranges.tilt_deg), "azimuth_deg": _uniform(rng, (-180.0, 180.0)),
              "principal_offset": [_uniform(rng, ranges.principal_px) * zoom for _ in range(2)],
              "look_at": [float(v) for v in rng.uniform(-0.01, 0.01, size=2)]}
    table = {"height": _uniform(rng, ranges.table_height), "tilt_deg": _uniform(rng, ranges.table_tilt_deg),
             "azimuth_deg": _uniform(rng, (-180.0, 180.0))}
    half_view = view / 2.0
    distractors = [{"half_extents": [_uniform(rng, ranges.distractor_size) / 2, _uniform(rng, ranges.distractor_size) / 2,
                                     _uniform(rng, (0.00075, 0.00175))],
                    "xy": [float(v) for v in rng.uniform(-0.6 * half_view, 0.6 * half_view, size=2)],
                    "yaw": _uniform(rng, (-math.pi, math.pi)),
                    "rgba": [float(v) for v in rng.uniform(0.1, 0.95, size=3)] + [1.0]}
                   for _ in range(_integer(rng, ranges.distractors))]
    objects = {"count": count, "extent_range": [extent_low, extent_high],
               "spread": max(0.4 * half_view - 0.02 * (count - 1) - extent_high / 2, 0.003),
               "shares": {"tall_box": ranges.tall_box, "thin": ranges.thin, "long_middle": ranges.long_middle},
               "sizes": {name: _capped(getattr(ranges, name), cap) for name in ("tall_height", "thin_length", "long_length")}}
    if rng.random() < ranges.table_finite:
        plates = max((math.hypot(*plate["xy"]) + max(plate["half_extents"][:2]) for plate in distractors), default=0.0)
        margin = max(objects["spread"] + extent_high / 2.0 + 0.02, plates + 0.02)
        table.update(finite_table(rng, ranges, margin, camera["azimuth_deg"], table["height"]))
    sensor = {"sigma0": _uniform(rng, ranges.noise_sigma0), "sigma2": _uniform(rng, ranges.noise_sigma2),
              "quant_step2": _uniform(rng, ranges.quant_step2), "edge_drop": _uniform(rng, ranges.edge_drop),
              "edge_dilate_px": _integer(rng, ranges.edge_dilate_px), "holes": _integer(rng, ranges.holes),
              "hole_radius_px": _uniform(rng, ranges.hole_radius_px) * zoom, "edge_jump_m": 0.004,
              "edge_rel": 0.01, "kind": sensor_kind(rng, ranges),
              "depth_as": "range" if rng.random() < ranges.range_depth else "z",
              "kinect_noise_scale": _uniform(rng, ranges.kinect_noise_scale), "flying": _uniform(rng, ranges.flying),
              "projector_side": 1 if rng.random() < 0.5 else -1}
    elevation = math.radians(_uniform(rng, ranges.light_elevation_deg))
    light_azimuth = rng.uniform(-math.pi, math.pi)
    neutral = bool(rng.random() < ranges.table_neutral)
    grey = _uniform(rng, ranges.table_rgb)
    table_rgba = [min(1.0, max(0.0, grey + _uniform(rng, (-0.04, 0.04)))) if neutral else _uniform(rng, ranges.table_rgb)
                  for _ in range(3)] + [1.0]
    surfaces = draw_surfaces(rng, ranges, len(table.get("background", ())), "size" in table)
    if surfaces["table"] >= 0:  # a textured table: a light tint, the texture gives the colours
        table_rgba = [_uniform(rng, (0.75, 1.0)) for _ in range(3)] + [1.0]
    rgb = {"table_rgba": table_rgba, "table_neutral": neutral, "surfaces": surfaces,
           "light": {"lightDirection": [math.cos(elevation) * math.cos(light_azimuth),
                                        math.cos(elevation) * math.sin(light_azimuth), math.sin(elevation)],
                     "lightColor": [_uniform(rng, (0.85, 1.0)) for _ in range(3)],
                     "lightDiffuseCoeff": _uniform(rng, ranges.light_intensity),
                     "lightAmbientCoeff": _uniform(rng, ranges.ambient),
                     "lightSpecularCoeff": _uniform(rng, ranges.light_specular),
                     "shadow": int(rng.random() < ranges.shadow)},
           "white_balance": [_uniform(rng, ranges.white_balance) for _ in range(3)],
           "exposure": _uniform(rng, ranges.exposure), "gamma": _uniform(rng, ranges.gamma),
           "blur_px": _uniform(rng, ranges.blur_px) * zoom if rng.random() < ranges.blur else 0.0,
           "noise": _uniform(rng, ranges.rgb_noise)}
    objects["looks"] = [draw_look(rng, ranges) for _ in range(count)]
    return {"camera": camera, "table": table, "objects": objects, "distractors": distractors, "sensor": sensor,
            "rgb": rgb}

