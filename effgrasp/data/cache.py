"""Caching of decoded sample arrays, in memory or as ``.npz`` files on disk.

A cache entry is keyed by the source files it was decoded from: absolute path, modification time (ns) and
size of each, so an edited or replaced file is decoded again; and by a ``tag`` naming what was computed from
them (empty: the decoded arrays; the train readers keep the deterministic first step of their augmentation
instead, `effgrasp.data.transforms.SampleTransform.canvas`, tagged with its settings).

- ``"memory"``: a dict in the dataset object, holding only arrays at the output scale (the train canvas, the
  eval crop: ``get(..., source=True)``, the decoded source arrays, is never kept in memory) and at most
  ``max_bytes`` of them: once full, further entries are computed every time, with one logged line (the first
  entry also logs when ``expected_entries`` of its size would not fit).  One cache, so one budget, per process:
  `effgrasp.data.datamodule.GraspDataModule` gives its train, eval, test and mix readers the same cache
  (`effgrasp.data.base.GraspDataset.use_cache`; the keys name the files and what was computed from them, so
  readers never collide).  With ``num_workers > 0`` every DataLoader worker holds its own copy (workers are
  forked processes), so each worker decodes a file once; the cache lives as long as the workers
  (``persistent_workers=True`` keeps it across epochs).  For datasets that do not fit, the shards of
  ``effgrasp-shard`` (``data.shards``) replace the cache.
- ``"disk"``: one ``.npz`` per sample under ``cache_dir``; shared by all workers and all runs.  Files are
  written to a temporary name and renamed, so concurrent workers never read half a file.
- ``None``: decode every time.
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from effgrasp.data import DatasetError

log = logging.getLogger("effgrasp.data")

Arrays = dict[str, np.ndarray | None]
CACHE_MODES = ("memory", "disk", None)
MEMORY_SHARE = 0.5  # of the memory available at start, split between one loader's processes (memory_budget)


def available_memory() -> int:
    """Bytes of memory available to new allocations (``MemAvailable`` of /proc/meminfo; physical memory where
    that file does not exist)."""
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))


def memory_budget(max_gb: float | None, num_workers: int = 0) -> int:
    """The byte budget of one process's memory cache (shared by all its readers): ``max_gb`` GB when given, else
    :data:`MEMORY_SHARE` of the available memory split between the ``max(1, num_workers)`` processes of the
    train loader, each of which holds a copy (the main process with ``num_workers=0``)."""
    if max_gb is not None:
        return int(float(max_gb) * 1e9)
    return int(MEMORY_SHARE * available_memory() / max(1, int(num_workers)))


def arrays_bytes(arrays: Arrays) -> int:
    """Bytes held by the arrays of an entry."""
    return sum(int(a.nbytes) for a in arrays.values() if isinstance(a, np.ndarray))


def file_key(paths: Sequence[Path]) -> str:
    """Key string for a set of source files: ``path|mtime_ns|size`` of each, joined by newlines."""
    parts = []
    for path in paths:
        stat = os.stat(path)
        parts.append(f"{os.path.abspath(path)}|{stat.st_mtime_ns}|{stat.st_size}")
    return "\n".join(parts)


class ArrayCache:
    """Decoded-array cache; ``get(paths, load)`` returns ``load()``'s dict, decoding at most once per key.

    Args:
        mode: ``"memory"``, ``"disk"`` or ``None`` (no caching).
        cache_dir: folder of the ``.npz`` files; required for ``"disk"`` (created when missing).
        max_bytes: the memory mode's budget, for all the readers that share the cache (None: unbounded); see
            the module doc.

    ``expected_entries``: how many entries a full pass would make, for the early warning: the sum of the sample
    counts given to :meth:`expect`, one per source folder.
    """

    def __init__(self, mode: str | None = "memory", cache_dir: str | Path | None = None,
                 max_bytes: int | None = None) -> None:
        if mode not in CACHE_MODES:
            raise ValueError(f"cache must be one of {CACHE_MODES}, got {mode!r}")
        if mode == "disk" and cache_dir is None:
            raise ValueError("cache='disk' needs a cache_dir")
        self.mode = mode
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.memory: dict[str, Arrays] = {}
        self.hits = 0
        self.misses = 0
        self.max_bytes = None if max_bytes is None else int(max_bytes)
        self.expected: dict[str, int] = {}  # source folder -> samples
        self.bytes = 0  # held by the memory mode
        self.full = False

    def expect(self, source: str | Path, count: int) -> None:
        """Record that the readers of folder ``source`` make ``count`` entries in a full pass (the train and eval
        readers of one folder count once: each sample is either a train canvas or an eval crop)."""
        self.expected[os.path.abspath(source)] = int(count)

    @property
    def expected_entries(self) -> int:
        return sum(self.expected.values())

    def get(self, paths: Sequence[Path], load: Callable[[], Arrays], tag: str = "", source: bool = False) -> Arrays:
        """Arrays computed from ``paths`` by ``load`` (a dict of arrays or ``None``), cached by
        :func:`file_key` and ``tag`` (what ``load`` computes, for entries other than the decoded files).
        ``source``: the decoded source arrays, which the memory mode never keeps (the disk mode does)."""
        if source and self.mode == "memory":
            return load()  # not an entry of this mode (neither a hit nor a miss)
        if self.mode is None:
            self.misses += 1
            return load()
        key = file_key(paths) + (f"\n{tag}" if tag else "")
        if self.mode == "memory":
            if key in self.memory:
                self.hits += 1
                return self.memory[key]
            self.misses += 1
            arrays = load()
            self._keep(key, arrays)
            return arrays
        return self._get_disk(key, load)

    def _keep(self, key: str, arrays: Arrays) -> None:
        """Store a memory entry while the budget allows (see the module doc)."""
        size = arrays_bytes(arrays)
        if self.max_bytes is not None:
            if not self.memory and self.expected_entries and size * self.expected_entries > self.max_bytes:
                log.warning("memory cache: %d samples of %.2f MB need %.1f GB, over its budget of %.1f GB "
                            "(data.cache_max_gb): the first %d are kept, the rest computed every time; for a "
                            "dataset this size write shards once (effgrasp-shard) and train with data.shards",
                            self.expected_entries, size / 1e6, size * self.expected_entries / 1e9,
                            self.max_bytes / 1e9, self.max_bytes // max(size, 1))
            if self.bytes + size > self.max_bytes:
                if not self.full:
                    log.warning("memory cache full at %d samples (%.1f GB, data.cache_max_gb): further samples are "
                                "computed every time", len(self.memory), self.bytes / 1e9)
                    self.full = True
                return
        self.memory[key] = arrays
        self.bytes += size

    def _get_disk(self, key: str, load: Callable[[], Arrays]) -> Arrays:
        assert self.cache_dir is not None
        target = self.cache_dir / (hashlib.sha1(key.encode()).hexdigest() + ".npz")
        if target.exists():
            try:
                with np.load(target, allow_pickle=False) as stored:
                    names = [str(n) for n in stored["__names__"]]
                    arrays: Arrays = {n: (stored[n] if n in stored.files else None) for n in names}
                self.hits += 1
                return arrays
            except (OSError, ValueError, KeyError) as error:
                raise DatasetError(f"{target}: damaged cache file ({error}); delete it") from error
        self.misses += 1
        arrays = load()
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        present = {n: a for n, a in arrays.items() if a is not None}
        temporary = target.with_name(f"{target.stem}.{os.getpid()}.tmp.npz")
        np.savez(temporary, __names__=np.array(list(arrays), dtype=str), **present)
        os.replace(temporary, target)
        return arrays
