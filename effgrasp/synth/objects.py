"""The objects of the synthetic scenes: the ``pybullet_data/random_urdfs`` families (object id ``k`` is a
``test`` object when ``k % 5 == 0``, else ``train``), their native sizes, random object records and the
physics settling of a dropped scene."""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pybullet
import pybullet_data

from effgrasp.synth.arithmetic import norm
from effgrasp.synth.families import FAMILY_VARIANTS, family_record

OBJECT_COUNT = 1000
FAMILIES = ("train", "test")
SHAPES = ("urdf", "bar", "box", "mixed")
# shape="mixed": the share of each kind of object (the rest are random_urdfs), see sample_object_records
MIXED_SHARES = {"rod": 0.2, "cylinder": 0.15, "slab": 0.15}


# ----------------------------------------------------------------------------------------------- objects


def object_family(objects: str) -> list[int]:
    """The ``random_urdfs`` ids of a family: ``test`` = ids with ``id % 5 == 0``, ``train`` = the others."""
    if objects not in FAMILIES:
        raise ValueError(f"objects must be one of {FAMILIES}, got {objects!r}")
    return [k for k in range(OBJECT_COUNT) if (k % 5 == 0) == (objects == "test")]


def urdf_path(object_id: int) -> str:
    """The URDF of ``random_urdfs`` object ``object_id``, relative to ``pybullet_data.getDataPath()``."""
    return f"random_urdfs/{object_id:03d}/{object_id:03d}.urdf"


@functools.cache
def native_extent(object_id: int) -> float:
    """Largest axis-aligned extent (metres) of a ``random_urdfs`` mesh at ``globalScaling = 1``."""
    directory = Path(pybullet_data.getDataPath()) / "random_urdfs" / f"{object_id:03d}"
    urdf = (directory / f"{object_id:03d}.urdf").read_text()
    scale = 1.0
    marker = 'scale="'
    if marker in urdf:
        scale = float(urdf.split(marker, 1)[1].split()[0])
    vertices = [line.split()[1:4] for line in (directory / f"{object_id:03d}.obj").read_text().splitlines()
                if line.startswith("v ")]
    points = np.asarray(vertices, dtype=np.float64) * scale
    return float((points.max(axis=0) - points.min(axis=0)).max())


def random_quaternion(rng: np.random.Generator) -> list[float]:
    """A uniformly random rotation as a quaternion (x, y, z, w)."""
    q = rng.normal(size=4)
    length = norm(q)  # (not numpy's BLAS norm: the same bits on every host, effgrasp.synth.arithmetic)
    return [float(v) / length for v in q]


def sample_object_records(rng: np.random.Generator, family: Sequence[int], objects_per_scene: int = 1,
                          shape: str = "urdf", extent_range: tuple[float, float] = (0.04, 0.10),
                          spread: float = 0.03, shares: Mapping[str, float] | None = None,
                          sizes: Mapping[str, Sequence[float]] | None = None) -> list[dict[str, Any]]:
    """Random object records (before settling) for one scene; see :func:`effgrasp.synth.world.add_object`.

    ``urdf`` objects are scaled so that their largest extent is uniform in ``extent_range`` (metres); ``bar``
    is a thin box (8-12 cm × 1.2-2 cm × 1.5-2.5 cm) lying flat with a random yaw; ``box`` a box of 2-6 cm
    sides.  ``mixed`` draws each object's kind by ``shares`` (default ``MIXED_SHARES``), else a ``urdf`` one:
    the flat, thin things of real tables that random_urdfs lacks (pens, tools, phones), each lying flat with a
    random yaw and its length uniform in ``extent_range``: a ``rod`` (box 0.7-2 cm wide, 0.6-1.8 cm tall), a
    ``cylinder`` (0.7-2.4 cm across) and a ``slab`` (box 30-70 % as wide as long, at least 2 cm, 0.8-2.5 cm
    tall); the randomised scenes' ``shares`` (:func:`object_mix`) add the families of
    :mod:`effgrasp.synth.families` (``tall_box``, ``thin``, ``long_middle``, sized by ``sizes``).
    Positions are uniform in a square of half side ``spread`` (+ 2 cm per extra object).
    """
    half_side = spread + 0.02 * (objects_per_scene - 1)
    records = []
    for index in range(objects_per_scene):
        x, y = (float(v) for v in rng.uniform(-half_side, half_side, size=2))
        rgba = [float(v) for v in rng.uniform(0.1, 0.95, size=3)] + [1.0]
        drop = 0.02 + 0.06 * index
        kind = shape
        if shape == "mixed":
            draw, kind = rng.random(), "urdf"
            for name, share in (MIXED_SHARES if shares is None else shares).items():
                if draw < share:
                    kind = name
                    break
                draw -= share
        if kind in MIXED_SHARES:
            records.append(_flat_primitive(rng, kind, extent_range, [x, y], drop, rgba))
            continue
        if kind in FAMILY_VARIANTS:
            if sizes is None:
                raise ValueError(f"object family {kind!r} needs the sizes of effgrasp.synth.randomize.draw")
            records.append(family_record(rng, kind, sizes, [x, y], drop, rgba))
            continue
        if kind == "urdf":
            object_id = int(rng.choice(family))
            extent = float(rng.uniform(*extent_range))
            records.append(dict(kind="urdf", object_id=object_id, urdf=urdf_path(object_id),
                                scale=extent / native_extent(object_id), position=[x, y, drop + extent / 2],
                                orientation=random_quaternion(rng), rgba=rgba))
            continue
        if kind == "bar":
            half = [rng.uniform(0.04, 0.06), rng.uniform(0.006, 0.01), rng.uniform(0.0075, 0.0125)]
            yaw = float(rng.uniform(-math.pi, math.pi))
            orientation = list(pybullet.getQuaternionFromEuler([0.0, 0.0, yaw]))
        elif kind == "box":
            half = [rng.uniform(0.01, 0.03) for _ in range(3)]
            orientation = random_quaternion(rng)
        else:
            raise ValueError(f"shape must be one of {SHAPES}, got {shape!r}")
        half = [float(v) for v in half]
        records.append(dict(kind="box", object_id=-1, half_extents=half, mass=0.1,
                            position=[x, y, drop + max(half)], orientation=orientation, rgba=rgba))
    return records


