"""Shards at the training scale: a dataset written once by litdata (``effgrasp-shard``) and read back, item for
item, as the file readers read it (``data.shards=DIR``).

**What a stored sample holds** (:func:`stored_sample`): the train transform's deterministic first step, the
*canvas* (`effgrasp.data.transforms.SampleTransform.canvas`: the source window reduced to the output scale —
Cornell's 640 × 480 becomes 400 × 300, Jacquard's 1024² becomes 300²), so nothing at source resolution is read
again:

- ``rgb``: ``(h, w, 3)`` uint8;
- ``depth``: ``(h, w)`` float16 of ``depth - depth_offset`` metres, ``depth_offset`` the float32 median of the
  canvas depth.  Rounding: at most ``2^-11 |depth - depth_offset|`` (float16 keeps 11 significant bits), i.e.
  under 0.25 mm within 0.5 m of the median — a tenth of the 2 mm depth noise of the train augmentation
  (`tests/test_shards.py` checks the bound on the stored values);
- ``mask``: ``(h, w)`` uint8, the canvas's 0..1 object fraction × 255 (the items do not use it);
- ``polygons``: ``(N, 4, 2)`` float32 positive grasps in source pixels; ``to_canvas`` ``(3, 3)``, ``side``,
  ``source_shape`` ``(2,)``: the canvas's geometry;
- ``index`` (the sample's index in its reader: splits and augmentation seeds use it); ``meta``: a JSON string
  ``{"object_id", "path"}`` (a plain string naming a ``.png`` would be stored by litdata as that image).

Both depths and colour are stored, so one shard folder serves ``data.modality=d|rgb|rgbd``; depth is the reader's
(``data.dataset.depth=perfect|stereo`` for Jacquard and the synthetic scenes, holes inpainted at the source scale
as the reader does).

**The folder** (:func:`write_shards`): ``<out>/root/`` (``data.root``) and, when the data config has one,
``<out>/test_root/`` (``data.test_root``), each a litdata dataset (``litdata.optimize``: chunks of
``chunk_bytes``, ``num_workers`` processes, a progress bar, ``use_checkpoint`` so that an interrupted build
resumes), and ``<out>/effgrasp_shards.json`` (:mod:`effgrasp.data.shard_record`): the format, every setting that
changes a stored sample or its object id, the build's ``num_workers`` and ``chunk_bytes`` (an interrupted build
resumes with them), and per part the sample count, every sample's object id and source path, and the SHA-256 of
the source files' keys (path, size, mtime of each; the keys themselves in ``<part>/sources.tsv``).  Writing into
a folder whose record differs is refused with one line naming the first difference; so is reading it with a data
config whose settings differ.

**Reading** (:class:`ShardDataset`, a ``litdata.StreamingDataset``): a part's indices (the same
:func:`effgrasp.data.datamodule.split_indices` over the stored object ids as the file readers, so no source file
is listed) become the dataset's region of interest (``litdata``'s ``subset_dataset``); litdata shuffles by
chunk and within it, deals the chunks to DDP ranks and loader workers, and keeps the loader's state for a
mid-epoch resume (:class:`ShardLoader`, a ``StreamingDataLoader``).  Each item is then made as the file reader
makes it: train items by `SampleTransform.augment_canvas` seeded by ``(seed, epoch, index)``, eval items by
`SampleTransform.eval_from_canvas`, targets by the same encoder (`effgrasp.data.base.grasp_item`).

**The epoch** is the model's, as for the file readers (whose keys ``(epoch, index)`` carry the epoch Lightning
gives their sampler): `GraspDataModule` gives the train loader the trainer's ``current_epoch`` ``e``, which
:class:`ShardLoader` writes, when an iteration starts, into memory its dataset shares with the loader's workers;
each worker reads it when it starts iterating, so epoch ``e`` draws litdata's order of its epoch ``e + 1``
(litdata counts from 1) and the augmentation of epoch ``e`` with any number of (persistent) workers and however
early the epoch stops (``limit_train_batches``, ``max_steps``).  litdata alone moves a persistent worker's epoch
on only when the worker runs out of samples: a fit whose epochs stop early trained on epoch 0's subset and
augmentation every epoch.  A resume state (``load_state_dict``: Lightning's ``last.ckpt``) applies to the first
iteration after it is loaded, in every worker; outside a trainer an iteration counts as the next epoch.
"""

