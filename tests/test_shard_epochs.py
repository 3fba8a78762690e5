"""Streamed shards follow the epoch the model is in (issue 39, item 1): under Lightning's fit loop, with 0 or 1
persistent loader worker and with whole epochs or epochs cut short by ``limit_train_batches``, epoch ``e``
draws litdata's order of its epoch ``e + 1`` and the augmentation of epoch ``e`` — the rule of the file readers,
whose keys ``(epoch, index)`` carry the epoch Lightning gives their sampler — and a mid-epoch resume of the
loader replays nothing and skips nothing, also when the resumed epoch is cut short."""

from __future__ import annotations

import functools
from pathlib import Path

import lightning as L
import pytest
import torch

from effgrasp.data.datamodule import GraspDataModule, collate_grasps
from effgrasp.data.jacquard import JacquardDataset
from effgrasp.data.shards import ShardDataset, ShardLoader, write_shards
from effgrasp.data.transforms import SampleTransform
from effgrasp.representation import GaussianEncoder

EPOCHS = 3
BATCH = 2
COMMON = dict(modality="rgbd", output_size=32, split="image", n_folds=4, fold=0, val_fraction=0.0, batch_size=BATCH,
              seed=5)


@pytest.fixture(scope="module")
def shards(synthetic_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 12 train scenes at 32 px, in chunks of 2-3 samples (several chunks to deal to the workers)."""
    out = tmp_path_factory.mktemp("epoch_shards") / "shards"
    reader = JacquardDataset(synthetic_root / "train", output_size=32, modality="rgbd", augment=True, cache=None)
    write_shards({"root": reader}, out, num_workers=1, chunk_bytes="50kB", progress=False)
    return out


class Tiny(L.LightningModule):
    """One weight, a loss on the batch's images: enough for the fit loop to run."""

    def __init__(self) -> None:
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(()))

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        return (self.weight - batch["image"].mean()) ** 2

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.SGD(self.parameters(), lr=0.1)


class Record(L.Callback):
    """Per epoch of the fit loop (``trainer.current_epoch``), the ``(index, image)`` of every trained sample."""

    def __init__(self) -> None:
        self.epochs: dict[int, list[tuple[int, torch.Tensor]]] = {}

    def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx) -> None:  # noqa: ANN001
        drawn = self.epochs.setdefault(trainer.current_epoch, [])
        drawn += list(zip(batch["index"].tolist(), batch["image"].clone(), strict=True))


def fit(root: Path, workers: int, limit: int | None, shards: Path | None) -> dict[int, list[tuple[int, torch.Tensor]]]:
    """What ``trainer.fit`` trains on for ``EPOCHS`` epochs, from the shards or (``shards=None``) the files."""
    module = GraspDataModule(functools.partial(JacquardDataset, depth="perfect"), root=root, num_workers=workers,
                             shards=None if shards is None else str(shards), cache=None, **COMMON)
    record = Record()
    trainer = L.Trainer(max_epochs=EPOCHS, limit_train_batches=limit, limit_val_batches=0, accelerator="cpu",
                        devices=1, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, callbacks=[record], num_sanity_val_steps=0)
    trainer.fit(Tiny(), datamodule=module)
    assert sorted(record.epochs) == list(range(EPOCHS))
    return record.epochs


def litdata_alone(shards: Path, train: list[int]) -> list[list[tuple[int, torch.Tensor]]]:
    """The known-good path: litdata's own loader, no worker, every epoch iterated to its end (its epoch counter
    then moves on as it should)."""
    transform = SampleTransform(32, None, "center", True, seed=COMMON["seed"], photometric=True)
    dataset = ShardDataset(shards / "root", train, transform, GaussianEncoder(), "rgbd", "mean", True, shuffle=True,
                           seed=COMMON["seed"])
    from litdata import StreamingDataLoader

    loader = StreamingDataLoader(dataset, batch_size=BATCH, num_workers=0, collate_fn=collate_grasps)
    return [[(i, image) for batch in loader for i, image in zip(batch["index"].tolist(), batch["image"],
                                                                  strict=True)] for _ in range(EPOCHS)]