def _flat_primitive(rng: np.random.Generator, kind: str, extent_range: tuple[float, float], xy: list[float],
                    drop: float, rgba: list[float]) -> dict[str, Any]:
    """One ``rod`` / ``cylinder`` / ``slab`` record of :func:`sample_object_records` (``shape="mixed"``)."""
    length = float(rng.uniform(*extent_range))
    yaw = float(rng.uniform(-math.pi, math.pi))
    if kind == "cylinder":
        radius = float(min(rng.uniform(0.0035, 0.012), length / 3.0))
        # the cylinder's axis (its local z) laid along the yaw direction in the table plane
        orientation = list(pybullet.getQuaternionFromEuler([0.0, math.pi / 2.0, yaw]))
        return dict(kind="cylinder", object_id=-1, radius=radius, length=length, mass=0.1,
                    position=[xy[0], xy[1], drop + radius], orientation=orientation, rgba=rgba)
    if kind == "rod":
        width = float(min(rng.uniform(0.007, 0.02), length / 3.0))
        height = float(rng.uniform(0.006, min(0.018, 1.2 * width)))
    else:
        width = float(max(rng.uniform(0.3, 0.7) * length, min(0.02, length)))
        height = float(rng.uniform(0.008, 0.025))
    orientation = list(pybullet.getQuaternionFromEuler([0.0, 0.0, yaw]))
    return dict(kind="box", object_id=-1, half_extents=[length / 2.0, width / 2.0, height / 2.0], mass=0.1,
                position=[xy[0], xy[1], drop + height / 2.0], orientation=orientation, rgba=rgba)


def object_mix(families: Mapping[str, float], shape: str) -> dict[str, float] | None:
    """The share of each kind of object in a randomised scene (what ``mixed`` draws by), from the families'
    shares (``tall_box``, ``thin``, ``long_middle``: :class:`effgrasp.synth.randomize.Randomization`): for
    ``shape="urdf"`` the families themselves (the rest ``random_urdfs``); for ``mixed`` also ``MIXED_SHARES``'
    rods, cylinders and slabs, which take their share of what the families leave (by default half of it, as
    they take half of all objects without the families); ``None`` for ``bar`` and ``box`` (that shape alone)."""
    if shape not in ("urdf", "mixed"):
        return None
    mix = {name: float(share) for name, share in families.items()}
    rest = 1.0 - math.fsum(mix.values())
    if shape == "mixed":
        mix.update({name: share * rest for name, share in MIXED_SHARES.items()})
    return mix


def record_extent(record: dict[str, Any]) -> float:
    """Largest side (metres) of an object record: a box's, a cylinder's, a mesh's at its scale; for a
    ``compound``, the diameter of the circle about the body origin that holds every part."""
    if record["kind"] == "box":
        return 2.0 * max(record["half_extents"])
    if record["kind"] == "cylinder":
        return max(record["length"], 2.0 * record["radius"])
    if record["kind"] == "compound":
        reach = [math.hypot(*part["position"][:2]) + (max(part["half_extents"]) if part["shape"] == "box" else
                                                        max(part.get("length", 0.0) / 2.0, part["radius"]))
                 for part in record["parts"]]
        return 2.0 * max(reach)
    return record["scale"] * native_extent(record["object_id"])


def settle(client: int, bodies: Sequence[int], max_steps: int = 720, min_steps: int = 24,
           speed_tol: float = 2e-3) -> int:
    """Step until every body's linear (m/s) and angular (rad/s) speed stays below ``speed_tol`` for 10
    consecutive steps (after ``min_steps``), at most ``max_steps``; returns the number of steps taken."""
    calm = 0
    for step in range(1, max_steps + 1):
        pybullet.stepSimulation(physicsClientId=client)
        fastest = 0.0
        for body in bodies:
            linear, angular = pybullet.getBaseVelocity(body, physicsClientId=client)
            fastest = max(fastest, *(abs(v) for v in linear), *(abs(v) for v in angular))
        calm = calm + 1 if fastest < speed_tol else 0
        if step >= min_steps and calm >= 10:
            return step
    return max_steps
