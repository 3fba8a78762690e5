"""Synthetic scenes mixed into a real dataset's training batches (``data.mix_root``, effgrasp.data.mixing)."""

from __future__ import annotations

from functools import partial
from pathlib import Path

import pytest
import torch

from effgrasp.data.datamodule import GraspDataModule
from effgrasp.data.jacquard import JacquardDataset
from effgrasp.data.mixing import MixedEpochSampler, synthetic_count


def test_synthetic_count_makes_the_asked_share_of_an_epoch() -> None:
    assert synthetic_count(40, 0.5) == 40 and synthetic_count(40, 0.25) == 13 and synthetic_count(40, 0.0) == 0
    with pytest.raises(ValueError, match="mix_fraction"):
        synthetic_count(40, 1.0)


def test_mixed_sampler_keeps_every_real_index_once_and_redraws_the_synthetic_ones() -> None:
    sampler = MixedEpochSampler(list(range(10)), offset=100, synthetic_len=5, count=7, seed=3)
    keys = list(sampler)
    assert len(keys) == len(sampler) == 17 and {epoch for epoch, _ in keys} == {0}
    indices = [index for _, index in keys]
    assert sorted(i for i in indices if i < 100) == list(range(10))
    synthetic = [i for i in indices if i >= 100]
    assert len(synthetic) == 7 and all(100 <= i < 105 for i in synthetic)
    assert keys == list(sampler)  # reproducible
    sampler.set_epoch(1)
    assert [k for _, k in sampler] != indices and {e for e, _ in sampler} == {1}


def _module(root: Path, mix_root: Path | None) -> GraspDataModule:
    return GraspDataModule(partial(JacquardDataset), root=root, modality="d", output_size=64, split="image",
                           n_folds=3, fold=0, val_fraction=0.2, seed=0, batch_size=4, cache=None,
                           mix_root=mix_root, mix_fraction=0.5, mix_depth="perfect")


def test_the_train_loader_mixes_the_scenes_val_and_test_do_not(synthetic_root: Path) -> None:
    real, mix = synthetic_root / "train", synthetic_root / "test"
    plain, mixed = _module(real, None), _module(real, mix)
    for module in (plain, mixed):
        module.setup("fit")
    n_train = len(mixed.indices["train"])
    loader = mixed.loader("train")
    assert len(loader.sampler) == n_train + synthetic_count(n_train, 0.5)
    keys = list(loader.sampler)
    offset = len(mixed.train_dataset)
    mixed_key = next(key for key in keys if key[1] >= offset)
    item = loader.dataset[mixed_key]
    expected = mixed.mix_dataset[(mixed_key[0], mixed_key[1] - offset)]
    assert torch.equal(item["image"], expected["image"])  # the synthetic reader's item, augmented alike
    real_key = next(key for key in keys if key[1] < offset)
    assert torch.equal(loader.dataset[real_key]["image"], mixed.train_dataset[real_key]["image"])
    for part in ("val", "test"):
        assert list(mixed.loader(part).sampler) == list(plain.loader(part).sampler)
    batch = next(iter(loader))
    assert batch["image"].shape[1:] == (1, 64, 64)
