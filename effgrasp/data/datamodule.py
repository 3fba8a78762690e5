"""``GraspDataModule``: splits (image-wise / object-wise k-fold, or all), loaders and collation.

Splits (all deterministic given ``seed``):

- ``"image"``: the samples are shuffled by ``seed`` and dealt into ``n_folds`` folds; test = fold
  ``fold``; of the rest, ``val_fraction`` (rounded, at least 1 when ``val_fraction > 0``) is val, the
  remainder train.
- ``"object"``: the same over object groups (``dataset.groups``): every image of an object lands in one
  part.  Val takes whole groups until it holds at least ``val_fraction`` of the remaining images.
- ``"all"``: every sample is in ``indices["all"]`` (evaluation on a dataset a model never saw); the other
  parts are empty.
- ``test_root`` given (e.g. synthetic scenes of unseen objects): the test part is every sample of a second
  reader over ``test_root``; no fold of ``root`` is held out, ``root`` is split into train and val only.
  ``indices["test"]`` then indexes that second reader (``loader("test").dataset``).

- ``shards`` given (a folder written by ``effgrasp-shard``, :mod:`effgrasp.data.shards`): no source file is
  listed or read; the parts are the same :func:`split_indices` over the object ids the shards store, and the
  loaders stream them (``litdata``: its shuffle, its DDP / worker sharding, its resumable loader state), each
  item made as the readers make it.

Three datasets are built from the one ``dataset`` factory: a training one with ``augment=augment`` and
two eval ones (``augment=False``), sharing the files and one decoded-array cache (one memory budget per process,
`effgrasp.data.cache`).  Loaders draw keys ``(epoch, index)``
from :class:`EpochSampler` so that augmentation is reproducible in any worker: Lightning calls
``set_epoch`` on the sampler every epoch.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from effgrasp.data.mixing import MixedDataset, MixedEpochSampler, synthetic_count
from effgrasp.data.sample import MODALITY_CHANNELS, SPLIT_KINDS
from effgrasp.data.samplers import DistributedEpochSampler, EpochSampler
from effgrasp.errors import ConfigError

PARTS = ("train", "val", "test", "all")


def collate_grasps(items: Sequence[dict]) -> dict:
    """Batch training items: stack ``image`` ``(B, C, S, S)`` and the maps ``(B, 1, S, S)``; ``polygons``
    stays a list of ``B`` tensors ``(N_i, 4, 2)``; ``index`` becomes a ``(B,)`` int64 tensor.  Where the items
    carry them (the readers' and the shards' do): ``path`` and ``object_id`` lists of ``B`` strings and
    ``matrix`` ``(B, 3, 3)`` float64, each item's source → output pixel map."""
    batch = {key: torch.stack([item[key] for item in items]) for key in ("image", "q", "cos", "sin", "width")}
    batch["polygons"] = [item["polygons"] for item in items]
    batch["index"] = torch.tensor([int(item["index"]) for item in items], dtype=torch.int64)
    if all("matrix" in item for item in items):
        batch["path"] = [str(item["path"]) for item in items]
        batch["object_id"] = [str(item["object_id"]) for item in items]
        batch["matrix"] = torch.stack([torch.as_tensor(item["matrix"], dtype=torch.float64) for item in items])
    return batch


def _deal(units: list, n_folds: int, fold: int) -> tuple[list, list]:
    test = [u for k, u in enumerate(units) if k % n_folds == fold]
    rest = [u for k, u in enumerate(units) if k % n_folds != fold]
    return test, rest


def split_indices(
    groups: Sequence[str],
    split: str = "image",
    n_folds: int = 5,
    fold: int = 0,
    val_fraction: float = 0.1,
    seed: int = 0,
    hold_out_test: bool = True,
) -> dict[str, list[int]]:
    """Disjoint ``train`` / ``val`` / ``test`` (and ``all``) index lists (see the module docstring).

    Args:
        groups: object id of every sample (used by ``split="object"``).
        hold_out_test: hold fold ``fold`` out as test; ``False`` leaves test empty (separate test data).
    """
    if split not in SPLIT_KINDS:
        raise ValueError(f"split must be one of {SPLIT_KINDS}, got {split!r}")
    n = len(groups)
    parts: dict[str, list[int]] = {"train": [], "val": [], "test": [], "all": list(range(n))}
    if split == "all":
        return parts
    if not 0 <= fold < n_folds:
        raise ValueError(f"fold must be in [0, {n_folds}), got {fold}")
    rng = np.random.default_rng(seed)
    if split == "image":
        units = [[i] for i in rng.permutation(n).tolist()]
    else:
        names = sorted(set(groups))
        members: dict[str, list[int]] = {name: [] for name in names}
        for index, name in enumerate(groups):
            members[name].append(index)
        units = [members[names[k]] for k in rng.permutation(len(names)).tolist()]
    test_units, rest_units = _deal(units, n_folds, fold) if hold_out_test else ([], units)
    rest_size = sum(len(u) for u in rest_units)
    wanted = math.ceil(val_fraction * rest_size - 1e-9) if val_fraction > 0 else 0
    val_units: list[list[int]] = []
    while rest_units and sum(len(u) for u in val_units) < wanted and len(rest_units) > 1:
        val_units.append(rest_units.pop())
    parts["test"] = sorted(i for u in test_units for i in u)
    parts["val"] = sorted(i for u in val_units for i in u)
    parts["train"] = sorted(i for u in rest_units for i in u)
    return parts


