"""GraspDataModule: splits (disjoint, grouped, deterministic), loaders, collation, train-only augmentation."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
import torch

from effgrasp.data.cornell import CornellDataset
from effgrasp.data.datamodule import EpochSampler, GraspDataModule, collate_grasps, split_indices
from effgrasp.data.jacquard import JacquardDataset

GROUPS = [f"obj{k // 4}" for k in range(40)] + ["lonely"] + [f"pair{k // 2}" for k in range(10)]


@pytest.mark.parametrize("split", ["image", "object"])
def test_splits_are_disjoint_cover_everything_and_respect_groups(split: str) -> None:
    test_union: list[int] = []
    for fold in range(5):
        parts = split_indices(GROUPS, split, n_folds=5, fold=fold, val_fraction=0.1, seed=3)
        train, val, test = set(parts["train"]), set(parts["val"]), set(parts["test"])
        assert not (train & val) and not (train & test) and not (val & test)
        assert train | val | test == set(range(len(GROUPS)))
        assert len(val) >= 1 and len(test) >= 1
        test_union += parts["test"]
        if split == "object":
            side = {}
            for name, part in (("train", train), ("val", val), ("test", test)):
                for index in part:
                    side.setdefault(GROUPS[index], set()).add(name)
            assert all(len(names) == 1 for names in side.values())
    assert sorted(test_union) == list(range(len(GROUPS)))  # the test folds partition the data


def test_splits_are_deterministic_by_seed() -> None:
    a = split_indices(GROUPS, "object", seed=1)
    assert a == split_indices(GROUPS, "object", seed=1)
    assert a != split_indices(GROUPS, "object", seed=2)
    image = split_indices(GROUPS, "image", n_folds=5, fold=0, val_fraction=0.1, seed=0)
    assert len(image["test"]) == 11 and len(image["val"]) == 4  # ceil(0.1 · 40)


def test_split_all_puts_everything_in_all() -> None:
    parts = split_indices(GROUPS, "all")
    assert parts["all"] == list(range(len(GROUPS))) and not parts["train"] and not parts["test"]


def test_epoch_sampler_yields_epoch_keys_reproducibly() -> None:
    sampler = EpochSampler([4, 5, 6, 7], shuffle=True, seed=0)
    first = list(sampler)
    assert sorted(i for _, i in first) == [4, 5, 6, 7] and all(e == 0 for e, _ in first)
    sampler.set_epoch(3)
    assert all(e == 3 for e, _ in sampler)
    assert first == list(EpochSampler([4, 5, 6, 7], shuffle=True, seed=0))


@pytest.fixture(scope="module")
def cornell_module(data_root: Path) -> GraspDataModule:
    module = GraspDataModule(
        functools.partial(CornellDataset, crop_size=480),
        root=str(data_root / "cornell"),
        split="object",
        batch_size=4,
        seed=0,
        augment=True,
        cache="memory",
    )
    module.setup("fit")
    return module


def test_datamodule_object_split_on_cornell(cornell_module: GraspDataModule) -> None:
    sizes = cornell_module.split_sizes()
    assert sizes["train"] + sizes["val"] + sizes["test"] == sizes["all"] == 50
    groups = cornell_module.eval_dataset.groups
    sides = {}
    for part in ("train", "val", "test"):
        for index in cornell_module.indices[part]:
            sides.setdefault(groups[index], set()).add(part)
    assert all(len(s) == 1 for s in sides.values())
    assert cornell_module.in_channels == 4
    assert cornell_module.train_dataset.augment and not cornell_module.eval_dataset.augment


@pytest.fixture(scope="module")
def synthetic_module(synthetic_root: Path) -> GraspDataModule:
    module = GraspDataModule(
        functools.partial(JacquardDataset, depth="perfect"),
        root=str(synthetic_root / "train"),
        split="object",
        output_size=96,
        batch_size=4,
        seed=0,
        augment=True,
        cache="memory",
    )
    module.setup("fit")
    return module


def test_datamodule_object_split_on_generated_scenes(synthetic_module: GraspDataModule) -> None:
    sizes = synthetic_module.split_sizes()
    assert sizes["train"] + sizes["val"] + sizes["test"] == sizes["all"] == 12
    assert min(sizes["train"], sizes["val"], sizes["test"]) >= 1
    groups = synthetic_module.eval_dataset.groups
    sides = {}
    for part in ("train", "val", "test"):
        for index in synthetic_module.indices[part]:
            sides.setdefault(groups[index], set()).add(part)
    assert all(len(s) == 1 for s in sides.values())
    assert synthetic_module.in_channels == 4
    assert synthetic_module.train_dataset.augment and not synthetic_module.eval_dataset.augment


def test_loaders_collate_and_augment_only_train(synthetic_module: GraspDataModule) -> None:
    module = synthetic_module
    n_test = len(module.indices["test"])
    batch = next(iter(module.test_dataloader()))
    assert batch["image"].shape == (min(4, n_test), 4, 96, 96) and batch["q"].shape == (min(4, n_test), 1, 96, 96)
    assert isinstance(batch["polygons"], list) and len(batch["polygons"]) == min(4, n_test)
    assert batch["index"].tolist() == module.indices["test"][:4]
    eval_item = module.eval_dataset[batch["index"][0].item()]
    torch.testing.assert_close(batch["image"][0], eval_item["image"])  # eval: fixed transform
    train_batch = next(iter(module.train_dataloader()))
    assert train_batch["image"].shape == (4, 4, 96, 96)
    index = train_batch["index"][0].item()
    assert index in module.indices["train"]
    assert not torch.equal(train_batch["image"][0], module.eval_dataset[index]["image"])
    again = next(iter(module.train_dataloader()))  # same seed, same epoch → same batch
    torch.testing.assert_close(again["image"], train_batch["image"])
    assert module.loader("val").sampler.indices == module.indices["val"]


def test_items_carry_their_source_and_the_source_to_output_map(synthetic_module: GraspDataModule) -> None:
    """Eval and train items name their source file and object and carry the source → output matrix: it maps
    the reader's source-pixel polygons onto the item's polygons (the per-image predictions rely on it)."""
    from effgrasp.data.warp import apply_matrix

    for dataset, part in ((synthetic_module.eval_dataset, "test"), (synthetic_module.train_dataset, "train")):
        batch = collate_grasps([dataset[(3, i)] for i in synthetic_module.indices[part][:2]])
        assert batch["matrix"].shape == (2, 3, 3) and batch["matrix"].dtype == torch.float64
        for row, index in enumerate(batch["index"].tolist()):
            record = dataset.records[index]
            assert batch["path"][row] == str(record.rgb_path) and batch["object_id"][row] == record.object_id
            moved = apply_matrix(record.polygons.reshape(-1, 2), batch["matrix"][row].numpy()).reshape(-1, 4, 2)
            centres = moved.mean(axis=1)
            inside = ((centres >= -0.5) & (centres < dataset.output_size - 0.5)).all(axis=1)
            np.testing.assert_allclose(moved[inside], batch["polygons"][row].numpy(), atol=1e-3)


def test_collate_keeps_polygons_per_image() -> None:
    items = [
        {
            "image": torch.zeros(1, 8, 8),
            **{k: torch.zeros(1, 8, 8) for k in ("q", "cos", "sin", "width")},
            "polygons": torch.zeros(n, 4, 2),
            "index": n,
        }
        for n in (0, 3)
    ]
    batch = collate_grasps(items)
    assert [p.shape[0] for p in batch["polygons"]] == [0, 3] and batch["index"].dtype == torch.int64


def test_workers_give_the_same_augmented_batches(synthetic_root: Path) -> None:
    make = functools.partial(
        GraspDataModule,
        functools.partial(JacquardDataset, depth="perfect"),
        root=synthetic_root / "train",
        output_size=96,
        modality="d",
        split="image",
        batch_size=3,
        seed=4,
        cache=None,
    )
    single, workers = make(num_workers=0), make(num_workers=2)
    loader_single, loader_workers = single.train_dataloader(), workers.train_dataloader()
    loader_single.sampler.set_epoch(1)
    loader_workers.sampler.set_epoch(1)
    a, b = next(iter(loader_single)), next(iter(loader_workers))
    torch.testing.assert_close(a["image"], b["image"])
    torch.testing.assert_close(a["q"], b["q"])
    assert np.array_equal(a["index"].numpy(), b["index"].numpy())


def test_trainer_sets_the_epoch_so_augmentation_changes(synthetic_root: Path, tmp_path: Path) -> None:
    import lightning as L

    class Recorder(L.LightningModule):
        def __init__(self) -> None:
            super().__init__()
            self.weight = torch.nn.Parameter(torch.zeros(()))
            self.seen: list[tuple[int, list[int], float]] = []

        def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
            self.seen.append((self.current_epoch, batch["index"].tolist(), float(batch["image"].sum())))
            return self.weight * batch["q"].mean()

        def configure_optimizers(self) -> torch.optim.Optimizer:
            return torch.optim.SGD(self.parameters(), lr=0.1)

    module = GraspDataModule(
        functools.partial(JacquardDataset),
        root=synthetic_root / "train",
        output_size=96,
        modality="d",
        batch_size=2,
        cache="memory",
        seed=0,
    )
    recorder = Recorder()
    trainer = L.Trainer(
        max_epochs=2,
        limit_train_batches=1,
        limit_val_batches=0,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=tmp_path,
        accelerator="cpu",
    )
    trainer.fit(recorder, datamodule=module)
    (e0, idx0, sum0), (e1, idx1, sum1) = recorder.seen
    assert (e0, e1) == (0, 1)
    assert idx0 != idx1 or sum0 != sum1  # a new shuffle / new augmentation in epoch 1
    expected = EpochSampler(module.indices["train"], shuffle=True, seed=0)
    expected.set_epoch(1)
    assert idx1 == [i for _, i in list(expected)[:2]]


def test_separate_test_root_replaces_the_held_out_fold(synthetic_root: Path) -> None:
    train_root, test_root = synthetic_root / "train", synthetic_root / "test"
    module = GraspDataModule(
        JacquardDataset,
        root=train_root,
        test_root=test_root,
        split="object",
        modality="d",
        output_size=96,
        batch_size=2,
        cache=None,
        seed=0,
    )
    sizes = module.split_sizes()
    assert sizes["train"] + sizes["val"] == sizes["all"] == len(JacquardDataset(train_root, modality="d")) == 12
    assert sizes["test"] == len(JacquardDataset(test_root, modality="d")) == 6
    loader = module.test_dataloader()
    assert loader.dataset.root == test_root
    batch = next(iter(loader))
    test_scenes = sorted(p.name for p in test_root.iterdir())
    assert sorted(set(loader.dataset.groups)) == test_scenes and batch["index"].tolist() == [0, 1]
    assert not set(module.eval_dataset.groups) & set(loader.dataset.groups)
    assert len(module.loader("test").sampler.indices) == 6


def test_separate_test_root_on_real_jacquard_scenes(data_root: Path, tmp_path: Path) -> None:
    """The same on the real Jacquard files, whose scenes hold several images each (one group a scene)."""
    import shutil

    scenes = sorted(p for p in (data_root / "jacquard").iterdir() if p.is_dir())
    train_root, test_root = tmp_path / "train", tmp_path / "test"
    for k, scene in enumerate(scenes):
        shutil.copytree(scene, (test_root if k == 2 else train_root) / scene.name)
    module = GraspDataModule(
        JacquardDataset,
        root=train_root,
        test_root=test_root,
        split="object",
        modality="d",
        batch_size=2,
        cache=None,
        seed=0,
    )
    sizes = module.split_sizes()
    assert sizes["train"] + sizes["val"] == sizes["all"] == len(JacquardDataset(train_root, modality="d"))
    assert sizes["test"] == len(JacquardDataset(test_root, modality="d")) and sizes["test"] > 0
    loader = module.test_dataloader()
    assert loader.dataset.root == test_root
    batch = next(iter(loader))
    assert set(loader.dataset.groups) == {scenes[2].name} and batch["index"].tolist() == [0, 1]
    assert not set(module.eval_dataset.groups) & set(loader.dataset.groups)


def test_loader_workers_follow_the_machine_and_the_trainer() -> None:
    """``data.num_workers`` defaults from the cores and the trainer (`effgrasp.workers`): none on a small CPU,
    a quarter of a large one's cores, per GPU the cores of its process less one (at most 8); the composed
    configs resolve it, and a number on the command line wins."""
    from hydra import compose, initialize_config_dir

    from effgrasp.config import CONF_DIR
    from effgrasp.workers import available_cores, default_num_workers

    assert [default_num_workers("cpu", 1, cores=c) for c in (1, 2, 4, 8, 16, 64)] == [0, 0, 0, 2, 4, 4]
    assert [default_num_workers("gpu", d, cores=16) for d in (1, 2, 4, [0, 1])] == [8, 7, 3, 7]
    assert default_num_workers("cuda", "2", cores=4) == 1 and default_num_workers("gpu", 1, cores=1) == 1
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cpu = compose(config_name="train", overrides=["data=jacquard"])
        gpu = compose(config_name="train", overrides=["data=cornell", "trainer=gpu"])
        given = compose(config_name="train", overrides=["trainer=gpu", "data.num_workers=3"])
        evaluation = compose(config_name="eval", overrides=["ckpt_path=x", "data=synthetic"])
    assert cpu.data.num_workers == default_num_workers("cpu", 1) == (0 if available_cores() <= 4 else
                                                                     min(4, available_cores() // 4))
    assert gpu.data.num_workers == default_num_workers("gpu", 1)
    assert given.data.num_workers == 3 and evaluation.data.num_workers == default_num_workers("cpu", 1)
