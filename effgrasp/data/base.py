"""Shared machinery of the dataset readers: sample index, caching, transform, targets, statistics."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from effgrasp.data import DatasetError
from effgrasp.data.cache import ArrayCache
from effgrasp.data.depth_norm import check_depth_norm
from effgrasp.data.sample import MODALITY_CHANNELS, RawSample, network_input
from effgrasp.data.transforms import SampleTransform, WarpedSample

logger = logging.getLogger("effgrasp.data")

Representation = Callable[[torch.Tensor, tuple[int, int]], dict[str, torch.Tensor]]


@dataclass
class SampleRecord:
    """What construction learns about one sample without decoding images (labels are parsed here)."""

    rgb_path: Path
    depth_path: Path | None
    mask_path: Path | None
    polygons: np.ndarray
    negatives: np.ndarray
    object_id: str
    extra: dict = field(default_factory=dict)


class GraspDataset(Dataset):
    """Base class of the readers (``CornellDataset``, ``JacquardDataset``); not used directly.

    Subclasses implement ``_discover() -> list[SampleRecord]`` (filling ``self.stats``), ``_decode(record)
    -> dict(rgb, depth, mask)`` and set ``name`` and ``crop_size``.

    Args:
        root: dataset folder, laid out exactly as the dataset is distributed.
        output_size: side ``S`` of the square output, pixels.
        modality: ``"d"``, ``"rgb"`` or ``"rgbd"`` (channels ``[d, r, g, b]``).
        representation: callable ``(polygons (N, 4, 2) tensor, (S, S)) -> dict(q, cos, sin, width)`` of
            ``(S, S)`` tensors; ``None`` → ``effgrasp.representation.GaussianEncoder()``.
        augment: random zoom / rotation / flip / translation (:mod:`effgrasp.data.transforms`, albumentations).
        cache: ``"memory"``, ``"disk"`` or ``None`` (:mod:`effgrasp.data.cache`).  With ``augment`` the cache
            keeps each sample's train canvas (`SampleTransform.canvas`), else its eval crop (:meth:`eval_sample`),
            both at the output scale; the decoded source arrays (:meth:`read`) only in the disk mode.
        cache_dir: folder of the disk cache.
        cache_max_bytes: the memory cache's budget (None: unbounded; `effgrasp.data.cache.memory_budget`).
            Readers that share one process's budget share one cache instead (:meth:`use_cache`).
        seed: seed of the augmentation (item ``i`` at epoch ``e`` draws from ``SeedSequence([seed, e, i])``).
        photometric: with ``augment``, also rgb colour jitter and depth noise / holes (never without it).
        depth_norm: the depth channel's normalisation, ``"mean"``, ``"table"`` or ``"table_bg"``
            (:mod:`effgrasp.data.depth_norm`).

    Indexing: ``ds[i]`` (uses ``ds.epoch``, default 0) or ``ds[(epoch, i)]`` returns the training item
    ``{"image": (C, S, S), "q", "cos", "sin", "width": (1, S, S) float32, "polygons": (N, 4, 2) float32
    in output pixels, "index": i, "path": the source RGB file (str), "object_id": str, "matrix": (3, 3) float64
    source → output pixels}``; ``ds.read(i)`` the :class:`RawSample`.
    """

    name = "dataset"
    layout = ""

    def __init__(
        self,
        root: str | Path,
        output_size: int = 300,
        modality: str = "rgbd",
        representation: Representation | None = None,
        augment: bool = False,
        cache: str | None = "memory",
        cache_dir: str | Path | None = None,
        seed: int = 0,
        crop: str = "center",
        crop_size: int | None = None,
        photometric: bool = True,
        depth_norm: str = "mean",
        cache_max_bytes: int | None = None,
    ) -> None:
        if modality not in MODALITY_CHANNELS:
            raise ValueError(f"modality must be one of {sorted(MODALITY_CHANNELS)}, got {modality!r}")
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: dataset root does not exist (expected {self.layout})")
        self.output_size = int(output_size)
        self.modality = modality
        self.depth_norm = check_depth_norm(depth_norm)
        if representation is None:
            from effgrasp.representation import GaussianEncoder

            representation = GaussianEncoder()
        self.representation = representation
        self.augment = augment
        self.seed = int(seed)
        self.epoch = 0
        self.cache = ArrayCache(cache, cache_dir, max_bytes=cache_max_bytes)
        self.transform = SampleTransform(output_size, crop_size, crop, augment, seed, photometric=photometric)
        self.stats: dict[str, int] = {}
        records = self._discover()
        if not records:
            raise DatasetError(f"{self.root}: no labelled samples found (expected {self.layout})")
        self.records = records
        self.cache.expect(self.root, len(records))
        logger.info("%s", self.summary())

    # --- subclass hooks -------------------------------------------------------------------------------
    def _discover(self) -> list[SampleRecord]:
        raise NotImplementedError

    def _decode(self, record: SampleRecord) -> dict[str, np.ndarray | None]:
        raise NotImplementedError

    def summary(self) -> str:
        """One line with the counts of ``self.stats`` (logged at construction)."""
        counts = ", ".join(f"{key.replace('_', ' ')}: {value}" for key, value in self.stats.items())
        return f"{self.name} at {self.root}: {counts}"

    # --- public API -----------------------------------------------------------------------------------
    def use_cache(self, cache: ArrayCache) -> None:
        """Keep this reader's arrays in ``cache``, shared with other readers, so that one process holds one
        memory budget (`GraspDataModule` gives its train, eval, test and mix readers one cache); this
        reader's samples count in the cache's expected entries (`ArrayCache.expect`)."""
        cache.expect(self.root, len(self.records))
        self.cache = cache

    @property
    def needs_depth(self) -> bool:
        return "d" in self.modality

    @property
    def needs_rgb(self) -> bool:
        return "rgb" in self.modality

    @property
    def in_channels(self) -> int:
        """Channels of ``image``: 1 (d), 3 (rgb) or 4 (rgbd)."""
        return MODALITY_CHANNELS[self.modality]

    @property
    def groups(self) -> list[str]:
        """Object id of every index (all images of one object share it)."""
        return [record.object_id for record in self.records]

    def __len__(self) -> int:
        return len(self.records)

    def _source_files(self, record: SampleRecord) -> list[Path]:
        paths = [record.rgb_path]
        if self.needs_depth and record.depth_path is not None:
            paths.append(record.depth_path)
        if record.mask_path is not None:
            paths.append(record.mask_path)
        return paths

    def read(self, index: int) -> RawSample:
        """The decoded sample ``index`` before any transform (arrays from the cache when present).

        The RGB image (and the mask, where the dataset has one) is always decoded; depth only when the
        modality uses it (``depth`` is None otherwise).  Source-resolution arrays: kept by the disk cache only.
        """
        record = self.records[index]
        arrays = self.cache.get(self._source_files(record), lambda: self._decode(record), source=True)
        self._check_shapes(arrays, record)
        return RawSample(
            rgb=arrays.get("rgb"),
            depth=arrays.get("depth"),
            mask=arrays.get("mask"),
            polygons=record.polygons,
            negatives=record.negatives,
            object_id=record.object_id,
            path=record.rgb_path,
        )

    @staticmethod
    def _check_shapes(arrays: dict[str, np.ndarray | None], record: SampleRecord) -> None:
        shapes = {k: a.shape[:2] for k, a in arrays.items() if a is not None}
        if len(set(shapes.values())) > 1:
            raise DatasetError(f"{record.depth_path or record.rgb_path}: image sizes differ {shapes}")

    def canvas(self, index: int) -> dict[str, np.ndarray | None]:
        """The train transform's deterministic first step of sample ``index``, cached in its place.

        The cache keeps this canvas (at the output scale, not the source's) instead of the decoded arrays; it
        holds rgb and depth, not the mask, which no item uses (the random draws do not depend on it:
        ``tests/test_shards.py`` compares with the shards, which keep it).
        """
        record = self.records[index]

        def load() -> dict[str, np.ndarray | None]:
            arrays = self._decode(record)
            self._check_shapes(arrays, record)
            return self.transform.canvas(arrays.get("rgb"), arrays.get("depth"), None, record.polygons)

        return self.cache.get(self._source_files(record), load, tag=self.transform.canvas_tag(record.polygons))

    def eval_sample(self, index: int) -> WarpedSample:
        """The eval crop / resize of sample ``index`` (`SampleTransform.__call__` without augmentation), cached at
        the output scale in place of the decoded arrays: ``rgb`` / ``depth`` ``(S, S)``, the polygons kept inside,
        the source → output matrix."""
        record = self.records[index]

        def load() -> dict[str, np.ndarray | None]:
            raw = self.read(index)
            warped = self.transform(raw.rgb, raw.depth, None, raw.polygons, index)
            return {"rgb": warped.rgb, "depth": warped.depth, "polygons": warped.polygons, "matrix": warped.matrix}

        tag = "eval " + self.transform.canvas_tag(record.polygons)
        arrays = self.cache.get(self._source_files(record), load, tag=tag)
        return WarpedSample(arrays["rgb"], arrays["depth"], None, arrays["polygons"], arrays["matrix"])

    def __getitem__(self, key: int | tuple[int, int]) -> dict:
        epoch, index = key if isinstance(key, tuple) else (self.epoch, key)
        index = int(index)
        if self.augment:
            polygons = self.records[index].polygons
            warped = self.transform.augment_canvas(self.canvas(index), polygons, index, int(epoch))
        else:
            warped = self.eval_sample(index)
        record = self.records[index]
        return grasp_item(warped, self.representation, self.modality, self.depth_norm, index,
                          str(record.rgb_path), record.object_id)


def grasp_item(warped: WarpedSample, representation: Representation, modality: str, depth_norm: str, index: int,
               path: str, object_id: str) -> dict:
    """The training / eval item of a transformed sample (the readers' and the shards' ``__getitem__``).

    Args:
        warped: the sample after its transform, ``S × S`` output pixels.
        representation: ``(polygons (N, 4, 2), (S, S)) -> dict(q, cos, sin, width)``.
        modality, depth_norm: the network input's channels and depth normalisation.
        index: the sample's index in its dataset; path, object_id: its source RGB file and object.
    Returns:
        ``{"image": (C, S, S), "q", "cos", "sin", "width": (1, S, S) float32, "polygons": (N, 4, 2) float32
        output px, "index", "path", "object_id", "matrix": (3, 3) float64 source → output px}``.
    """
    size = next(a for a in (warped.rgb, warped.depth) if a is not None).shape[0]
    polygons = torch.from_numpy(warped.polygons)
    maps = representation(polygons, (size, size))
    item = {"image": torch.from_numpy(network_input(warped.rgb, warped.depth, modality, depth_norm))}
    for name in ("q", "cos", "sin", "width"):
        item[name] = torch.as_tensor(maps[name], dtype=torch.float32).reshape(1, size, size)
    item["polygons"] = polygons
    item["index"] = int(index)
    item["path"] = path
    item["object_id"] = object_id
    item["matrix"] = torch.from_numpy(np.asarray(warped.matrix, np.float64))
    return item


def check_depth_shape(depth: np.ndarray, shape: tuple[int, ...], path: Path) -> None:
    """Raise :class:`DatasetError` when a depth map's ``(H, W)`` differs from its RGB image's."""
    if depth.shape[:2] != tuple(shape[:2]):
        raise DatasetError(
            f"{path}: depth has shape {depth.shape}, expected {tuple(shape[:2])} like its RGB image"
        )