def same(a: list[tuple[int, torch.Tensor]], b: list[tuple[int, torch.Tensor]]) -> bool:
    return [i for i, _ in a] == [i for i, _ in b] and all(torch.equal(x, y) for (_, x), (_, y) in zip(a, b,
                                                                                                       strict=True))


def test_every_epoch_of_a_fit_follows_the_models_epoch_whatever_the_workers_and_limits(synthetic_root: Path,
                                                                                      shards: Path) -> None:
    """{0, 1 worker} x {whole epochs, 2 of 5 batches an epoch}: epoch e trains on litdata's own epoch-(e + 1) order
    (cut short: the first 2 batches of the whole epoch; one worker holds all chunks) with epoch e's
    augmentation (each (epoch, index) image equal to litdata's own and within 3e-5 of the file reader's, the
    float16 depth); epochs differ in order and in augmentation.  (Two workers of 2-3 batches each would hide the
    fault: their prefetch reaches their end, where litdata moves a worker's epoch on.)"""
    train = GraspDataModule(functools.partial(JacquardDataset), root="unused", shards=str(shards), **COMMON).indices
    train = train["train"]
    assert len(train) == 9  # 5 batches a whole epoch
    reference = litdata_alone(shards, train)
    assert len({tuple(i for i, _ in epoch) for epoch in reference}) == EPOCHS  # reshuffled every epoch
    images = {(epoch, i): image for epoch, drawn in enumerate(reference) for i, image in drawn}
    first = train[0]
    assert not torch.equal(images[(0, first)], images[(1, first)])  # augmented anew every epoch
    files = fit(synthetic_root / "train", 0, None, None)
    for epoch, drawn in files.items():
        for i, image in drawn:
            torch.testing.assert_close(image, images[(epoch, i)], rtol=0, atol=3e-5)
    for workers in (0, 1):
        whole = fit(Path("unused"), workers, None, shards)
        short = fit(Path("unused"), workers, 2, shards)
        for epoch in range(EPOCHS):
            assert sorted(i for i, _ in whole[epoch]) == train, (workers, epoch)
            assert same(short[epoch], whole[epoch][: 2 * BATCH]), (workers, epoch, [i for i, _ in short[epoch]])
            for i, image in whole[epoch]:
                assert torch.equal(image, images[(epoch, i)]), (workers, epoch, i)
            assert same(whole[epoch], reference[epoch]), (workers, epoch)
        orders = {tuple(i for i, _ in short[epoch]) for epoch in range(EPOCHS)}
        assert len(orders) == EPOCHS, (workers, orders)  # cut short, still a new order every epoch


def loader(shards: Path, train: list[int], workers: int) -> ShardLoader:
    transform = SampleTransform(32, None, "center", True, seed=COMMON["seed"], photometric=True)
    dataset = ShardDataset(shards / "root", train, transform, GaussianEncoder(), "rgbd", "mean", True, shuffle=True,
                           seed=COMMON["seed"])
    return ShardLoader(dataset, batch_size=BATCH, num_workers=workers, collate_fn=collate_grasps,
                       persistent_workers=workers > 0)


def indices(batches) -> list[int]:  # noqa: ANN001
    return [i for batch in batches for i in batch["index"].tolist()]


