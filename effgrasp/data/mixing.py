"""Synthetic scenes mixed into the training batches of a real dataset (``data.mix_root``), so that a fine-tune
keeps seeing what the pretraining taught (other cameras, the sensor models) while it learns the real images.

The train loader of :class:`effgrasp.data.datamodule.GraspDataModule` then draws keys ``(epoch, index)`` from
:class:`MixedEpochSampler`: every real training index once per epoch plus ``round(n_real · f / (1 - f))``
synthetic scenes drawn anew each epoch (``f = mix_fraction``, the synthetic share of an epoch), all shuffled
together; :class:`MixedDataset` sends an index ``>= offset`` to the synthetic reader (index ``- offset``).
Val and test never mix: they are the real dataset's parts only.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np
from torch.utils.data import Dataset

from effgrasp.data.samplers import EpochSampler


def synthetic_count(n_real: int, fraction: float) -> int:
    """Synthetic samples per epoch so that they are ``fraction`` of the epoch (``0 <= fraction < 1``)."""
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"mix_fraction must be in [0, 1), got {fraction}")
    return int(round(n_real * fraction / (1.0 - fraction)))


class MixedDataset(Dataset):
    """The real training reader and a synthetic one behind one key space (see the module doc)."""

    def __init__(self, real: Dataset, synthetic: Dataset, offset: int) -> None:
        self.real, self.synthetic, self.offset = real, synthetic, int(offset)

    def __len__(self) -> int:
        return self.offset + len(self.synthetic)

    def __getitem__(self, key: tuple[int, int] | int) -> dict:
        epoch, index = key if isinstance(key, tuple) else (0, key)
        if index >= self.offset:
            return self.synthetic[(epoch, index - self.offset)]
        return self.real[(epoch, index)]


class MixedEpochSampler(EpochSampler):
    """``(epoch, index)`` keys: ``indices`` (the real training part) and ``count`` synthetic indices
    ``offset + k`` (``k`` drawn without replacement from ``synthetic_len`` while it suffices), shuffled."""

    def __init__(self, indices: Sequence[int], offset: int, synthetic_len: int, count: int, seed: int = 0) -> None:
        super().__init__(indices, shuffle=True, seed=seed)
        self.offset, self.synthetic_len, self.count = int(offset), int(synthetic_len), int(count)

    def __len__(self) -> int:
        return len(self.indices) + self.count

    def __iter__(self) -> Iterator[tuple[int, int]]:
        rng = np.random.default_rng([self.seed, self.epoch, 1])
        picks = rng.choice(self.synthetic_len, size=self.count, replace=self.count > self.synthetic_len)
        keys = list(self.indices) + [self.offset + int(k) for k in picks]
        order = rng.permutation(len(keys))
        return iter([(self.epoch, keys[k]) for k in order])