from __future__ import annotations

import copy
import json
import logging
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from effgrasp.data import DatasetError
from effgrasp.data.base import GraspDataset, Representation, SampleRecord, grasp_item
from effgrasp.data.sample import MODALITY_CHANNELS
from effgrasp.data.shard_record import (
    MANIFEST,
    SHARDS_FORMAT,
    SOURCES,
    first_difference,
    first_source_difference,
    part_record,
    read_manifest,
    shard_settings,
    source_lines,
    write_manifest,
)
from effgrasp.data.transforms import SampleTransform
from effgrasp.errors import ConfigError

log = logging.getLogger("effgrasp.shards")


# ----------------------------------------------------------------------------------------------- storage


def encode_depth(depth: np.ndarray) -> tuple[np.ndarray, np.float32]:
    """``(depth - offset as float16, offset)``: ``offset`` the float32 median of ``depth`` (metres)."""
    offset = np.float32(np.median(depth))
    return (depth - offset).astype(np.float16), offset


def decode_depth(stored: np.ndarray, offset: float) -> np.ndarray:
    """The float32 metres of :func:`encode_depth`'s pair.

    float16 → float32 is exact in any implementation; torch's vectorised conversion is ~5× faster than
    NumPy's on a 300² canvas (0.04 against 0.2 ms, one core), a part of every shard item.
    """
    if not stored.size or not stored.flags.writeable:  # torch.from_numpy warns on a read-only array
        return stored.astype(np.float32) + np.float32(offset)
    widened = torch.from_numpy(np.ascontiguousarray(stored)).float().numpy()
    widened += np.float32(offset)
    return widened


_EMPTY = {"rgb": np.zeros((0, 0, 3), np.uint8), "depth": np.zeros((0, 0), np.float16),
          "mask": np.zeros((0, 0), np.uint8)}


def stored_sample(reader: GraspDataset, record: SampleRecord, index: int) -> dict[str, Any]:
    """The shard item of sample ``index`` of ``reader`` (see the module doc; absent arrays are empty)."""
    arrays = reader._decode(record)
    reader._check_shapes(arrays, record)
    canvas = reader.transform.canvas(arrays.get("rgb"), arrays.get("depth"), arrays.get("mask"), record.polygons)
    depth, offset = (_EMPTY["depth"], np.float32(0.0)) if canvas["depth"] is None else encode_depth(canvas["depth"])
    mask = canvas["mask"]
    return {
        "index": int(index),
        "rgb": _EMPTY["rgb"] if canvas["rgb"] is None else np.ascontiguousarray(canvas["rgb"]),
        "depth": depth,
        "depth_offset": float(offset),
        "mask": _EMPTY["mask"] if mask is None else np.round(np.clip(mask, 0.0, 1.0) * 255.0).astype(np.uint8),
        "polygons": np.asarray(record.polygons, np.float32).reshape(-1, 4, 2),
        "to_canvas": np.asarray(canvas["to_canvas"], np.float64),
        "side": float(canvas["side"]),
        "source_shape": np.asarray(canvas["source_shape"], np.int64),
        # one JSON string: litdata serialises a str that names an image file as that image
        "meta": json.dumps({"object_id": str(record.object_id), "path": str(record.rgb_path)}),
    }


def canvas_of(stored: Mapping[str, Any], with_mask: bool = False) -> dict[str, Any]:
    """The `SampleTransform.canvas` dict of a stored sample (the mask only when asked: no item uses it)."""
    rgb, depth, mask = stored["rgb"], stored["depth"], stored["mask"]
    return {
        "rgb": rgb if rgb.size else None,
        "depth": decode_depth(depth, stored["depth_offset"]) if depth.size else None,
        "mask": (mask.astype(np.float32) / np.float32(255.0)) if with_mask and mask.size else None,
        "to_canvas": np.asarray(stored["to_canvas"], np.float64),
        "side": np.float64(stored["side"]),
        "source_shape": np.asarray(stored["source_shape"], np.int64),
    }


