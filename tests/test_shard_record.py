"""A shard folder's record (issue 39, item 3): every setting that changes a stored sample or its id — the reader,
the canvas (output size, crop, crop size, resolution), the depth file and Cornell's ``run_threshold`` (its object
ids, so its object-wise folds) — is recorded by ``effgrasp-shard`` and compared with the data config that reads
the folder (a one-line `ConfigError` naming the setting) and with a later build into it (a `DatasetError`)."""

from __future__ import annotations

import functools
import json
import shutil
from pathlib import Path

import pytest

from effgrasp.data import DatasetError
from effgrasp.data.cornell import CornellDataset
from effgrasp.data.datamodule import GraspDataModule
from effgrasp.data.jacquard import JacquardDataset
from effgrasp.data.shard_record import MANIFEST
from effgrasp.data.shards import write_shards
from effgrasp.errors import ConfigError


def cornell(root: Path, threshold: float) -> CornellDataset:
    return CornellDataset(root, output_size=32, modality="rgbd", augment=True, cache=None, run_threshold=threshold)


def module(factory: functools.partial, shards: Path, **extra) -> GraspDataModule:  # noqa: ANN003
    return GraspDataModule(factory, root="unused", modality="rgbd", output_size=32, split="object", shards=str(shards),
                           **extra)


def test_cornells_run_threshold_is_recorded_and_compared(data_root: Path, tmp_path: Path) -> None:
    """Shards of the Cornell samples with the object runs of threshold 0.6 (9 objects; 0.3 gives 41): a data
    config asking for 0.3 is refused at once, naming run_threshold (before: read with 0.6's folds, silently);
    0.6 reads the file readers' object-wise folds; a build of 0.3 into the folder is refused.  With the archive's
    ``z.txt`` the ids are its own, the threshold is not used: recorded as null and any threshold reads."""
    source = data_root / "cornell"
    runs, finer = cornell(source, 0.6), cornell(source, 0.3)
    assert len(set(runs.groups)) == 9 and len(set(finer.groups)) == 41
    out = tmp_path / "shards"
    write_shards({"root": runs}, out, num_workers=1, progress=False)
    assert json.loads((out / MANIFEST).read_text())["settings"]["run_threshold"] == 0.6
    with pytest.raises(ConfigError, match=r"written with run_threshold=0\.6, but the data config asks for "
                                          r"run_threshold=0\.3"):
        module(functools.partial(CornellDataset, run_threshold=0.3), out).indices  # noqa: B018
    files = GraspDataModule(functools.partial(CornellDataset), root=source, modality="rgbd", output_size=32,
                            split="object", cache=None).indices
    assert module(functools.partial(CornellDataset), out).indices == files  # 0.6, the default
    with pytest.raises(DatasetError, match=r"settings\.run_threshold: 0\.6 vs 0\.3"):
        write_shards({"root": finer}, out, num_workers=1, progress=False)

    mapped = tmp_path / "mapped"  # ten of the images, with a z.txt of two objects (five frames each)
    (mapped / "01").mkdir(parents=True)
    for path in (source / "01").glob("pcd010[0-9]*"):
        shutil.copy(path, mapped / "01" / path.name)
    (mapped / "01" / "z.txt").write_text("".join(f"{n} obj{(n - 100) // 5} thing\n" for n in range(100, 110)))
    write_shards({"root": cornell(mapped, 0.6)}, tmp_path / "mapped_shards", num_workers=1, progress=False)
    assert json.loads((tmp_path / "mapped_shards" / MANIFEST).read_text())["settings"]["run_threshold"] is None
    read = module(functools.partial(CornellDataset, run_threshold=0.3), tmp_path / "mapped_shards")
    assert len(read.shard_set) == 10 and len(set(read.shard_set.groups())) == 2  # runs: 1 at 0.6, 8 at 0.3


def test_the_canvas_resolution_is_compared_with_the_data_configs(synthetic_root: Path, tmp_path: Path) -> None:
    """Shards whose canvases were made at resolution 0.5 (the recorded setting; the readers of a data config
    make theirs at 1, the transform's default) are refused by a data config, naming resolution (before: read at
    0.5, silently other samples than the file readers')."""
    reader = JacquardDataset(synthetic_root / "test", output_size=32, modality="rgbd", augment=True, cache=None)
    reader.transform.resolution = 0.5
    write_shards({"root": reader}, tmp_path / "half", num_workers=1, progress=False)
    assert json.loads((tmp_path / "half" / MANIFEST).read_text())["settings"]["resolution"] == 0.5
    with pytest.raises(ConfigError, match=r"written with resolution=0\.5, but the data config asks for "
                                          r"resolution=1\.0"):
        module(functools.partial(JacquardDataset), tmp_path / "half").indices  # noqa: B018
