"""The shipped weights (weights/*.ckpt): at most two files of at most 10 MB, each described by the model card,
loadable with ``weights_only=True`` and usable by the detector and by ``init_from`` right after install."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from effgrasp.config import load_checkpoint
from effgrasp.detector import GraspDetector
from effgrasp.finetune import load_net_weights
from effgrasp.geometry import grasps_to_polygons

WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
FILES = sorted(WEIGHTS.glob("*.ckpt"))


def test_at_most_two_small_files_each_in_the_card():
    assert len(FILES) <= 2
    card = (WEIGHTS / "README.md").read_text() if FILES else ""
    for path in FILES:
        assert path.stat().st_size <= 10 * 2**20, path
        assert f"`{path.name}`" in card, f"{path.name} is not described in weights/README.md"


# For each shipped file, a real shared image on which its model card reports a correct top-1 grasp (the
# card's tables: effgrasp_lite-d.ckpt 20/50 zero-shot on the shared Cornell images, pcd0100 among them;
# effgrasp_lite-rgbd-cornell.ckpt 3/3 on its held-out Cornell object, pcd0126-0128: pcd0127 among them).
CARD_IMAGES = {
    "effgrasp_lite-d.ckpt": ("cornell", "cornell/01/pcd0100"),
    "effgrasp_lite-rgbd-cornell.ckpt": ("cornell", "cornell/01/pcd0127"),
}


def card_image(data_root: Path, kind: str, stem: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(rgb, depth metres, ground-truth polygons (N, 4, 2))`` of a shared dataset image, by its stem."""
    from effgrasp.data.files import read_depth_tiff, read_rgb
    from effgrasp.data.jacquard import jacquard_polygons
    from effgrasp.data.labels import read_cornell_rectangles, read_jacquard_grasps

    base = data_root / stem
    if kind == "cornell":
        return (read_rgb(Path(f"{base}r.png")), read_depth_tiff(Path(f"{base}d.tiff")),
                read_cornell_rectangles(Path(f"{base}cpos.txt"))[0])
    return (read_rgb(Path(f"{base}RGB.png")), read_depth_tiff(Path(f"{base}perfect_depth.tiff")),
            jacquard_polygons(read_jacquard_grasps(Path(f"{base}grasps.txt"))[0]))


def rectangle_match(grasp, polygons: np.ndarray) -> bool:
    """The rectangle metric with shapely's IoU (an oracle independent of effgrasp.metrics): some ground-truth
    rectangle within 30° of the grasp's angle (mod 180°) overlaps it with IoU > 0.25."""
    import shapely

    mine = shapely.Polygon(grasps_to_polygons(torch.tensor(
        [[grasp.cx, grasp.cy, grasp.angle, grasp.length_px, grasp.jaw_px]], dtype=torch.float64))[0].numpy())
    for polygon in polygons:
        (x0, y0), (x1, y1) = polygon[0], polygon[1]  # p0 -> p1 runs along the opening
        truth = math.atan2(-(y1 - y0), x1 - x0)
        off = abs((grasp.angle - truth + math.pi / 2) % math.pi - math.pi / 2)
        other = shapely.Polygon(polygon)
        if off < math.radians(30) and mine.intersection(other).area / mine.union(other).area > 0.25:
            return True
    return False


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_shipped_checkpoint_finds_the_grasp_its_card_reports(path, data_root):
    assert path.name in CARD_IMAGES, f"{path.name}: name a real image its card reports a correct grasp on"
    net, info = load_checkpoint(path)
    assert {"model", "data", "module", "representation"} <= set(info)
    rgb, depth, polygons = card_image(data_root, *CARD_IMAGES[path.name])
    grasps = GraspDetector.from_checkpoint(path).detect(rgb=rgb, depth=depth, k=1)
    assert len(grasps) == 1, "no grasp found"
    assert rectangle_match(grasps[0], polygons), grasps[0]
    # the oracle can fail: the same grasp moved to the image's corner (bare table) does not match
    assert not rectangle_match(dataclasses.replace(grasps[0], cx=20.0, cy=20.0), polygons)


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_shipped_checkpoint_starts_a_finetune(path):
    from hydra.utils import instantiate

    _, info = load_checkpoint(path)
    fresh = instantiate(info["model"])
    load_net_weights(fresh, path)
    reference, _ = load_checkpoint(path)
    for (name, a), b in zip(fresh.state_dict().items(), reference.state_dict().values(), strict=True):
        assert (a == b).all(), name
