"""Shared pytest fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def data_root() -> Path:
    """Root of the real dataset samples: ``$EFFGRASP_DATA``, default ``<repo>/../shared/data``.

    Holds ``cornell/`` and ``jacquard/`` laid out as the datasets are distributed.  Tests that use it are
    skipped (with the path in the reason) when the folder is absent, as in a fresh clone.
    """
    root = Path(os.environ.get("EFFGRASP_DATA", REPO.parent / "shared" / "data"))
    if not root.is_dir():
        pytest.skip(f"real dataset samples not found at {root} (set EFFGRASP_DATA to their folder)")
    return root


# Generated scenes: what every test that is not about the real files' format runs on (no ../shared needed).
SYNTH_SCENES = {"train": 12, "test": 6}
SYNTH_RES = 128


@pytest.fixture(scope="session")
def synthetic_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Small synthetic dataset made by `effgrasp.synth.generate_scenes` (pybullet, Jacquard's on-disk format,
    read by ``data=synthetic`` / `JacquardDataset`): ``<root>/train`` holds ``SYNTH_SCENES["train"]`` scenes
    of the train object family (seed 0), ``<root>/test`` ``SYNTH_SCENES["test"]`` scenes of the unseen test
    family (seed 1), ``SYNTH_RES`` px square, one image per scene. About 2 s on one CPU core; generated once
    per session. Tests that damage files copy scenes out of it first: it is shared.
    """
    from effgrasp.synth.generate import generate_scenes

    root = tmp_path_factory.mktemp("synthetic")
    for (objects, scenes), seed in zip(SYNTH_SCENES.items(), (0, 1), strict=True):
        generate_scenes(root / objects, scenes, res=SYNTH_RES, seed=seed, objects=objects, progress=False)
    return root



@pytest.fixture(scope="session", autouse=True)
def one_intra_op_thread():
    """Tests run tiny nets: one intra-op thread beats two on this 2-core CPU (about 8x when the other core is
    busy), and keeps the suite's time stable. Subprocess CLIs keep torch's default."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
