"""Object families of the randomised scenes that ``random_urdfs`` lacks, in the height bands where the pretrained
net fails on the shared Cornell images (docs/results/weights-pretraining.md, "Zero-shot failures by the
object's height"): standing boxes 7 cm and taller, thin things under 1.6 cm, and long objects grasped in the
middle.  :func:`family_record` builds one object record of a family (a variant drawn uniformly):

- ``tall_box``: ``box`` — a box standing on its base, ``tall_height`` m tall, 3-7.5 cm on its thin side (what the
  gripper spans) and 1-2.5 times that on the other (cereal and tea boxes);
- ``thin`` (every variant 1.2-1.55 cm tall: under 1.6 cm, and tall enough for the simulated fingers):
  ``plate`` (a phone, a case: a box 30-80 % as wide as long, 2-7 cm), ``stick`` (a box 0.8-1.6 cm wide),
  ``pen`` (a cylinder 1.2-1.25 cm across with a clip along its top), ``cable`` (a bent chain of 4-8 cylinders
  with a sphere at each joint), ``glasses`` (folded glasses lying flat: two lens frames 4-6 × 2.5-4.5 cm and
  the bridge) and ``tool`` (a handle 1.2-2.5 cm wide and a flat, wider head at one end), each
  ``THIN_HEIGHT`` tall;
- ``long_middle`` (1.6-6.5 cm tall; a bar 1.6-3.5 cm square-ish, ``long_length`` m long): ``hammer`` (a bulky
  head across one end, 6-12 cm across), ``brush`` (a wide block in line at one end), ``t_bar`` (a crossbar at
  one end) and ``l_bar`` (an arm at a right angle at one end).

Lengths along the object are drawn from the scene's ``sizes`` (``effgrasp.synth.randomize.draw``'s
``objects.sizes``, metres, capped by the view).  A one-part object is a plain ``box`` record; the
others (a pen included) are ``compound`` records (:func:`effgrasp.synth.world.add_object`): ``parts``, each ``{"shape": "box" |
"cylinder" | "sphere", "half_extents" | "radius" (+ "length"), "position", "orientation"}`` in the body frame,
whose origin is the parts' centroid (uniform density), so that pybullet's centre of mass is the object's.  Every
record carries ``family`` and ``variant``; every object lies on its flat bottom with a random yaw and weighs
``MASS_KG``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pybullet

FAMILY_VARIANTS = {"tall_box": ("box",), "thin": ("plate", "stick", "pen", "cable", "glasses", "tool"),
                   "long_middle": ("hammer", "brush", "t_bar", "l_bar")}
# Every family object weighs 0.3 kg: in the simulated trials (effgrasp.synth.trials, 40 N fingers) a tall box of
# 0.1 kg slipped out of 15 of 16 labelled grasps and one of 0.3 kg out of 1 of 16; a hammer of 0.5 kg turned out
# of 8 of 24 (its head pulls), of 0.3 kg out of 5.
MASS_KG = 0.3
# Every thin object's height (m): under 1.6 cm, not under 1.2 cm: the trials' fingertips stop 4 mm above the
# table, and a box 0.8-1.0 cm tall slipped out of nearly every labelled grasp (1.2 cm: 1 of 16 at 0.5 kg).
THIN_HEIGHT = (0.012, 0.0155)
_FLAT = (0.0, 0.0, 0.0, 1.0)


def _box(half: Sequence[float], x: float = 0.0, y: float = 0.0, bottom: float = 0.0) -> dict[str, Any]:
    """A box part whose bottom face lies at height ``bottom`` (the object's frame, z up)."""
    half = [float(v) for v in half]
    return {"shape": "box", "half_extents": half, "position": [float(x), float(y), float(bottom) + half[2]],
            "orientation": list(_FLAT)}


def _rod(radius: float, length: float, x: float, y: float, yaw: float) -> dict[str, Any]:
    """A cylinder part lying on the ground of the object's frame, its axis at ``yaw`` in the plane."""
    orientation = pybullet.getQuaternionFromEuler([0.0, math.pi / 2.0, float(yaw)])
    return {"shape": "cylinder", "radius": float(radius), "length": float(length),
            "position": [float(x), float(y), float(radius)], "orientation": list(orientation)}


def _volume(part: dict[str, Any]) -> float:
    if part["shape"] == "box":
        hx, hy, hz = part["half_extents"]
        return 8.0 * hx * hy * hz
    if part["shape"] == "cylinder":
        return math.pi * part["radius"] ** 2 * part["length"]
    return 4.0 / 3.0 * math.pi * part["radius"] ** 3


def _tall_box(rng: np.random.Generator, sizes: Mapping[str, Sequence[float]]) -> list[dict[str, Any]]:
    height, cap = rng.uniform(*sizes["tall_height"]), sizes["tall_height"][1]
    thin = rng.uniform(0.03, max(0.03, min(0.075, 0.6 * cap)))
    wide = rng.uniform(thin, max(thin, min(2.5 * thin, 0.2, cap)))
    return [_box([wide / 2.0, thin / 2.0, height / 2.0])]


def _thin(rng: np.random.Generator, variant: str, length: float) -> list[dict[str, Any]]:
    if variant == "plate":
        width = min(max(rng.uniform(0.3, 0.8) * length, 0.02), 0.07, length)
        return [_box([length / 2.0, width / 2.0, rng.uniform(*THIN_HEIGHT) / 2.0])]
    if variant == "stick":
        return [_box([length / 2.0, rng.uniform(0.008, 0.016) / 2.0, rng.uniform(*THIN_HEIGHT) / 2.0])]
    if variant == "pen":  # a barrel with a clip along its top at one end
        radius = rng.uniform(THIN_HEIGHT[0], THIN_HEIGHT[1] - 0.003) / 2.0
        clip = rng.uniform(0.2, 0.35) * length
        return [_rod(radius, length, 0.0, 0.0, 0.0),
                _box([clip / 2.0, 0.002, 0.0015], length / 2.0 - clip / 2.0 - 0.005, 0.0, 2.0 * radius - 0.001)]
    if variant == "cable":
        count, radius = int(rng.integers(4, 9)), rng.uniform(*THIN_HEIGHT) / 2.0
        step, heading, point = length / count, 0.0, (0.0, 0.0)
        parts = []
        for index in range(count):
            heading += rng.uniform(-0.7, 0.7) if index else 0.0
            end = (point[0] + step * math.cos(heading), point[1] + step * math.sin(heading))
            parts.append(_rod(radius, step, (point[0] + end[0]) / 2.0, (point[1] + end[1]) / 2.0, heading))
            if index:
                parts.append({"shape": "sphere", "radius": float(radius), "position": [point[0], point[1], radius],
                              "orientation": list(_FLAT)})
            point = end
        return parts
    if variant == "glasses":  # folded glasses lying flat: two lens frames and the bridge, one height
        lens, tall, gap = rng.uniform(0.04, 0.06), rng.uniform(0.025, 0.045), rng.uniform(0.01, 0.02)
        height = rng.uniform(*THIN_HEIGHT)
        centre = gap / 2.0 + lens / 2.0
        return [_box([lens / 2.0, tall / 2.0, height / 2.0], -centre), _box([lens / 2.0, tall / 2.0, height / 2.0], centre),
                _box([gap / 2.0 + 0.002, 0.004, height / 2.0], 0.0, tall / 2.0 - 0.005)]
    if variant == "tool":
        handle = rng.uniform(0.6, 0.8) * length
        width, thick = rng.uniform(0.012, 0.025), rng.uniform(*THIN_HEIGHT)
        head = length - handle
        return [_box([handle / 2.0, width / 2.0, thick / 2.0], handle / 2.0),
                _box([head / 2.0, rng.uniform(0.03, 0.06) / 2.0, thick * rng.uniform(0.8, 1.0) / 2.0], handle + head / 2.0)]
    raise ValueError(f"thin variant must be one of {FAMILY_VARIANTS['thin']}, got {variant!r}")


def _long_middle(rng: np.random.Generator, variant: str, length: float) -> list[dict[str, Any]]:
    width, height = rng.uniform(0.016, 0.035), rng.uniform(0.016, 0.035)
    if variant in ("hammer", "brush"):
        along = rng.uniform(0.025, 0.045) if variant == "hammer" else rng.uniform(0.05, 0.09)
        across = rng.uniform(0.06, 0.12) if variant == "hammer" else rng.uniform(0.04, 0.08)
        bar = max(length - along, 0.5 * length)
        head = [along / 2.0, across / 2.0, rng.uniform(height, min(0.065, 2.5 * height)) / 2.0]
        return [_box([bar / 2.0, width / 2.0, height / 2.0], bar / 2.0), _box(head, bar + along / 2.0)]
    arm = rng.uniform(0.08, 0.15) if variant == "t_bar" else rng.uniform(0.06, 0.12)
    if variant == "t_bar":
        return [_box([(length - width) / 2.0, width / 2.0, height / 2.0], (length - width) / 2.0),
                _box([width / 2.0, arm / 2.0, height / 2.0], length - width / 2.0)]
    if variant == "l_bar":
        return [_box([length / 2.0, width / 2.0, height / 2.0], length / 2.0),
                _box([width / 2.0, (arm - width) / 2.0, height / 2.0], length - width / 2.0, arm / 2.0)]
    raise ValueError(f"long_middle variant must be one of {FAMILY_VARIANTS['long_middle']}, got {variant!r}")


def family_parts(rng: np.random.Generator, family: str, sizes: Mapping[str, Sequence[float]],
                 variant: str | None = None) -> tuple[str, list[dict[str, Any]]]:
    """``(variant, parts)`` of one object of ``family`` (its ``variant`` drawn uniformly unless given): parts
    in a frame whose ground (the object's bottom) is z = 0 (module doc)."""
    if family not in FAMILY_VARIANTS:
        raise ValueError(f"object family must be one of {tuple(FAMILY_VARIANTS)}, got {family!r}")
    variants = FAMILY_VARIANTS[family]
    drawn = variants[int(rng.integers(len(variants)))]
    variant = drawn if variant is None else variant
    if variant not in variants:
        raise ValueError(f"{family} variant must be one of {variants}, got {variant!r}")
    if family == "tall_box":
        return variant, _tall_box(rng, sizes)
    length_range = sizes["thin_length"] if family == "thin" else sizes["long_length"]
    length = float(rng.uniform(*length_range))
    if family == "thin":
        return variant, _thin(rng, variant, length)
    return variant, _long_middle(rng, variant, length)


def family_record(rng: np.random.Generator, family: str, sizes: Mapping[str, Sequence[float]], xy: Sequence[float],
                  drop: float, rgba: list[float], variant: str | None = None) -> dict[str, Any]:
    """One object record of ``family`` (module doc; ``variant`` drawn unless given) lying ``drop`` m above the
    ground at ``xy`` (x, y) m with a random yaw; :func:`effgrasp.synth.world.add_object` builds it."""
    variant, parts = family_parts(rng, family, sizes, variant)
    yaw = float(rng.uniform(-math.pi, math.pi))
    volumes = [_volume(part) for part in parts]
    total = math.fsum(volumes)
    centroid = [math.fsum(v * part["position"][axis] for v, part in zip(volumes, parts, strict=True)) / total
                for axis in range(3)]
    common = {"family": family, "variant": variant, "object_id": -1, "mass": MASS_KG, "rgba": rgba}
    position = [float(xy[0]), float(xy[1]), float(drop) + centroid[2]]
    if len(parts) == 1 and parts[0]["shape"] == "box":
        return dict(kind="box", half_extents=parts[0]["half_extents"], position=position,
                    orientation=list(pybullet.getQuaternionFromEuler([0.0, 0.0, yaw])), **common)
    for piece in parts:
        piece["position"] = [float(piece["position"][axis] - centroid[axis]) for axis in range(3)]
    return dict(kind="compound", parts=parts, position=position,
                orientation=list(pybullet.getQuaternionFromEuler([0.0, 0.0, yaw])), **common)


def compound_body(client: int, record: dict[str, Any]) -> int:
    """The pybullet body of a ``compound`` record (module doc): one base of the parts' shapes, its inertial
    frame at the body origin (the centroid)."""
    parts = record["parts"]
    kinds = {"box": pybullet.GEOM_BOX, "cylinder": pybullet.GEOM_CYLINDER, "sphere": pybullet.GEOM_SPHERE}
    shapes = [kinds[part["shape"]] for part in parts]
    half = [part.get("half_extents", [0.0, 0.0, 0.0]) for part in parts]
    radii = [part.get("radius", 0.0) for part in parts]
    lengths = [part.get("length", 0.0) for part in parts]
    positions = [part["position"] for part in parts]
    orientations = [part["orientation"] for part in parts]
    collision = pybullet.createCollisionShapeArray(shapes, halfExtents=half, radii=radii, lengths=lengths,
                                                   collisionFramePositions=positions,
                                                   collisionFrameOrientations=orientations, physicsClientId=client)
    visual = pybullet.createVisualShapeArray(shapes, halfExtents=half, radii=radii, lengths=lengths,
                                             visualFramePositions=positions, visualFrameOrientations=orientations,
                                             physicsClientId=client)
    body = pybullet.createMultiBody(float(record.get("mass", 0.1)), collision, visual, record["position"],
                                    record["orientation"], physicsClientId=client)
    pybullet.changeVisualShape(body, -1, rgbaColor=record.get("rgba", [0.8, 0.3, 0.2, 1.0]), physicsClientId=client)
    pybullet.changeDynamics(body, -1, lateralFriction=1.0, rollingFriction=0.01, spinningFriction=0.01,
                            physicsClientId=client)
    return body
