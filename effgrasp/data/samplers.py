"""Samplers of ``(epoch, index)`` keys: the loaders of :class:`effgrasp.data.datamodule.GraspDataModule` draw
them so that augmentation is reproducible in any worker (Lightning calls ``set_epoch`` every epoch)."""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import numpy as np
from torch.utils.data import DistributedSampler, Sampler


class EpochSampler(Sampler):
    """Yields ``(epoch, index)`` keys over ``indices``; shuffled by ``(seed, epoch)`` when ``shuffle``."""

    def __init__(self, indices: Sequence[int], shuffle: bool = False, seed: int = 0) -> None:
        self.indices = list(indices)
        self.shuffle = shuffle
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.indices)

    def __iter__(self) -> Iterator[tuple[int, int]]:
        order = self.indices
        if self.shuffle:
            permutation = np.random.default_rng([self.seed, self.epoch]).permutation(len(order))
            order = [order[k] for k in permutation]
        return iter([(self.epoch, index) for index in order])


class DistributedEpochSampler(DistributedSampler):
    """`EpochSampler`'s keys dealt to ``num_replicas`` processes: rank ``r`` takes keys ``r, r + R, ...``.

    Built by `GraspDataModule.loader` when its trainer runs several processes (DDP). Being a
    ``DistributedSampler``, Lightning uses it as it is instead of wrapping the `EpochSampler` in its
    ``DistributedSamplerWrapper``, which pads every part, val and test included, to a multiple of the
    number of processes by repeating samples: a sum-reduced metric would count those twice.

    ``pad=True`` (training) repeats the first keys so that every rank draws the same number (DDP needs
    equal step counts); ``pad=False`` (val / test) draws every key exactly once over all ranks, so the
    sum-reduced metric counts each sample once (ranks may then hold one key more or less).
    """

    def __init__(self, indices: Sequence[int], num_replicas: int, rank: int, shuffle: bool = False,
                 seed: int = 0, pad: bool = False) -> None:
        if not 0 <= rank < num_replicas:
            raise ValueError(f"rank must be in [0, {num_replicas}), got {rank}")
        self.keys = EpochSampler(indices, shuffle=shuffle, seed=seed)
        self.num_replicas = int(num_replicas)
        self.rank = int(rank)
        self.shuffle = shuffle
        self.seed = seed
        self.pad = pad
        self.drop_last = False
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)
        self.keys.set_epoch(epoch)

    def _total(self) -> int:
        n = len(self.keys)
        return math.ceil(n / self.num_replicas) * self.num_replicas if self.pad else n

    def __len__(self) -> int:
        return len(range(self.rank, self._total(), self.num_replicas))

    def __iter__(self) -> Iterator[tuple[int, int]]:
        keys = list(self.keys)
        while len(keys) < self._total():
            keys += keys[: self._total() - len(keys)]
        return iter(keys[self.rank : self._total() : self.num_replicas])
