"""Faults: a training run killed with SIGKILL and resumed, a sweep with a failing job, DDP on 2 CPU processes.

Determinism of the CPU runs compared here: ``trainer=cpu`` sets ``deterministic: true``, so Lightning calls
``torch.use_deterministic_algorithms(True)``; ``train`` calls ``L.seed_everything(seed, workers=True)``;
``data.num_workers=0``; the shuffle order is seeded by ``(seed, epoch)`` (`EpochSampler`) and every
augmentation by ``(seed, epoch, index)`` (the dataset's sample transform), so an epoch replayed after a
resume sees the same samples in the same order with the same augmentation. The nets used have no dropout.

The processes run on generated scenes (`synthetic_root`): 12 train-family scenes (split into train and val)
and 6 scenes of unseen objects (``data.test_root``, the test part).
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from lightning.fabric.utilities.distributed import DistributedSamplerWrapper

from effgrasp.data.samplers import DistributedEpochSampler, EpochSampler

REPO = Path(__file__).resolve().parents[1]
TINY = ["data=synthetic", "model=effgrasp_lite", "data.output_size=96", "data.batch_size=4",
        "~callbacks.progress_bar", "trainer.enable_model_summary=false", "logger=csv", "seed=3"]


def scenes(root: Path) -> list[str]:
    """Overrides that point ``data=synthetic`` at the generated train scenes and the unseen test scenes."""
    return [f"data.root={root / 'train'}", f"data.test_root={root / 'test'}"]


def cli(args: list[str], cwd: Path) -> list[str]:
    return [sys.executable, "-m", "effgrasp.train", *args]


def run_train(args: list[str], cwd: Path, timeout: int = 900) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.run(cli(args, cwd), cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def state_dict(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


# --- fast: the samplers -------------------------------------------------------------------------------


def test_lightning_wrapper_duplicates_val_samples_ours_does_not():
    """Why `DistributedEpochSampler` exists: Lightning's wrapper (which does forward ``set_epoch``) pads an
    odd-sized val part by repeating a sample, which a sum-reduced metric then counts twice."""
    wrapped = [list(DistributedSamplerWrapper(EpochSampler(range(5)), num_replicas=2, rank=r, shuffle=False))
               for r in range(2)]
    assert sum(len(w) for w in wrapped) == 6  # one sample seen twice
    ours = [list(DistributedEpochSampler(range(5), num_replicas=2, rank=r)) for r in range(2)]
    assert sorted(key for keys in ours for key in keys) == [(0, i) for i in range(5)]
    train = DistributedEpochSampler(range(6), num_replicas=2, rank=0, shuffle=True, seed=0, pad=True)
    train.set_epoch(3)
    assert {epoch for epoch, _ in train} == {3}  # the augmentation key follows the epoch


@pytest.mark.parametrize("n", [7, 8, 1])
def test_distributed_epoch_sampler_covers_every_key_once(n):
    indices = list(range(10, 10 + n))
    for shuffle, pad in ((False, False), (True, True)):
        ranks = [DistributedEpochSampler(indices, num_replicas=3, rank=r, shuffle=shuffle, seed=5, pad=pad)
                 for r in range(3)]
        for sampler in ranks:
            sampler.set_epoch(2)
        drawn = [list(sampler) for sampler in ranks]
        assert [len(d) for d in drawn] == [len(s) for s in ranks]
        single = EpochSampler(indices, shuffle=shuffle, seed=5)
        single.set_epoch(2)
        flat = [key for d in drawn for key in d]
        if pad:  # equal length per rank, every key at least once, the extra ones repeat the first keys
            assert len({len(d) for d in drawn}) == 1 and set(flat) == set(single)
            assert len(flat) - len(indices) < 3
        else:  # every key exactly once over the ranks, in the single-process order when interleaved
            assert sorted(flat) == sorted(single)
            interleaved = [drawn[k % 3][k // 3] for k in range(n)]
            assert interleaved == list(single)


# --- processes (about 1 min together on 2 CPU cores; part of `make test`) -----------------------------


def test_sigkill_and_resume_matches_an_uninterrupted_run(synthetic_root, tmp_path):
    """SIGKILL after ≥ 1 finished epoch at a random moment, resume with ``ckpt_path=last``: same weights and
    the same val / test figures as a run that was never interrupted.

    With ``conf/callbacks/default.yaml`` as it is: ``last.ckpt`` must be rewritten after every epoch.
    """
    # a copy of the scenes with one dirty label line (NaN), which the reader must skip and count
    data = tmp_path / "data"
    shutil.copytree(synthetic_root, data)
    dirty = sorted((data / "train").glob("*/*_grasps.txt"))[3]
    dirty.write_text(dirty.read_text() + "nan;10;0;20;10\n")
    # 10 train scenes at batch size 2: 5 steps an epoch
    args = [*TINY, *scenes(data), "data.batch_size=2", "trainer.max_epochs=4", "++trainer.limit_train_batches=5",
            "++trainer.limit_val_batches=1", "++trainer.limit_test_batches=1"]

    reference_dir, killed_dir = tmp_path / "reference", tmp_path / "killed"
    reference = run_train([*args, f"hydra.run.dir={reference_dir}"], tmp_path)
    assert reference.returncode == 0, reference.stderr[-3000:]
    final = torch.load(reference_dir / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)
    assert final["global_step"] == 4 * 5, (
        f"last.ckpt of a finished 4-epoch run holds step {final['global_step']}, not 20: it is not rewritten "
        "every epoch")

    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    last = killed_dir / "checkpoints" / "last.ckpt"
    process = subprocess.Popen(cli([*args, f"hydra.run.dir={killed_dir}"], tmp_path), cwd=tmp_path, env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 600
        while not last.is_file() and process.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        # somewhere in epoch 1 (or 2): an epoch is 5 tiny steps, so a longer wait would let a fast machine
        # finish all 4 epochs before the kill
        time.sleep(random.Random().uniform(0.0, 0.3))
        process.send_signal(signal.SIGKILL)
        rc = process.wait(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert rc == -signal.SIGKILL, "the run ended before it could be killed: give it more steps"
    assert not (killed_dir / "metrics.json").exists()
    killed_at = torch.load(last, map_location="cpu", weights_only=True)
    assert 1 <= killed_at["epoch"] + 1 < 4  # at least one epoch saved, not all

    refused = run_train([*args, f"hydra.run.dir={killed_dir}"], tmp_path)  # no ckpt_path: must not overwrite
    assert refused.returncode == 2 and "interrupted run; pass ckpt_path=last" in refused.stderr
    resumed = run_train([*args, f"hydra.run.dir={killed_dir}", "ckpt_path=last"], tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-3000:]

    expected = json.loads((reference_dir / "metrics.json").read_text())
    got = json.loads((killed_dir / "metrics.json").read_text())
    for part in ("val", "test"):
        assert got[part] == pytest.approx(expected[part], rel=1e-5, abs=1e-6), part
    assert Path(got["checkpoint"]).name == Path(expected["checkpoint"]).name  # same epoch selected on val
    ref_weights, got_weights = state_dict(reference_dir / "checkpoints" / "last.ckpt"), state_dict(last)
    assert ref_weights.keys() == got_weights.keys()
    for key in ref_weights:
        assert torch.allclose(ref_weights[key], got_weights[key], rtol=1e-5, atol=1e-6), key
    assert torch.load(last, weights_only=True)["global_step"] == 4 * 5
    assert "1 grasps dropped (NaN)" in (killed_dir / "train.log").read_text()  # the dirty line: a counted skip


def test_multirun_goes_on_after_a_failing_job(synthetic_root, tmp_path):
    """``-m data.output_size=30,64``: job 0 fails its config check, job 1 still trains; job 0's metrics.json
    records the failure."""
    sweep = tmp_path / "sweep"
    result = run_train(["-m", *TINY, *scenes(synthetic_root), "trainer.max_epochs=1",
                        "++trainer.limit_train_batches=1", "++trainer.limit_val_batches=1",
                        "++trainer.limit_test_batches=1", "data.output_size=30,64", f"hydra.sweep.dir={sweep}"],
                       tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    failed = json.loads((sweep / "0" / "metrics.json").read_text())
    assert failed["failed"] is True and failed["error"].startswith("ConfigError: data.output_size=30")
    assert "data.output_size=30" in failed["overrides"] and failed["commit"]
    assert "effgrasp-train: error: data.output_size=30" in result.stderr
    assert "Traceback" in (sweep / "0" / "train.log").read_text()  # the traceback is logged
    done = json.loads((sweep / "1" / "metrics.json").read_text())
    assert "failed" not in done and 0.0 <= done["val"]["acc"] <= 1.0 and "data.output_size=64" in done["overrides"]

    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    from experiments.tables import build_table

    table = build_table("cornell", [sweep])
    assert [job.name for job in table.failed] == ["sweep/0"]
    markdown = table.markdown()
    assert "Failed runs (1):" in markdown and "data.output_size=30" in markdown and "failed: ConfigError" in markdown
    assert "| 30 | RGB-D | — | 98.9 | 0 + 1 failed |" in markdown  # the failed setting keeps its row


def test_ddp_two_cpu_processes_match_one_process(synthetic_root, tmp_path):
    """DDP (gloo, 2 CPU processes) validates the val part exactly as one process does on the same weights:
    the metric's and the losses' states are sum-reduced (`GraspSuccessRate`, `torchmetrics.MeanMetric`
    weighted by batch size) and `DistributedEpochSampler` gives every val sample to exactly one rank, also
    when the part (5 samples) does not divide by the number of processes."""
    run_dir = tmp_path / "ddp"
    # A lenient metric (any angle, IoU > 0.002) so that acc is in (0, 1) and its comparison says something:
    # the net is barely trained, its rectangles are slivers (IoU > 0: 5/5 correct, IoU > 0.01: 0/5).
    common = [*scenes(synthetic_root), "data.val_fraction=0.4", "module.threshold=-10",
              "module.iou_threshold=0.002", "module.angle_threshold_deg=90"]
    result = run_train([*TINY, *common, "trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2",
                        "trainer.sync_batchnorm=false",
                        "trainer.max_epochs=1", "++trainer.limit_train_batches=2", "++trainer.limit_test_batches=1",
                        f"hydra.run.dir={run_dir}"], tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    ddp = json.loads((run_dir / "metrics.json").read_text())
    # 5 val samples (ceil(0.4 · 12)): ranks take 3 and 2 (Lightning's own wrapper would pad rank 1 with a
    # repeated sample), in batches of 3 and 2 where one process has batches of 4 and 1
    assert ddp["n"]["val"] == 5
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    single = subprocess.run([sys.executable, "-m", "effgrasp.eval", "data=synthetic", *common[:2],
                             f"ckpt_path={ddp['checkpoint']}", "split=val", "data.batch_size=4",
                             "trainer.enable_progress_bar=false", f"hydra.run.dir={tmp_path / 'single'}"],
                            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert single.returncode == 0, single.stderr[-3000:]
    one = json.loads((tmp_path / "single" / "metrics.json").read_text())
    assert one["n"]["val"] == ddp["n"]["val"]
    assert one["val"]["acc"] == pytest.approx(ddp["val"]["acc"], abs=1e-6)
    assert one["val"]["acc_topk"] == pytest.approx(ddp["val"]["acc_topk"], abs=1e-6)
    # the sample-weighted mean: unequal ranks (3 + 2) give the 1-process figure, not the mean of rank means
    assert one["val"]["loss"] == pytest.approx(ddp["val"]["loss"], rel=1e-5)
    assert 0 < ddp["val"]["acc_topk"] < 1 or 0 < ddp["val"]["acc"] < 1, "vacuous: choose another metric threshold"
