"""The shipped weights (weights/*.ckpt): at most two files of at most 10 MB, each described by the model card,
loadable with ``weights_only=True`` and usable by the detector and by ``init_from`` right after install."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from effgrasp.config import load_checkpoint
from effgrasp.detector import GraspDetector
from effgrasp.finetune import load_net_weights

WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
FILES = sorted(WEIGHTS.glob("*.ckpt"))


def test_at_most_two_small_files_each_in_the_card():
    assert len(FILES) <= 2
    card = (WEIGHTS / "README.md").read_text() if FILES else ""
    for path in FILES:
        assert path.stat().st_size <= 10 * 2**20, path
        assert f"`{path.name}`" in card, f"{path.name} is not described in weights/README.md"


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_shipped_checkpoint_loads_and_detects(path):
    net, info = load_checkpoint(path)
    assert {"model", "data", "module", "representation"} <= set(info)
    detector = GraspDetector.from_checkpoint(path)
    rng = np.random.default_rng(0)
    depth = np.full((240, 320), 0.6, np.float32)
    depth[100:140, 120:220] = 0.56  # a 4 cm high bar on the table
    rgb = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
    grasps = detector.detect(rgb=rgb, depth=depth, k=3,
                             intrinsics={"fx": 300.0, "fy": 300.0, "cx": 159.5, "cy": 119.5})
    assert all(np.isfinite(g.position_m).all() for g in grasps)


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_shipped_checkpoint_starts_a_finetune(path):
    from hydra.utils import instantiate

    _, info = load_checkpoint(path)
    fresh = instantiate(info["model"])
    load_net_weights(fresh, path)
    reference, _ = load_checkpoint(path)
    for (name, a), b in zip(fresh.state_dict().items(), reference.state_dict().values(), strict=True):
        assert (a == b).all(), name
