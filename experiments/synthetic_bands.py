"""How many objects of a folder of ``effgrasp-synth`` scenes stand in each height band (issue 41, item 2).

    python -m experiments.synthetic_bands DIR [DIR ...] [--json OUT.json]

The bands are those of the zero-shot failures on the shared Cornell images (docs/results/weights-pretraining.md):
``thin`` under 1.6 cm, ``middle`` 1.6-7 cm, ``tall`` 7 cm and more.  An object's height is its extent along the
table's normal as it rests in the scene (the settled pose of its ``scene.json`` record, the table of the scene
or the ground plane): from its geometry, not from the image, so an object hidden behind another counts too.
Boxes, cylinders and the compound shapes of `effgrasp.synth.families` are measured exactly; ``random_urdfs``
meshes from their vertices (the mesh file beside the URDF, at the URDF's scale times the record's
``globalScaling``).  Distractor plates (``"distractor": true``) are not objects and are left out.  Each object is
counted once under its ``family`` (the record's, else ``urdf`` for a mesh and ``kind`` for a primitive) too.

Prints one Markdown table per folder (objects per band, with their shares, and per family); ``--json`` writes
``{folder: {"objects", "bands": {band: count}, "families": {family: {band: count}}}}``.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pybullet
import pybullet_data

BANDS = (("thin", 0.0, 0.016), ("middle", 0.016, 0.07), ("tall", 0.07, float("inf")))


def band_of(height_m: float) -> str:
    """The band of a height in metres: ``thin`` (< 1.6 cm), ``middle`` (1.6-7 cm) or ``tall`` (>= 7 cm)."""
    for name, low, high in BANDS:
        if low <= height_m < high:
            return name
    raise ValueError(f"height {height_m!r} m is negative or not a number")


def _rotation(quaternion: Sequence[float]) -> np.ndarray:
    return np.asarray(pybullet.getMatrixFromQuaternion(list(quaternion)), dtype=np.float64).reshape(3, 3)


@functools.cache
def _mesh_vertices(urdf: str) -> np.ndarray:
    """``(N, 3)`` vertices (metres, at ``globalScaling`` 1) of a ``random_urdfs`` URDF's mesh."""
    path = Path(pybullet_data.getDataPath()) / urdf
    text = path.read_text()
    scale = float(text.split('scale="', 1)[1].split()[0]) if 'scale="' in text else 1.0
    mesh = path.with_suffix(".obj")
    vertices = [line.split()[1:4] for line in mesh.read_text().splitlines() if line.startswith("v ")]
    return np.asarray(vertices, dtype=np.float64) * scale


def _part_span(part: dict[str, Any], rotation: np.ndarray, centre: np.ndarray, normal: np.ndarray) -> tuple[float, float]:
    """The lowest and highest point along ``normal`` of one box / cylinder / sphere (``rotation`` (3, 3) and
    ``centre`` (3,) its world pose)."""
    along = float(centre @ normal)
    shape = part.get("shape", part.get("kind"))
    if shape == "box":
        reach = float(np.sum(np.asarray(part["half_extents"], dtype=np.float64) * np.abs(rotation.T @ normal)))
    elif shape == "sphere":
        reach = float(part["radius"])
    else:
        cosine = abs(float(rotation[:, 2] @ normal))
        reach = part["length"] / 2.0 * cosine + part["radius"] * float(np.sqrt(max(0.0, 1.0 - cosine * cosine)))
    return along - reach, along + reach


def object_height(record: dict[str, Any], normal: Sequence[float] = (0.0, 0.0, 1.0)) -> float:
    """Extent (metres) along the unit ``normal`` (the table's) of an object record at its pose
    (`effgrasp.synth.world.add_object`'s records: ``urdf``, ``box``, ``cylinder`` or ``compound``)."""
    normal = np.asarray(normal, dtype=np.float64)
    rotation, position = _rotation(record["orientation"]), np.asarray(record["position"], dtype=np.float64)
    if record["kind"] == "urdf":
        along = (_mesh_vertices(record["urdf"]) * float(record["scale"])) @ (rotation.T @ normal)
        return float(along.max() - along.min())
    if record["kind"] in ("box", "cylinder"):
        low, high = _part_span(record, rotation, position, normal)
        return high - low
    if record["kind"] != "compound":
        raise ValueError(f"unknown object kind {record['kind']!r}")
    spans = [_part_span(part, rotation @ _rotation(part["orientation"]),
                        position + rotation @ np.asarray(part["position"], dtype=np.float64), normal)
             for part in record["parts"]]
    return max(high for _, high in spans) - min(low for low, _ in spans)


def family_of(record: dict[str, Any]) -> str:
    """The family name an object is counted under: the record's ``family``, else its ``kind``."""
    return str(record.get("family", record["kind"]))


def scene_heights(scene: dict[str, Any]) -> list[tuple[str, float]]:
    """``(family, height m)`` of each object of a ``scene.json`` dict (distractors left out), measured along
    its table's normal (the ground plane's +z without a ``table``)."""
    normal = (0.0, 0.0, 1.0)
    if scene.get("table"):
        from effgrasp.synth.world import Table

        normal = tuple(Table.from_dict(scene["table"]).rotation[:, 2])
    return [(family_of(record), object_height(record, normal)) for record in scene["objects"]
            if not record.get("distractor")]


def folder_bands(root: str | Path) -> dict[str, Any]:
    """Counts of one folder of scenes: ``{"scenes", "objects", "bands": {band: count}, "families": {family:
    {band: count}}}`` (every band present, zeros included)."""
    folders = sorted(p for p in Path(root).iterdir() if (p / "scene.json").is_file())
    if not folders:
        raise FileNotFoundError(f"{root}: no scene folder (a sub-folder holding scene.json)")
    bands = {name: 0 for name, _, _ in BANDS}
    families: dict[str, dict[str, int]] = {}
    objects = 0
    for folder in folders:
        for family, height in scene_heights(json.loads((folder / "scene.json").read_text())):
            band = band_of(height)
            bands[band] += 1
            families.setdefault(family, {name: 0 for name, _, _ in BANDS})[band] += 1
            objects += 1
    return {"scenes": len(folders), "objects": objects, "bands": bands, "families": dict(sorted(families.items()))}


def markdown(root: str | Path, counts: dict[str, Any]) -> str:
    """One folder's counts as a Markdown table: a row for all objects, then one per family."""
    names = [name for name, _, _ in BANDS]
    lines = [f"{root}: {counts['objects']} objects in {counts['scenes']} scenes",
             "", "| objects | " + " | ".join(f"{n} ({'< 1.6' if n == 'thin' else '1.6-7' if n == 'middle' else '>= 7'} cm)"
                                          for n in names) + " |",
             "| --- |" + " --- |" * len(names)]

    def row(label: str, bands: dict[str, int]) -> str:
        total = max(sum(bands.values()), 1)
        return f"| {label} | " + " | ".join(f"{bands[n]} ({100 * bands[n] / total:.0f} %)" for n in names) + " |"

    lines.append(row("all", counts["bands"]))
    lines += [row(family, bands) for family, bands in counts["families"].items()]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="synthetic_bands", description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", help="folders of effgrasp-synth scenes")
    parser.add_argument("--json", help="write the counts here as JSON")
    args = parser.parse_args(argv)
    results = {}
    for folder in args.folders:
        try:
            results[folder] = folder_bands(folder)
        except FileNotFoundError as err:
            print(f"synthetic_bands: {err}", file=sys.stderr)
            return 2
        print(markdown(folder, results[folder]) + "\n")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
