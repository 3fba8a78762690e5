"""`effgrasp.checks` rules that need the data: the crop side against the images (bug 3 of issue 21)."""

from __future__ import annotations

from pathlib import Path

import pytest
from compose import compose_config
from hydra.utils import instantiate

from effgrasp.checks import check_crop_size
from effgrasp.errors import ConfigError
from effgrasp.train import train

TINY = ["data=synthetic", "data.test_root=null", "model=effgrasp_lite", "data.output_size=48", "data.batch_size=4",
        "trainer.max_epochs=1", "++trainer.limit_train_batches=1", "++trainer.limit_val_batches=1", "test=false",
        "~callbacks.progress_bar", "trainer.enable_model_summary=false", "trainer.precision=32"]


@pytest.mark.parametrize("augment", [True, False], ids=["train path (augment)", "eval path"])
def test_crop_larger_than_the_images_is_one_config_error(synthetic_root: Path, tmp_path: Path, augment: bool) -> None:
    """One rule for both paths (the train path used to raise albumentations' CropSizeError, the eval path
    padded): a crop side above the images' shorter side (128 px here) is refused before any epoch."""
    cfg = compose_config("train", [*TINY, f"data.root={synthetic_root / 'train'}", "+data.dataset.crop_size=200",
                                   f"data.augment={str(augment).lower()}"], tmp_path)
    with pytest.raises(ConfigError, match=r"data.dataset.crop_size=200: larger than the shorter side \(128 px\) "
                                          r"of .*_RGB.png \(128x128\)") as caught:
        train(cfg)
    assert "\n" not in str(caught.value)
    assert not (tmp_path / "checkpoints").exists()


def test_crop_up_to_the_shorter_side_passes(synthetic_root: Path, tmp_path: Path) -> None:
    for crop in ("128", "96", "null"):
        cfg = compose_config("train", [*TINY, f"data.root={synthetic_root / 'train'}", f"+data.dataset.crop_size={crop}"],
                             tmp_path)
        check_crop_size(instantiate(cfg.data, representation=None))
