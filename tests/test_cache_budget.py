"""The memory cache's budget (``data.cache_max_gb``, `effgrasp.data.cache.memory_budget`) is granted once per
process: the train, eval, test and mix readers of one `GraspDataModule` share it."""

from __future__ import annotations

from functools import partial
from pathlib import Path

import pytest

from effgrasp.data import cache as cache_module
from effgrasp.data.datamodule import GraspDataModule
from effgrasp.data.jacquard import JacquardDataset


def _module(synthetic_root: Path, cache_max_gb: float | None, num_workers: int = 0) -> GraspDataModule:
    module = GraspDataModule(partial(JacquardDataset, depth="perfect"), root=synthetic_root / "train",
                             test_root=synthetic_root / "test", mix_root=synthetic_root / "test", mix_depth="perfect",
                             modality="d", output_size=48, split="image", n_folds=3, val_fraction=0.2, seed=0,
                             batch_size=4, num_workers=num_workers, cache="memory", cache_max_gb=cache_max_gb)
    module.setup("fit")
    return module


def _readers(module: GraspDataModule) -> list:
    return [module.train_dataset, module.eval_dataset, module.test_dataset, module.mix_dataset]


def _fill(module: GraspDataModule) -> int:
    """Make every item of the train (mixed), val and test loaders once in this process; the bytes then held
    by all the memory caches of the module's readers (each cache object counted once)."""
    for part in ("train", "val", "test"):
        loader = module.loader(part)
        for key in loader.sampler:
            loader.dataset[key]
    caches = {id(reader.cache): reader.cache for reader in _readers(module)}
    return sum(cache.bytes for cache in caches.values())


def test_one_budget_per_process_is_shared_by_the_train_test_and_mix_readers(synthetic_root: Path) -> None:
    everything = _fill(_module(synthetic_root, cache_max_gb=1.0))  # all of it fits: what the parts hold
    budget = everything // 2
    module = _module(synthetic_root, cache_max_gb=budget / 1e9)
    held = _fill(module)
    assert budget // 2 < held <= budget  # the budget is the whole process's, and it is used
    caches = {id(reader.cache) for reader in _readers(module)}
    assert len(caches) == 1, f"{len(caches)} memory caches in one process, each with the whole budget"
    assert module.train_dataset.cache.full and module.train_dataset.cache.max_bytes == budget
    expected = module.train_dataset.cache.expected_entries
    assert expected == sum(len(reader) for reader in (module.eval_dataset, module.test_dataset))  # root, test_root


def test_the_default_budget_is_half_the_available_memory_split_between_the_workers(
    synthetic_root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The issue's figures: 22.5 GB available, 2 workers: one cache of 5.63 GB in each of the 2 worker processes
    (half the memory in all), not three of them (one per reader: 1.5 x the memory)."""
    monkeypatch.setattr(cache_module, "available_memory", lambda: 22_500_000_000)
    module = _module(synthetic_root, cache_max_gb=None, num_workers=2)
    caches = {id(reader.cache): reader.cache for reader in _readers(module)}
    assert [cache.max_bytes for cache in caches.values()] == [5_625_000_000]
    assert 2 * sum(cache.max_bytes for cache in caches.values()) == 22_500_000_000 // 2