class GraspDataModule(L.LightningDataModule):
    """Lightning DataModule over one dataset reader.

    Args:
        dataset: factory of the reader (``functools.partial`` / Hydra ``_partial_`` of ``CornellDataset``
            or ``JacquardDataset`` holding the reader-specific args); called with the shared args.
        root: dataset folder.
        modality, output_size, representation, cache, cache_dir, seed: passed to the reader.
        split: ``"image"``, ``"object"`` or ``"all"``; ``n_folds``, ``fold``, ``val_fraction``: see
            :func:`split_indices`.
        batch_size, num_workers: of every loader.
        augment: augmentation of the train part (val / test / all never augment).
        photometric: with ``augment``, also rgb colour jitter and depth noise / holes in the train part.
            ``cache="memory"`` with ``num_workers > 0``: every worker decodes and keeps its own copy (the
            workers are persistent, so it lasts across epochs); ``"disk"`` shares one cache across workers
            and runs.  The module's readers (train, eval, test, mix) share one cache, so one budget, per process.
        test_root: optional folder of separate test data (same format); see the module docstring.
        depth_norm: the depth channel's normalisation, ``"mean"`` (GG-CNN's), ``"table"`` (view-robust)
            or ``"table_bg"`` (``table`` with what does not rest on the table read as background),
            :mod:`effgrasp.data.depth_norm`; checkpoints record it.
        mix_root, mix_fraction, mix_depth: synthetic scenes (a folder of ``effgrasp-synth`` output, read with
            their ``mix_depth`` depth file) mixed into the train loader as ``mix_fraction`` of each epoch
            (:mod:`effgrasp.data.mixing`); ``None``: no mixing.  Val and test never mix.
        shards: a folder of ``effgrasp-shard`` (see the module doc) to read instead of ``root`` / ``test_root``
            (which then only name what was sharded); ``None``: the file readers.
        pin_memory: pin the batches for the GPU: ``None`` → when the trainer runs on CUDA.
        cache_max_gb: the memory cache's budget per loader process, for all its readers together
            (`effgrasp.data.cache.memory_budget`; None: half the memory available at start, split between the
            train loader's processes); beyond it samples are computed every time, with one logged line.
    """

    def __init__(
        self,
        dataset: Callable[..., Dataset],
        root: str | Path,
        modality: str = "rgbd",
        output_size: int = 300,
        representation: Callable | None = None,
        split: str = "image",
        n_folds: int = 5,
        fold: int = 0,
        val_fraction: float = 0.1,
        seed: int = 0,
        batch_size: int = 8,
        num_workers: int = 0,
        augment: bool = True,
        cache: str | None = "memory",
        cache_dir: str | Path | None = None,
        test_root: str | Path | None = None,
        photometric: bool = True,
        depth_norm: str = "mean",
        mix_root: str | Path | None = None,
        mix_fraction: float = 0.5,
        mix_depth: str = "stereo",
        shards: str | Path | None = None,
        pin_memory: bool | None = None,
        cache_max_gb: float | None = None,
    ) -> None:
        super().__init__()
        if split not in SPLIT_KINDS:
            raise ValueError(f"split must be one of {SPLIT_KINDS}, got {split!r}")
        self.dataset_factory = dataset
        self.root = root
        self.modality = modality
        self.output_size = output_size
        self.representation = representation
        self.split = split
        self.n_folds = n_folds
        self.fold = fold
        self.val_fraction = val_fraction
        self.seed = seed
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.augment = augment
        self.photometric = photometric
        self.depth_norm = depth_norm
        self.mix_root = mix_root
        self.mix_fraction = float(mix_fraction)
        self.mix_depth = mix_depth
        self._mix_dataset: Dataset | None = None
        if mix_root is not None:
            synthetic_count(1, self.mix_fraction)  # checks the fraction before any data is read
        self.cache = cache
        self.cache_dir = cache_dir
        self.test_root = test_root
        self._test_dataset: Dataset | None = None
        self._datasets: dict[bool, Dataset] = {}
        self._indices: dict[str, list[int]] | None = None
        self.cache_max_gb = cache_max_gb
        self._array_cache = None  # the readers' one cache (_share_cache)
        self.shards = None if shards in (None, "", "null") else str(shards)
        self.pin_memory = pin_memory
        self._shard_set = None
        if self.shards is not None and mix_root is not None:
            raise ConfigError("data.mix_root with data.shards: mixing synthetic scenes into streamed shards is not "
                              "supported; pass data.mix_root=null (or train from the files)")

    def _share_cache(self, reader: Dataset) -> Dataset:
        """Give ``reader`` the module's one decoded-array cache: one ``cache_max_gb`` budget per process for the
        train, eval, test and mix readers together (`effgrasp.data.cache`)."""
        if self._array_cache is None:
            from effgrasp.data.cache import ArrayCache, memory_budget

            budget = memory_budget(self.cache_max_gb, self.num_workers) if self.cache == "memory" else None
            self._array_cache = ArrayCache(self.cache, self.cache_dir, max_bytes=budget)
        if hasattr(reader, "use_cache"):
            reader.use_cache(self._array_cache)
        return reader

    def _dataset(self, augment: bool) -> Dataset:
        if augment not in self._datasets:
            self._datasets[augment] = self._share_cache(self.dataset_factory(
                root=self.root,
                modality=self.modality,
                output_size=self.output_size,
                representation=self.representation,
                augment=augment,
                cache=self.cache,
                cache_dir=self.cache_dir,
                seed=self.seed,
                photometric=self.photometric and augment,
                depth_norm=self.depth_norm,
            ))
        return self._datasets[augment]

    @property
    def eval_dataset(self) -> Dataset:
        """The reader with ``augment=False`` (val, test, all)."""
        return self._dataset(False)

    @property
    def test_dataset(self) -> Dataset:
        """The reader of the test part: over ``test_root`` when given, else :attr:`eval_dataset`."""
        if self.test_root is None or self.split == "all":
            return self.eval_dataset
        if self._test_dataset is None:
            self._test_dataset = self._share_cache(self.dataset_factory(
                root=self.test_root,
                modality=self.modality,
                output_size=self.output_size,
                representation=self.representation,
                augment=False,
                cache=self.cache,
                cache_dir=self.cache_dir,
                seed=self.seed,
                photometric=False,
                depth_norm=self.depth_norm,
            ))
        return self._test_dataset

    @property
    def mix_dataset(self) -> Dataset:
        """The synthetic reader over ``mix_root`` (augmented like the train part), built on first use."""
        if self._mix_dataset is None:
            from effgrasp.data.jacquard import JacquardDataset

            self._mix_dataset = self._share_cache(JacquardDataset(
                root=self.mix_root, output_size=self.output_size, modality=self.modality,
                representation=self.representation, augment=True, cache=self.cache, cache_dir=self.cache_dir,
                seed=self.seed, depth=self.mix_depth, photometric=self.photometric, depth_norm=self.depth_norm))
        return self._mix_dataset

    @property
    def train_dataset(self) -> Dataset:
        """The reader with ``augment=self.augment`` (train)."""
        return self._dataset(self.augment)

    def setup(self, stage: str | None = None) -> None:
        self.indices  # noqa: B018 — builds the eval dataset and the split

    @property
    def indices(self) -> dict[str, list[int]]:
        """``{"train", "val", "test", "all"} → sorted dataset indices``."""
        if self._indices is None:
            separate_test = self.test_root is not None and self.split != "all"
            groups = self.shard_set.groups("root") if self.shards is not None else self.eval_dataset.groups
            self._indices = split_indices(
                groups,
                self.split,
                self.n_folds,
                self.fold,
                self.val_fraction,
                self.seed,
                hold_out_test=not separate_test,
            )
            if separate_test:
                count = self.shard_set.size("test_root") if self.shards is not None else len(self.test_dataset)
                self._indices["test"] = list(range(count))
        return self._indices

    def split_sizes(self) -> dict[str, int]:
        return {part: len(indices) for part, indices in self.indices.items()}

    @property
    def in_channels(self) -> int:
        return MODALITY_CHANNELS[self.modality]

    @property
    def shard_set(self):
        """The record of ``shards`` (`effgrasp.data.shard_record.ShardSet`), checked against this data config's
        sample settings (one-line `ConfigError` when they differ) and its ``test_root``."""
        if self._shard_set is None:
            from effgrasp.data.shard_record import ShardSet, factory_settings

            shard_set = ShardSet(self.shards)
            shard_set.check_reads_as(factory_settings(self.dataset_factory, self.output_size))
            if self.test_root is not None and self.split != "all" and not shard_set.has("test_root"):
                raise ConfigError(f"data.shards={self.shards}: no test_root part, but data.test_root is set: pass "
                                  "data.test_root=null (the test part is then a fold of root) or re-shard with it")
            self._shard_set = shard_set
        return self._shard_set

    def _shard_loader(self, part: str, training: bool) -> DataLoader:
        """The streaming loader of ``part`` (see the module doc); an empty part gets an empty loader."""
        from effgrasp.data.shards import ShardDataset, ShardLoader
        from effgrasp.data.transforms import SampleTransform

        indices = self.indices[part]
        if not indices:
            return DataLoader([], batch_size=self.batch_size, collate_fn=collate_grasps)
        folder = "test_root" if part == "test" and self.test_root is not None and self.split != "all" else "root"
        augment = training and self.augment
        settings = self.shard_set.settings
        transform = SampleTransform(self.output_size, settings["crop_size"], settings["crop"], augment, self.seed,
                                    photometric=self.photometric and augment, resolution=settings["resolution"])
        dataset = ShardDataset(Path(self.shards) / folder, indices, transform, self._representation(),
                               self.modality, self.depth_norm, augment, shuffle=training, seed=self.seed,
                               drop_last=None if training else False)
        return ShardLoader(dataset, batch_size=self.batch_size, num_workers=self.num_workers,
                           collate_fn=collate_grasps, pin_memory=self._pin_memory(),
                           persistent_workers=self.num_workers > 0, epoch=self._trainer_epoch)

    def _trainer_epoch(self) -> int | None:
        """The epoch the trainer is in (the file readers' sampler gets it from Lightning); None without one."""
        trainer = getattr(self, "trainer", None)
        return None if trainer is None else int(trainer.current_epoch)

    def _representation(self):
        if self.representation is None:
            from effgrasp.representation import GaussianEncoder

            self.representation = GaussianEncoder()
        return self.representation

    def _pin_memory(self) -> bool:
        if self.pin_memory is not None:
            return bool(self.pin_memory)
        trainer = getattr(self, "trainer", None)
        try:
            return trainer is not None and trainer.strategy.root_device.type == "cuda"
        except (AttributeError, RuntimeError):
            return False

    def loader(self, part: str) -> DataLoader:
        """Loader of ``part``: ``"train"`` shuffled and augmented; the others in index order, never
        augmented. Under a multi-process trainer (DDP) each process gets its share of the keys
        (`DistributedEpochSampler`)."""
        if part not in PARTS:
            raise ValueError(f"part must be one of {PARTS}, got {part!r}")
        training = part == "train"
        if self.shards is not None:
            return self._shard_loader(part, training)
        if training:
            dataset = self.train_dataset
        elif part == "test":
            dataset = self.test_dataset
        else:
            dataset = self.eval_dataset
        trainer = getattr(self, "trainer", None)
        world_size = int(getattr(trainer, "world_size", 1) or 1) if trainer is not None else 1
        if training and self.mix_root is not None:
            if world_size > 1:
                raise ValueError("data.mix_root: mixing synthetic scenes is not supported with several processes")
            offset, mix = len(dataset), self.mix_dataset
            dataset = MixedDataset(dataset, mix, offset)
            sampler: Sampler = MixedEpochSampler(self.indices[part], offset, len(mix),
                                                 synthetic_count(len(self.indices[part]), self.mix_fraction),
                                                 seed=self.seed)
        elif world_size > 1:
            sampler = DistributedEpochSampler(self.indices[part], num_replicas=world_size,
                                                       rank=int(trainer.global_rank), shuffle=training,
                                                       seed=self.seed, pad=training)
        else:
            sampler = EpochSampler(self.indices[part], shuffle=training, seed=self.seed)
        return DataLoader(
            dataset,
            batch_size=self.batch_size,
            sampler=sampler,
            num_workers=self.num_workers,
            collate_fn=collate_grasps,
            drop_last=False,
            persistent_workers=self.num_workers > 0,
            pin_memory=self._pin_memory(),
        )

    def train_dataloader(self) -> DataLoader:
        return self.loader("train")

    def val_dataloader(self) -> DataLoader:
        return self.loader("val")

    def test_dataloader(self) -> DataLoader:
        return self.loader("all" if self.split == "all" else "test")