class _SampleWriter:
    """The ``fn`` of ``litdata.optimize``: sample index -> :func:`stored_sample` (the inputs are plain indices:
    litdata records them, as JSON, in its resume checkpoints).  The reader (its records, no cache) goes to each
    worker pickled with this object."""

    def __init__(self, reader: GraspDataset) -> None:
        self.reader = copy.copy(reader)
        self.reader.cache = type(reader.cache)(None)  # nothing kept: each sample is written once

    def __call__(self, index: int) -> dict[str, Any]:
        import cv2

        cv2.setNumThreads(1)  # one core per litdata worker
        return stored_sample(self.reader, self.reader.records[int(index)], int(index))


def write_shards(readers: Mapping[str, GraspDataset], out: str | Path, num_workers: int = 1,
                 chunk_bytes: str | int = "32MB", progress: bool = True, start_method: str = "spawn") -> dict[str, Any]:
    """Write each reader (``{"root": reader, "test_root": reader}``) into ``<out>/<part>/``; returns the manifest.

    Resumes an interrupted build of the same settings and sources (litdata's checkpoints) with the
    ``num_workers`` and ``chunk_bytes`` it started with (recorded as ``build``; litdata's checkpoints are per
    worker; one logged line when they differ from the ones asked for); a complete part is left as it is.  Raises
    `DatasetError` (one line) when ``out`` holds another record (settings or source files differ: the first
    difference is named) or files that effgrasp-shard did not write.

    ``start_method``: how litdata starts its worker processes.  ``spawn`` (the default): a fresh interpreter
    each (a few seconds of imports), safe in a process that already runs threads; ``fork`` is faster to start
    but can deadlock a worker on a lock another thread of the parent held (seen here once, in a test process).
    litdata sets the start method for the whole process; the previous one is restored afterwards.
    """
    import multiprocessing

    from litdata import optimize

    out = Path(out)
    settings = shard_settings(next(iter(readers.values())))
    lines = {part: source_lines(reader) for part, reader in readers.items()}
    asked = {"num_workers": max(1, int(num_workers)), "chunk_bytes": chunk_bytes}
    wanted = {"format": SHARDS_FORMAT, "settings": settings, "build": asked,
              "parts": {part: part_record(reader, lines[part]) for part, reader in readers.items()}}
    manifest_path = out / MANIFEST
    if manifest_path.is_file():
        manifest = read_manifest(out)
        difference = first_difference(manifest["settings"], settings, "settings.")
        if difference is None and sorted(manifest["parts"]) != sorted(wanted["parts"]):
            difference = f"parts: {sorted(manifest['parts'])} vs {sorted(wanted['parts'])}"
        for part in wanted["parts"]:
            if difference is None and manifest["parts"][part]["sources_sha256"] != wanted["parts"][part]["sources_sha256"]:
                recorded = (out / part / SOURCES).read_text().splitlines() if (out / part / SOURCES).is_file() else []
                difference = f"{part} sources: " + first_source_difference(recorded, lines[part])
        if difference is not None:
            raise DatasetError(f"{out}: shards of other settings or sources ({difference}); write them to a new "
                               "out= folder (or delete this one)")
        wanted = {**manifest, "build": manifest.get("build", asked)}  # (a record of before builds were recorded)
        build = wanted["build"]
        if build != asked and not all(record["complete"] for record in manifest["parts"].values()):
            log.warning("%s: resuming with the recorded num_workers=%s and chunk_bytes=%s (asked for %s and %s): "
                        "litdata's checkpoints are per worker", out, build["num_workers"], build["chunk_bytes"],
                        asked["num_workers"], asked["chunk_bytes"])
    elif out.exists() and any(out.iterdir()):
        raise DatasetError(f"{out}: not empty and holds no {MANIFEST}: effgrasp-shard writes only into a new or "
                           "empty folder (or one it wrote)")
    build = wanted["build"]
    for reader in readers.values():
        check_chunk_bytes(reader, build["chunk_bytes"])
    out.mkdir(parents=True, exist_ok=True)
    for part in readers:
        (out / part).mkdir(exist_ok=True)
        (out / part / SOURCES).write_text("\n".join(lines[part]) + "\n")
    write_manifest(manifest_path, wanted)
    for part, reader in readers.items():
        if wanted["parts"][part]["complete"]:
            log.info("%s: %d samples complete, kept", out / part, wanted["parts"][part]["samples"])
            continue
        inputs = list(range(len(reader.records)))
        previous = multiprocessing.get_start_method(allow_none=True)
        try:
            optimize(_SampleWriter(reader), inputs, str(out / part), chunk_bytes=build["chunk_bytes"],
                     num_workers=max(1, min(int(build["num_workers"]), len(inputs))), keep_data_ordered=True,
                     reorder_files=False, use_checkpoint=True, verbose=progress, start_method=start_method)
        finally:
            multiprocessing.set_start_method(previous, force=True)
        wanted["parts"][part]["complete"] = True
        write_manifest(manifest_path, wanted)
    return wanted


