"""Shards (`effgrasp.data.shards`, ``effgrasp-shard``, ``data.shards=DIR``): items equal the file readers', splits
come from the stored object ids, the folder's record refuses other settings and resumes a build, DDP ranks read
disjoint parts, a mid-epoch kill resumes without replaying or skipping, and a loader's memory does not grow
with the number of samples.  Everything runs on generated scenes (no ../shared needed)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from effgrasp.data import DatasetError
from effgrasp.data.datamodule import GraspDataModule
from effgrasp.data.jacquard import JacquardDataset
from effgrasp.data.shard_record import MANIFEST
from effgrasp.data.shards import ShardDataset, decode_depth, encode_depth, write_shards
from effgrasp.data.transforms import SampleTransform
from effgrasp.errors import ConfigError
from effgrasp.representation import GaussianEncoder

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def scenes_1024(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """6 + 2 generated scenes of 1024 x 1024 (the full datasets' source size): ``train/`` and ``test/``."""
    from effgrasp.synth.generate import generate_scenes

    root = tmp_path_factory.mktemp("scenes1024")
    generate_scenes(root / "train", 6, res=1024, seed=0, objects="train", progress=False)
    generate_scenes(root / "test", 2, res=1024, seed=1, objects="test", progress=False)
    return root


@pytest.fixture(scope="module")
def shards_1024(scenes_1024: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("shards1024") / "shards"
    readers = {part: JacquardDataset(scenes_1024 / folder, output_size=300, modality="rgbd", augment=True, cache=None)
               for part, folder in (("root", "train"), ("test_root", "test"))}
    write_shards(readers, out, num_workers=2, progress=False)
    return out


def test_stored_depth_keeps_float16_precision_around_its_median() -> None:
    """float16 of depth - median: at most 2^-11 |depth - median| off (11 significant bits), so under 0.25 mm
    within 0.5 m of the median; a flat table-top view (0.55-0.70 m) comes back within 0.04 mm."""
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.55, 0.70, (300, 300)).astype(np.float32)
    depth[:40] = rng.uniform(0.2, 1.9, (40, 300))  # a wall and a far floor
    stored, offset = encode_depth(depth)
    assert stored.dtype == np.float16 and offset == np.float32(np.median(depth))
    error = np.abs(decode_depth(stored, offset) - depth)
    relative = np.abs(depth - offset)
    assert np.all(error <= 2.0**-11 * relative + 1e-7)
    assert error[40:].max() < 4e-5 and error.max() < 7e-4


def test_decoded_depth_is_numpys_float16_widening_exactly() -> None:
    """The fast (torch) widening gives NumPy's float32 bit for bit, for writable and read-only arrays alike,
    including subnormals, infinities and NaN (a read-only one takes NumPy's own path, without a warning)."""
    rng = np.random.default_rng(1)
    stored = rng.normal(0, 0.3, (300, 300)).astype(np.float16)
    stored[0, :4] = [np.inf, -np.inf, np.nan, np.float16(6e-8)]
    offset = np.float32(0.6234)
    oracle = stored.astype(np.float32) + offset
    fast = decode_depth(stored, offset)
    np.testing.assert_array_equal(fast.view(np.uint32)[1:], oracle.view(np.uint32)[1:])
    np.testing.assert_array_equal(fast, oracle)  # NaN where NaN
    frozen = stored.copy()
    frozen.flags.writeable = False
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_array_equal(decode_depth(frozen, offset), oracle)
    assert fast.dtype == np.float32 and fast.flags.writeable


def test_shard_items_equal_the_file_readers_on_1024_scenes(scenes_1024: Path, shards_1024: Path) -> None:
    """Item for item (same seed, epoch, index), 1024² sources at 300²: targets and polygons identical; the network
    input within 3e-5 on the train path (float16 depth; rgb canvases identical) and within 1.1/255 on the eval
    path (the canvas's area resize instead of the eval warp: one rgb level and the shift it gives the image's
    mean, which the rgb normalisation subtracts; < 0.5 mm of depth)."""
    assert json.loads((shards_1024 / MANIFEST).read_text())["parts"]["root"]["samples"] == 6
    worst: dict[str, float] = {}
    for augment in (True, False):
        reader = JacquardDataset(scenes_1024 / "train", output_size=300, modality="rgbd", augment=augment, cache=None)
        transform = SampleTransform(300, None, "center", augment, seed=0)
        shard = ShardDataset(shards_1024 / "root", range(len(reader)), transform, GaussianEncoder(), "rgbd", "mean",
                             augment)
        for epoch in (0, 3):
            for index in range(len(reader)):
                expected = reader[(epoch, index)]
                got = shard.item(super(ShardDataset, shard).__getitem__(index), epoch)
                for name in ("q", "cos", "sin", "width", "polygons", "matrix"):
                    torch.testing.assert_close(got[name], expected[name], rtol=0, atol=0)
                assert (got["index"], got["path"], got["object_id"]) == (expected["index"], expected["path"],
                                                                         expected["object_id"])
                key = "train" if augment else "eval"
                worst[key] = max(worst.get(key, 0.0), float((got["image"] - expected["image"]).abs().max()))
    assert worst["train"] <= 3e-5 and worst["eval"] <= 1.1 / 255, worst


def test_folds_come_from_the_stored_object_ids_without_the_source_files(synthetic_root: Path,
                                                                        tmp_path: Path) -> None:
    """``data.shards`` gives the parts the file readers give (object-wise folds), reading no source file: the
    scenes are moved away after sharding."""
    import functools

    scenes = tmp_path / "scenes"
    shutil.copytree(synthetic_root, scenes)
    readers = {"root": JacquardDataset(scenes / "train", output_size=64, modality="rgbd", augment=True,
                                       cache=None)}
    write_shards(readers, tmp_path / "shards", num_workers=1, progress=False)
    factory = functools.partial(JacquardDataset, depth="perfect")
    common = dict(dataset=factory, root=scenes / "train", modality="rgbd", output_size=64, split="object",
                  n_folds=3, batch_size=4)
    files = {fold: GraspDataModule(fold=fold, **common).indices for fold in range(3)}
    shutil.move(scenes, tmp_path / "elsewhere")
    for fold in range(3):
        module = GraspDataModule(fold=fold, shards=str(tmp_path / "shards"), **common)
        assert module.indices == files[fold]
        seen = [i for batch in module.loader("test") for i in batch["index"].tolist()]
        assert seen == files[fold]["test"]  # eval parts: in order, each once
        train = [i for batch in module.loader("train") for i in batch["index"].tolist()]
        assert sorted(train) == files[fold]["train"]
    with pytest.raises(ConfigError, match="output_size=64.*output_size=96"):
        GraspDataModule(**{**common, "output_size": 96}, shards=str(tmp_path / "shards")).indices  # noqa: B018


def test_shard_folder_refuses_other_settings_sources_and_foreign_folders(synthetic_root: Path,
                                                                         tmp_path: Path) -> None:
    """A second build of the same settings keeps the folder; other settings or a changed source file are one
    line naming the first difference; a folder effgrasp-shard did not write is never written into."""
    scenes = tmp_path / "scenes"
    shutil.copytree(synthetic_root / "test", scenes)

    def reader(size: int = 64) -> dict:
        return {"root": JacquardDataset(scenes, output_size=size, modality="rgbd", augment=True, cache=None)}

    out = tmp_path / "shards"
    write_shards(reader(), out, num_workers=1, progress=False)
    chunks = {p: p.stat().st_mtime_ns for p in (out / "root").glob("*.bin")}
    write_shards(reader(), out, num_workers=1, progress=False)  # complete: kept as it is
    assert {p: p.stat().st_mtime_ns for p in (out / "root").glob("*.bin")} == chunks
    with pytest.raises(DatasetError, match=r"settings\.output_size: 64 vs 96"):
        write_shards(reader(96), out, num_workers=1, progress=False)
    label = sorted(scenes.glob("*/*_grasps.txt"))[2]
    label.write_text(label.read_text() + "10;10;0;20;10\n")
    with pytest.raises(DatasetError, match=r"root sources: sample 2: .*grasps [0-9a-f]+.* recorded"):
        write_shards(reader(), out, num_workers=1, progress=False)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not empty and holds no effgrasp_shards.json"):
        write_shards(reader(), foreign, num_workers=1, progress=False)
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
    with pytest.raises(ConfigError, match=r"chunk_bytes=20kB: holds fewer than two samples of [0-9]+ kB"):
        write_shards(reader(), tmp_path / "small", num_workers=1, chunk_bytes="20kB", progress=False)


def test_an_interrupted_build_resumes(synthetic_root: Path, tmp_path: Path) -> None:
    """``effgrasp-shard`` killed (SIGKILL, the whole process group) after its first chunk, run again with another
    ``num_workers`` and ``chunk_bytes`` (another host's default): it finishes with the recorded ones (one line
    says so; litdata's checkpoints are per worker), and holds every sample once, equal to an uninterrupted
    build; the record keeps both."""
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    scenes = tmp_path / "scenes"
    for k in range(12):  # 144 samples in chunks of 2-3 samples: many checkpoints, enough left to kill it mid-way
        shutil.copytree(synthetic_root / "train", scenes / f"copy{k}")
    common = ["data=synthetic", f"data.root={scenes}", "data.test_root=null", "data.output_size=64", "num_workers=1",
              "chunk_bytes=100kB", "progress=false"]
    # the copies' scene folders nest one level deeper: the reader globs <root>/*/*_RGB.png
    flat = tmp_path / "flat"
    flat.mkdir()
    for k, folder in enumerate(sorted(scenes.glob("*/*"))):
        folder.rename(flat / f"{k:03d}_{folder.name}")
    common[1] = f"data.root={flat}"
    command = [sys.executable, "-m", "effgrasp.shard", *common]
    killed, reference = tmp_path / "killed", tmp_path / "reference"
    uninterrupted = subprocess.Popen([*command, f"out={reference}"], env=env, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True)  # side by side with the one killed
    process = subprocess.Popen([*command, f"out={killed}"], env=env, start_new_session=True,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 300
        checkpoints = killed / "root" / ".checkpoints"
        while process.poll() is None and time.time() < deadline and not list(checkpoints.glob("checkpoint-*.json")):
            time.sleep(0.05)
        os.killpg(process.pid, signal.SIGKILL)
        rc = process.wait(timeout=60)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert rc == -signal.SIGKILL, "the build finished before it could be killed"
    assert not json.loads((killed / MANIFEST).read_text())["parts"]["root"]["complete"]
    resumed = subprocess.run([*command, f"out={killed}", "num_workers=2", "chunk_bytes=300kB"], env=env,
                             capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert ("resuming with the recorded num_workers=1 and chunk_bytes=100kB (asked for 2 and 300kB)"
            in resumed.stdout + resumed.stderr), resumed.stdout[-3000:]
    assert json.loads((killed / MANIFEST).read_text())["build"] == {"num_workers": 1, "chunk_bytes": "100kB"}
    assert sorted(p.name for p in (killed / "root").glob("*.bin")) == sorted(
        p.name for p in (reference / "root").glob("*.bin"))  # the same chunks
    _, errors = uninterrupted.communicate(timeout=600)
    assert uninterrupted.returncode == 0, errors[-3000:]
    transform = SampleTransform(64, None, "center", False)
    items = []
    for folder in (killed, reference):
        dataset = ShardDataset(folder / "root", range(144), transform, GaussianEncoder(), "rgbd", "mean", False)
        items.append([dataset[i] for i in range(len(dataset))])
    assert [item["index"] for item in items[0]] == list(range(144))
    for got, expected in zip(*items, strict=True):
        torch.testing.assert_close(got["image"], expected["image"], rtol=0, atol=0)


DDP_SCRIPT = textwrap.dedent("""
    import functools, json, os, sys
    import torch.distributed as dist
    from effgrasp.data.datamodule import GraspDataModule
    from effgrasp.data.jacquard import JacquardDataset

    rank, shards, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=sys.argv[4])
    dist.init_process_group("gloo", rank=rank, world_size=2)
    module = GraspDataModule(functools.partial(JacquardDataset), root="unused", modality="rgbd", output_size=64,
                             split="image", n_folds=4, fold=1, val_fraction=0.3, batch_size=3, shards=shards)
    loaders = {part: module.loader(part) for part in ("train", "val", "test")}  # each iterated twice: 2 epochs
    seen = {part: [[i for b in loader for i in b["index"].tolist()] for _ in range(2)]
            for part, loader in loaders.items()}
    json.dump({"seen": seen, "indices": module.indices}, open(f"{out}/rank{rank}.json", "w"))
    dist.destroy_process_group()
""")


def test_ddp_ranks_read_disjoint_parts_that_cover_each_split(synthetic_root: Path, tmp_path: Path) -> None:
    """Two processes (gloo): litdata deals each part's chunks to the ranks; per epoch (two epochs) the ranks'
    samples are disjoint and together the whole part (train: 6 samples, an even share each), no sample twice;
    val / test (odd sizes) are read whole, each sample by exactly one rank."""
    import socket

    write_shards({"root": JacquardDataset(synthetic_root / "train", output_size=64, modality="rgbd", augment=True,
                                          cache=None)}, tmp_path / "shards", num_workers=1, chunk_bytes="100kB",
                 progress=False)
    (tmp_path / "ddp.py").write_text(DDP_SCRIPT)
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = str(probe.getsockname()[1])
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    ranks = [subprocess.Popen([sys.executable, str(tmp_path / "ddp.py"), str(rank), str(tmp_path / "shards"),
                               str(tmp_path), port], env=env, stderr=subprocess.PIPE, text=True) for rank in (0, 1)]
    for process in ranks:
        assert process.wait(timeout=300) == 0, process.stderr.read()[-3000:]
    results = [json.loads((tmp_path / f"rank{rank}.json").read_text()) for rank in (0, 1)]
    indices = results[0]["indices"]
    assert len(indices["train"]) == 6 and len(indices["val"]) == 3 and len(indices["test"]) == 3
    for part in ("train", "val", "test"):
        for epoch in range(2):
            a, b = (results[rank]["seen"][part][epoch] for rank in (0, 1))
            assert not set(a) & set(b) and len(set(a)) == len(a) and len(set(b)) == len(b), (part, epoch, a, b)
            assert sorted(a + b) == indices[part], (part, epoch)
    assert results[0]["seen"]["train"][0] != results[0]["seen"]["train"][1]  # reshuffled each epoch


PROBE = textwrap.dedent("""
    import json, os, signal
    import lightning as L

    class Record(L.Callback):
        '''Append (global step after the batch, epoch, indices) of every finished training batch to path.'''
        def __init__(self, path, kill_at=-1):
            self.path, self.kill_at = path, kill_at
        def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx):
            with open(self.path, "a") as f:
                f.write(json.dumps([trainer.global_step, trainer.current_epoch, batch["index"].tolist()]) + "\\n")
            if trainer.global_step == self.kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
""")


def test_a_run_killed_mid_epoch_resumes_without_replaying_or_skipping(synthetic_root: Path, tmp_path: Path) -> None:
    """Train from shards, ``last.ckpt`` every 2 steps (5 steps an epoch), SIGKILL after step 7 (mid-epoch 1, one
    step after the checkpoint at step 6), resume with ``ckpt_path=last``: the resumed run trains steps 7-10 on
    exactly the batches the uninterrupted run drew there (litdata's loader state in the checkpoint), so no
    sample is replayed or skipped, and ends with the same weights (with a persistent worker:
    `tests/test_shard_epochs.py`)."""
    write_shards({"root": JacquardDataset(synthetic_root / "train", output_size=64, modality="d", augment=True,
                                          cache=None)}, tmp_path / "shards", num_workers=1, progress=False)
    (tmp_path / "shard_probe.py").write_text(PROBE)
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "PYTHONPATH": os.pathsep.join(
        [str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    args = ["data=synthetic", f"data.root={synthetic_root / 'train'}", "data.test_root=null",
            f"data.shards={tmp_path / 'shards'}", "data.modality=d", "data.output_size=64", "data.batch_size=2",
            "data.val_fraction=0.09", "data.n_folds=12", "model=effgrasp_lite", "trainer.max_epochs=2",
            "~callbacks.progress_bar", "trainer.enable_progress_bar=false", "trainer.enable_model_summary=false",
            "logger=csv", "seed=3", "++callbacks.last_checkpoint.every_n_train_steps=2",
            "+callbacks.record._target_=shard_probe.Record", "test=false"]

    def start(name: str, *extra: str) -> subprocess.Popen:
        record = tmp_path / f"{name}.jsonl"
        log = tmp_path / f"{name}.{len(extra)}.log"
        with open(log, "w") as handle:  # the child keeps its own descriptor
            process = subprocess.Popen([sys.executable, "-m", "effgrasp.train", *args,
                                        f"+callbacks.record.path={record}", f"hydra.run.dir={tmp_path / name}",
                                        *extra], cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=handle)
        process.log = log
        return process

    def tail(process: subprocess.Popen) -> str:
        return process.log.read_text()[-3000:]

    def steps(name: str) -> list[list]:
        return [json.loads(line) for line in (tmp_path / f"{name}.jsonl").read_text().splitlines()]

    reference, killed = start("reference"), start("run", "+callbacks.record.kill_at=7")  # side by side
    assert reference.wait(timeout=600) == 0, tail(reference)
    assert killed.wait(timeout=600) == -signal.SIGKILL, tail(killed)
    expected = steps("reference")
    assert [step for step, _, _ in expected] == list(range(1, 11))  # 10 train samples, batch 2: 5 steps an epoch
    saved = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert saved["global_step"] == 6
    (tmp_path / "run.jsonl").unlink()
    resumed = start("run", "ckpt_path=last")
    assert resumed.wait(timeout=600) == 0, tail(resumed)
    assert steps("run") == expected[6:]  # steps 7-10: the same batches (epoch, indices), none repeated or left out
    final = [torch.load(tmp_path / name / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)
             for name in ("reference", "run")]
    assert final[0]["global_step"] == final[1]["global_step"] == 10
    for key, value in final[0]["state_dict"].items():
        torch.testing.assert_close(final[1]["state_dict"][key], value, rtol=1e-5, atol=1e-6)


MEMORY_SCRIPT = textwrap.dedent("""
    import functools, json, resource, sys
    from effgrasp.data.datamodule import GraspDataModule
    from effgrasp.data.jacquard import JacquardDataset

    shards = sys.argv[1]
    module = GraspDataModule(functools.partial(JacquardDataset), root="unused", modality="rgbd", output_size=32,
                             split="image", batch_size=8, shards=shards)
    seen = sum(len(b["index"]) for b in module.loader("train"))
    status = dict(line.split(":", 1) for line in open("/proc/self/status").read().splitlines() if ":" in line)
    kb = lambda name: int(status[name].split()[0])
    print(json.dumps({"seen": seen, "train": len(module.indices["train"]), "rss_anon_kb": kb("RssAnon"), "rss_kb": kb("VmRSS"),
                      "peak_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
""")


def test_a_loaders_memory_does_not_grow_with_the_number_of_samples(synthetic_root: Path, tmp_path: Path) -> None:
    """One epoch of the train loader over 200 and over 2,000 shard samples (the generated scenes repeated): the
    process's anonymous resident memory (what it holds: the chunks are memory-mapped files, which the page cache
    owns) differs by less than 10 %."""
    reader = JacquardDataset(synthetic_root / "train", output_size=32, modality="rgbd", augment=True, cache=None)
    base = list(reader.records)
    (tmp_path / "memory.py").write_text(MEMORY_SCRIPT)
    measuring = {}
    for count in (200, 2000):
        reader.records = [base[k % len(base)] for k in range(count)]
        write_shards({"root": reader}, tmp_path / f"s{count}", num_workers=2, chunk_bytes="4MB", progress=False)
        measuring[count] = subprocess.Popen(  # the 200-sample epoch runs while the 2,000 samples are written
            [sys.executable, str(tmp_path / "memory.py"), str(tmp_path / f"s{count}")], stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
    figures = {}
    for count, process in measuring.items():
        out, errors = process.communicate(timeout=600)
        assert process.returncode == 0, errors[-3000:]
        figures[count] = json.loads(out.strip().splitlines()[-1])
    assert all(figure["seen"] == figure["train"] for figure in figures.values())
    assert figures[200]["train"] > 100 and figures[2000]["train"] > 1000
    small, large = figures[200]["rss_anon_kb"], figures[2000]["rss_anon_kb"]
    assert abs(large - small) < 0.10 * small, figures


def test_the_paper_pipeline_runs_from_shards_of_1024_scenes(scenes_1024: Path, tmp_path: Path) -> None:
    """``effgrasp-shard data=jacquard`` of 1024² scenes, then the Jacquard table's sweep (``-m
    experiment=jacquard``: D / RGB / RGB-D from one shard folder) with ``data.shards``, ``effgrasp-eval`` of a
    job's checkpoint with ``data.shards`` (it reproduces the job's test figure) and the table builder."""
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}

    def run(*command: str) -> subprocess.CompletedProcess:
        done = subprocess.run([sys.executable, *command], cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=900)
        assert done.returncode == 0, done.stderr[-3000:]
        return done

    shards = tmp_path / "shards"
    sharded = run("-m", "effgrasp.shard", "data=jacquard", f"data.root={scenes_1024 / 'train'}",
                  "data.output_size=96", f"out={shards}", "num_workers=1", "progress=false")
    assert f"{shards / 'root'}: 6 samples" in sharded.stdout
    sweep = tmp_path / "sweep"
    run("-m", "effgrasp.train", "-m", "experiment=jacquard", "data.root=/not/read", f"data.shards={shards}",
        "data.output_size=96", "model=effgrasp_lite", "data.batch_size=2", "trainer.max_epochs=1",
        "~callbacks.progress_bar", "trainer.enable_progress_bar=false", "trainer.enable_model_summary=false",
        f"hydra.sweep.dir={sweep}")
    jobs = [json.loads((sweep / str(k) / "metrics.json").read_text()) for k in range(3)]
    modalities = [[o for o in job["overrides"] if o.startswith("data.modality=")] for job in jobs]
    assert modalities == [["data.modality=d"], ["data.modality=rgb"], ["data.modality=rgbd"]], modalities
    assert all(job["n"]["test"] >= 1 and job["n"]["train"] >= 1 and "failed" not in job for job in jobs)
    run("-m", "effgrasp.eval", f"ckpt_path={jobs[2]['checkpoint']}", "data=jacquard", "data.root=/not/read",
        f"data.shards={shards}", "split=test", "trainer.enable_progress_bar=false", f"hydra.run.dir={tmp_path / 'e'}")
    evaluated = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert evaluated["n"]["test"] == jobs[2]["n"]["test"]
    assert evaluated["test"]["acc"] == pytest.approx(jobs[2]["test"]["acc"], abs=1e-6)
    assert evaluated["test"]["loss"] == pytest.approx(jobs[2]["test"]["loss"], rel=1e-4)
    table = run("-m", "experiments.tables", "jacquard", str(sweep), "--out", str(tmp_path / "tables"))
    assert "RGB-D" in (tmp_path / "tables" / "jacquard.md").read_text(), table.stdout[-2000:]
