"""Caching of decoded sample arrays, in memory or as ``.npz`` files on disk.

A cache entry is keyed by the source files it was decoded from: absolute path, modification time (ns) and
size of each, so an edited or replaced file is decoded again; and by a ``tag`` naming what was computed from
them (empty: the decoded arrays; the train readers keep the deterministic first step of their augmentation
instead, `effgrasp.data.transforms.SampleTransform.canvas`, tagged with its settings).

- ``"memory"``: a dict in the dataset object.  With ``num_workers > 0`` every DataLoader worker holds its
  own copy (workers are forked processes), so each worker decodes a file once; the cache lives as long as
  the workers (use ``persistent_workers=True`` to keep it across epochs).
- ``"disk"``: one ``.npz`` per sample under ``cache_dir``; shared by all workers and all runs.  Files are
  written to a temporary name and renamed, so concurrent workers never read half a file.
- ``None``: decode every time.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from effgrasp.data import DatasetError

Arrays = dict[str, np.ndarray | None]
CACHE_MODES = ("memory", "disk", None)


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
    """

    def __init__(self, mode: str | None = "memory", cache_dir: str | Path | None = None) -> None:
        if mode not in CACHE_MODES:
            raise ValueError(f"cache must be one of {CACHE_MODES}, got {mode!r}")
        if mode == "disk" and cache_dir is None:
            raise ValueError("cache='disk' needs a cache_dir")
        self.mode = mode
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.memory: dict[str, Arrays] = {}
        self.hits = 0
        self.misses = 0

    def get(self, paths: Sequence[Path], load: Callable[[], Arrays], tag: str = "") -> Arrays:
        """Arrays computed from ``paths`` by ``load`` (a dict of arrays or ``None``), cached by
        :func:`file_key` and ``tag`` (what ``load`` computes, for entries other than the decoded files)."""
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
            self.memory[key] = arrays
            return arrays
        return self._get_disk(key, load)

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
