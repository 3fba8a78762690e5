"""The record of a shard folder (``<out>/effgrasp_shards.json``, written by `effgrasp.data.shards.write_shards`)
and its checks: a build into the folder and a data config that reads it (``data.shards=DIR``) must agree with it.

The record holds:

- ``settings`` (:func:`shard_settings`): every setting that changes a stored sample or its id
  (:data:`SAMPLE_SETTINGS`): the reader class, the canvas (``output_size``, ``crop``, ``crop_size``,
  ``resolution``: `effgrasp.data.transforms.SampleTransform.canvas`), the depth file (``depth``, Jacquard and the
  synthetic scenes) and, for Cornell, ``run_threshold``, which decides its object ids (so its object-wise folds)
  where they come from runs of images (:func:`effgrasp.data.cornell.object_runs`); ``null`` where they come from
  the archive's ``z.txt``, which uses no threshold.  A data config's are :func:`factory_settings`;
  :meth:`ShardSet.check_reads_as` refuses the first that differs, in one line.
- ``build``: ``num_workers`` and ``chunk_bytes`` of the build (litdata's checkpoints are per worker: an
  interrupted build finishes with these, whatever a later run asks).
- per part (``root``, ``test_root``): the sample count, every sample's object id and source path, the SHA-256
  of the source lines (:func:`source_lines`, kept in ``<part>/sources.tsv``) and whether the part is complete.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from effgrasp.data import DatasetError
from effgrasp.data.base import GraspDataset
from effgrasp.data.cache import file_key
from effgrasp.errors import ConfigError

SHARDS_FORMAT = "effgrasp-shards/1"
MANIFEST = "effgrasp_shards.json"
SOURCES = "sources.tsv"
SHARD_PARTS = ("root", "test_root")  # the data config's folders, each shard part a subfolder of that name
# What a stored sample or its object id depends on: recorded, and checked against the data config that reads it.
SAMPLE_SETTINGS = ("reader", "output_size", "crop", "crop_size", "resolution", "depth", "run_threshold")


def shard_settings(reader: GraspDataset) -> dict[str, Any]:
    """A reader's :data:`SAMPLE_SETTINGS`, plain data (``run_threshold`` only for a reader that has one)."""
    transform = reader.transform
    settings = {
        "reader": f"{type(reader).__module__}.{type(reader).__name__}",
        "output_size": int(transform.output_size),
        "crop": transform.crop,
        "crop_size": None if transform.crop_size is None else int(transform.crop_size),
        "resolution": float(transform.resolution),
        "depth": getattr(reader, "depth_kind", None),
    }
    if hasattr(reader, "run_threshold"):  # Cornell: None when the ids come from z.txt
        runs = getattr(reader, "object_source", "runs") == "runs"
        settings["run_threshold"] = float(reader.run_threshold) if runs else None
    return settings


def factory_settings(factory: Callable[..., Any], output_size: int) -> dict[str, Any]:
    """The :data:`SAMPLE_SETTINGS` a data config's reader factory (a ``functools.partial`` of a reader class)
    would use, from its keywords and the class's defaults: no file is listed.  ``resolution``: the readers make
    their canvases at `SampleTransform`'s default (they take no such argument)."""
    from effgrasp.data.transforms import SampleTransform

    func = getattr(factory, "func", factory)
    keywords = dict(getattr(factory, "keywords", {}) or {})
    defaults = {name: p.default for name, p in inspect.signature(func).parameters.items()
                if p.default is not inspect.Parameter.empty}
    chosen = {**defaults, **keywords}
    crop_size = chosen.get("crop_size")
    resolution = chosen.get("resolution", inspect.signature(SampleTransform).parameters["resolution"].default)
    settings = {"reader": f"{func.__module__}.{func.__name__}", "output_size": int(output_size),
                "crop": chosen.get("crop", "center"), "crop_size": None if crop_size is None else int(crop_size),
                "resolution": float(resolution)}
    if "depth" in chosen:
        settings["depth"] = chosen["depth"]
    if "run_threshold" in chosen:
        settings["run_threshold"] = float(chosen["run_threshold"])
    return settings


def source_lines(reader: GraspDataset) -> list[str]:
    """One line per sample: ``index``, its object id, the SHA-1 of its parsed grasps (the label file's content
    as read) and the key (`effgrasp.data.cache.file_key`: path, mtime, size) of each of its image files."""
    lines = []
    for index, record in enumerate(reader.records):
        paths = [p for p in (record.rgb_path, record.depth_path, record.mask_path) if p is not None]
        grasps = hashlib.sha1(np.ascontiguousarray(record.polygons, np.float32).tobytes()).hexdigest()
        lines.append(f"{index}\t{record.object_id}\tgrasps {grasps}\t" + "\t".join(file_key([p]) for p in paths))
    return lines