_UNITS = {"": 1, "b": 1, "kb": 10**3, "mb": 10**6, "gb": 10**9, "tb": 10**12}


def chunk_bytes_value(chunk_bytes: str | int) -> int:
    """Bytes of a ``chunk_bytes`` setting: an int, or a number with ``B`` / ``kB`` / ``MB`` / ``GB`` (powers of
    1000, as litdata counts them); `ConfigError` for anything else."""
    import re

    if isinstance(chunk_bytes, int):
        return chunk_bytes
    match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([kmgt]?b)?\s*", str(chunk_bytes).lower())
    if match is None:
        raise ConfigError(f"chunk_bytes={chunk_bytes!r}: expected a size such as 32MB or 500kB")
    return int(float(match.group(1)) * _UNITS[match.group(2) or ""])


def check_chunk_bytes(reader: GraspDataset, chunk_bytes: str | int) -> None:
    """`ConfigError` when a chunk cannot hold two samples of ``reader`` (its first, as stored): litdata resumes
    an interrupted build of one-sample chunks with one sample written twice (seen with litdata 0.2.76)."""
    sample = stored_sample(reader, reader.records[0], 0)
    size = sum(v.nbytes for v in sample.values() if isinstance(v, np.ndarray)) + 1024
    if chunk_bytes_value(chunk_bytes) < 2 * size:
        raise ConfigError(f"chunk_bytes={chunk_bytes}: holds fewer than two samples of {size / 1e3:.0f} kB "
                          f"({reader.records[0].rgb_path}); use at least {2 * size / 1e3:.0f} kB (the default 32MB "
                          "holds dozens)")


# ----------------------------------------------------------------------------------------------- reading


def _streaming_base() -> type:
    from litdata import StreamingDataset

    return StreamingDataset