@pytest.mark.parametrize("workers", [0, 2])
def test_a_loader_resumed_mid_epoch_replays_nothing_also_when_that_epoch_is_cut_short(shards: Path,
                                                                                    workers: int) -> None:
    """A loader's state after 3 of epoch 0's 5 batches, loaded into a new loader (after a first epoch, so its
    persistent workers already run): it draws epoch 0's last 2 batches, then epoch 1 whole; loaded again and
    cut short after 1 batch, the next epoch is epoch 1 whole (litdata alone keeps its resume flag after an epoch
    cut short and would replay the resumed epoch's rest)."""
    train = GraspDataModule(functools.partial(JacquardDataset), root="unused", shards=str(shards),
                            **COMMON).indices["train"]
    reference = loader(shards, train, workers)
    epochs = [indices(reference) for _ in range(2)]
    assert epochs[0] != epochs[1] and sorted(epochs[0]) == train
    interrupted = loader(shards, train, workers)
    drawn = iter(interrupted)
    assert indices(next(drawn) for _ in range(3)) == epochs[0][: 3 * BATCH]
    state = interrupted.state_dict()
    del drawn
    resumed = loader(shards, train, workers)
    indices(resumed)  # workers started by a first epoch, then the state is loaded
    resumed.load_state_dict(state)
    assert indices(resumed) == epochs[0][3 * BATCH:]
    assert indices(resumed) == epochs[1]
    cut = loader(shards, train, workers)
    cut.load_state_dict(state)
    assert indices([next(iter(cut))]) == epochs[0][3 * BATCH: 4 * BATCH]
    assert indices(cut) == epochs[1]


class Interrupted(Exception):
    """Raised by `Steps` to stop a fit where a kill would."""


class Steps(L.Callback):
    """``(global step, epoch, indices)`` of every trained batch; raises `Interrupted` after step ``stop_at``."""

    def __init__(self, stop_at: int = -1) -> None:
        self.steps: list[tuple[int, int, list[int]]] = []
        self.stop_at = stop_at

    def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx) -> None:  # noqa: ANN001
        self.steps.append((trainer.global_step, trainer.current_epoch, batch["index"].tolist()))
        if trainer.global_step == self.stop_at:
            raise Interrupted


def test_a_fit_resumed_mid_epoch_with_a_persistent_worker_replays_nothing(shards: Path, tmp_path: Path) -> None:
    """One persistent worker, batches of 1, 5 of 9 batches an epoch, ``last.ckpt`` every 2 steps, stopped after
    step 7 (epoch 1: steps 6-10) and resumed from step 6 with ``ckpt_path``: steps 7-15 draw exactly the
    uninterrupted fit's batches — the resumed epoch's rest, then epoch 2 (before: epoch 2 replayed the resumed
    epoch's rest; a worker that its prefetch takes to its end would hide it)."""
    from lightning.pytorch.callbacks import ModelCheckpoint

    def trainer(steps: Steps, folder: Path) -> L.Trainer:
        saving = ModelCheckpoint(dirpath=folder, every_n_train_steps=2, save_last=True)
        return L.Trainer(max_epochs=EPOCHS, limit_train_batches=5, limit_val_batches=0, accelerator="cpu",
                         devices=1, logger=False, enable_progress_bar=False, enable_model_summary=False,
                         callbacks=[steps, saving], num_sanity_val_steps=0, default_root_dir=folder)

    def module() -> GraspDataModule:
        return GraspDataModule(functools.partial(JacquardDataset), root="unused", num_workers=1, shards=str(shards),
                               **{**COMMON, "batch_size": 1})

    reference = Steps()
    trainer(reference, tmp_path / "reference").fit(Tiny(), datamodule=module())
    assert [(step, epoch) for step, epoch, _ in reference.steps] == [(k + 1, k // 5) for k in range(15)]
    assert [i for step, _, i in reference.steps if step in (7, 8, 9, 10)] != [
        i for step, _, i in reference.steps if step in (12, 13, 14, 15)]  # epochs 1 and 2 differ
    with pytest.raises(Interrupted):
        trainer(Steps(stop_at=7), tmp_path / "run").fit(Tiny(), datamodule=module())
    resumed = Steps()
    trainer(resumed, tmp_path / "run").fit(Tiny(), datamodule=module(), ckpt_path=tmp_path / "run" / "last.ckpt")
    assert resumed.steps == reference.steps[6:]