def part_record(reader: GraspDataset, lines: Sequence[str]) -> dict[str, Any]:
    """The manifest entry of one part: count, object ids, paths, the sources' SHA-256."""
    return {
        "samples": len(reader.records),
        "object_ids": [str(r.object_id) for r in reader.records],
        "paths": [str(r.rgb_path) for r in reader.records],
        "sources_sha256": hashlib.sha256("\n".join(lines).encode()).hexdigest(),
        "root": str(Path(reader.root).resolve()),
        "complete": False,
    }


def read_manifest(out: str | Path) -> dict[str, Any]:
    """``<out>/effgrasp_shards.json``; `DatasetError` (one line) when missing or not effgrasp's."""
    path = Path(out) / MANIFEST
    if not path.is_file():
        raise DatasetError(f"{out}: no {MANIFEST}: not a shard folder written by effgrasp-shard")
    manifest = json.loads(path.read_text())
    if manifest.get("format") != SHARDS_FORMAT:
        raise DatasetError(f"{path}: format {manifest.get('format')!r}, expected {SHARDS_FORMAT!r}")
    return manifest


def write_manifest(path: Path, manifest: Mapping[str, Any]) -> None:
    """``manifest`` as JSON at ``path``, replaced in one step (a reader never sees half of it)."""
    temporary = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    temporary.write_text(json.dumps(manifest, indent=1))
    os.replace(temporary, path)


def first_difference(stored: Mapping[str, Any], wanted: Mapping[str, Any], prefix: str = "") -> str | None:
    """``"key: stored vs wanted"`` of the first key (in ``wanted``'s order) whose values differ, else None."""
    for key, value in wanted.items():
        if key not in stored:
            return f"{prefix}{key}: absent vs {value!r}"
        if stored[key] != value:
            return f"{prefix}{key}: {stored[key]!r} vs {value!r}"
    return None


def first_source_difference(stored_lines: list[str], lines: list[str]) -> str:
    """The first sample whose :func:`source_lines` line differs, recorded vs now (or the counts)."""
    for old, new in zip(stored_lines, lines, strict=False):
        if old != new:
            return f"sample {new.split(chr(9))[0]}: {old.split(chr(9), 1)[-1]!r} recorded, {new.split(chr(9), 1)[-1]!r} now"
    return f"{len(stored_lines)} samples recorded, {len(lines)} now"


class ShardSet:
    """A shard folder's record: per part the object ids (``groups``) and paths, and the sample settings.

    Args:
        directory: what ``effgrasp-shard out=`` wrote.
    Raises:
        DatasetError: no complete record there.
    """

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self.manifest = read_manifest(self.directory)
        for part, record in self.manifest["parts"].items():
            if not record.get("complete"):
                raise DatasetError(f"{self.directory / part}: an interrupted effgrasp-shard build: run it again to "
                                   "finish it")
        self.settings = self.manifest["settings"]

    def has(self, part: str) -> bool:
        return part in self.manifest["parts"]

    def groups(self, part: str = "root") -> list[str]:
        """Object id of every sample of ``part`` (all images of one object share it)."""
        return list(self.manifest["parts"][part]["object_ids"])

    def __len__(self) -> int:
        return int(self.manifest["parts"]["root"]["samples"])

    def size(self, part: str = "root") -> int:
        return int(self.manifest["parts"][part]["samples"])

    def check_reads_as(self, wanted: Mapping[str, Any]) -> None:
        """`ConfigError` (one line) naming the first of a data config's sample settings (:func:`factory_settings`)
        that differs from the shards' (a Cornell ``run_threshold`` recorded as null, ids from z.txt, matches any)."""
        for key in SAMPLE_SETTINGS:
            if key not in wanted or (key == "run_threshold" and self.settings.get(key, "absent") is None):
                continue
            if key not in self.settings:
                raise ConfigError(f"data.shards={self.directory}: no record of {key} (an older effgrasp-shard), but "
                                  f"the data config asks for {key}={wanted[key]!r} (re-shard with these settings)")
            if wanted[key] != self.settings[key]:
                raise ConfigError(f"data.shards={self.directory}: written with {key}={self.settings[key]!r}, "
                                  f"but the data config asks for {key}={wanted[key]!r} (re-shard with these settings)")