class ShardDataset(_streaming_base()):  # type: ignore[misc]
    """One part of a shard folder, its items made as the file readers make theirs (see the module doc).

    Args:
        directory: the part's folder (``<shards>/root`` or ``<shards>/test_root``).
        indices: the reader indices of the part (``GraspDataModule.indices[...]``); their order is the unshuffled
            order.
        transform: the sample transform (output size, crop, augmentation settings and seed of the data config).
        representation, modality, depth_norm: as the readers'.
        augment: train items (`SampleTransform.augment_canvas` at epoch ``current_epoch - 1``: litdata counts
            epochs from 1) or eval items.
        shuffle: litdata's shuffle (chunks, then items within them), seeded by ``seed`` and the epoch.
        drop_last: litdata's (``None``: True under DDP, so every rank draws as many items; eval parts pass
            False, so every sample is scored exactly once).
    """

    def __init__(self, directory: str | Path, indices: Sequence[int], transform: SampleTransform,
                 representation: Representation, modality: str, depth_norm: str, augment: bool,
                 shuffle: bool = False, seed: int = 0, drop_last: bool | None = None) -> None:
        if modality not in MODALITY_CHANNELS:
            raise ValueError(f"modality must be one of {sorted(MODALITY_CHANNELS)}, got {modality!r}")
        # batch_decode=0: each item deserialised once, when served (litdata's "auto" decodes windows of a chunk
        # at a time; with a part's scattered indices and the shuffle it decoded ~6 stored items per item served)
        super().__init__(str(directory), shuffle=shuffle, seed=int(seed), drop_last=drop_last, batch_decode=0)
        from litdata.utilities.train_test_split import subset_dataset

        self.indices = [int(i) for i in indices]
        view = subset_dataset(self, self.indices)
        self.subsampled_files, self.region_of_interest = view.subsampled_files, view.region_of_interest
        self.reset()
        self.sample_transform = transform  # (litdata has its own .transform)
        self.representation = representation
        self.modality = modality
        self.depth_norm = depth_norm
        self.augment = bool(augment)
        # [litdata's epoch (from 1; 0: none given), 1 when that iteration resumes a loaded state]: written by
        # ShardLoader in the main process, read by each worker when it starts iterating (shared memory)
        self.schedule = torch.zeros(2, dtype=torch.int64).share_memory_()

    def set_epoch(self, current_epoch: int) -> None:
        """litdata's loader passes its own count here (main process); the epoch :class:`ShardLoader` scheduled
        wins, and is what the loader's ``state_dict`` records."""
        scheduled = int(self.schedule[0])
        if scheduled:
            self.current_epoch = scheduled
        else:
            super().set_epoch(current_epoch)

    def __iter__(self) -> ShardDataset:
        epoch, resume = (int(v) for v in self.schedule.tolist())
        if epoch:
            if not resume:
                self.reset_state_dict()  # a worker keeps the state it was started with: it applies once
            self.current_epoch = epoch  # (a resumed state's epoch replaces it)
        return super().__iter__()

    def __getitem__(self, index: Any) -> dict:
        stored = super().__getitem__(index)
        return self.item(stored, max(int(self.current_epoch) - 1, 0))

    def item(self, stored: Mapping[str, Any], epoch: int) -> dict:
        """The training (``augment``) or eval item of a stored sample at ``epoch``."""
        canvas = canvas_of(stored)
        polygons = np.asarray(stored["polygons"], np.float32).reshape(-1, 4, 2)
        index = int(stored["index"])
        if self.augment:
            warped = self.sample_transform.augment_canvas(canvas, polygons, index, int(epoch))
        else:
            warped = self.sample_transform.eval_from_canvas(canvas, polygons)
        meta = json.loads(stored["meta"])
        return grasp_item(warped, self.representation, self.modality, self.depth_norm, index, meta["path"],
                          meta["object_id"])


def _loader_base() -> type:
    from litdata import StreamingDataLoader

    return StreamingDataLoader


class ShardLoader(_loader_base()):  # type: ignore[misc]
    """litdata's ``StreamingDataLoader`` of a :class:`ShardDataset` whose iterations follow the model's epoch
    (see the module doc).

    Args:
        dataset: the part's `ShardDataset`.
        epoch: the epoch the model is in (from 0), asked when an iteration starts (`GraspDataModule`: the
            trainer's ``current_epoch``); ``None``, or a callable that returns None: the loader's count of its
            iterations (a resumed one continues the epoch its state was saved in).
        *args, **kwargs: ``StreamingDataLoader``'s (``batch_size``, ``num_workers``, ``persistent_workers``, ...).
    """

    def __init__(self, dataset: ShardDataset, *args: Any, epoch: Callable[[], int | None] | None = None,
                 **kwargs: Any) -> None:
        super().__init__(dataset, *args, **kwargs)
        self.epoch_of = epoch
        self._resume_pending = False

    def load_state_dict(self, obj: dict[str, Any]) -> None:
        super().load_state_dict(obj)
        self._resume_pending = bool(self.restore)
        self._iterator = None  # persistent workers already running hold no resume state: start new ones

    def __iter__(self) -> Iterator[Any]:
        resuming = bool(self.restore and self._resume_pending)
        self._resume_pending = False
        self.restore = resuming  # litdata keeps it after a resumed epoch stopped early: it would resume again
        asked = None if self.epoch_of is None else self.epoch_of()
        epoch = int(asked) if asked is not None else int(self.current_epoch) - int(resuming)
        self.dataset.schedule.copy_(torch.tensor([epoch + 1, int(resuming)]))
        yield from super().__iter__()
