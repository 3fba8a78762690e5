"""Every config group composes and instantiates; the overrides the README promises work as written."""

from __future__ import annotations

import lightning as L
import pytest
import torch
from compose import CONF_DIR, compose_config
from hydra.utils import instantiate
from omegaconf import OmegaConf

from effgrasp.config import modality_channels


def group_options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


def test_train_config_composes_with_defaults(tmp_path):
    cfg = compose_config("train", output_dir=tmp_path)
    OmegaConf.resolve(cfg)
    assert cfg.model.in_channels == 4
    assert cfg.module.max_width_px == cfg.representation.max_width_px
    assert cfg.data.batch_size == 8 and cfg.module.optimizer.lr == pytest.approx(1e-3)


@pytest.mark.parametrize("model", group_options("model"))
@pytest.mark.parametrize("modality", ["d", "rgb", "rgbd"])
def test_every_model_instantiates_for_every_modality(tmp_path, model, modality):
    cfg = compose_config("train", [f"model={model}", f"data.modality={modality}"], tmp_path)
    net = instantiate(cfg.model)
    maps = net(torch.zeros(1, modality_channels(modality), 32, 32))
    assert set(maps) == {"q", "cos", "sin", "width"}
    assert all(m.shape == (1, 1, 32, 32) for m in maps.values())


@pytest.mark.parametrize("representation", group_options("representation"))
def test_every_representation_instantiates(tmp_path, representation):
    cfg = compose_config("train", [f"representation={representation}", "representation.max_width_px=120"], tmp_path)
    encoder = instantiate(cfg.representation)
    maps = encoder(torch.tensor([[[10.0, 10.0], [30.0, 10.0], [30.0, 20.0], [10.0, 20.0]]]), (40, 40))
    assert maps["q"].shape == (40, 40) and float(maps["q"].max()) > 0.5
    assert cfg.module.max_width_px == 120


def test_gaussian_scale_factor_override(tmp_path):
    cfg = compose_config("train", ["representation.T=4", "representation.sigma=relative"], tmp_path)
    encoder = instantiate(cfg.representation)
    assert encoder.T == 4 and encoder.sigma == "relative"


@pytest.mark.parametrize("trainer", group_options("trainer"))
def test_every_trainer_config_composes(tmp_path, trainer):
    cfg = compose_config("train", [f"trainer={trainer}", "trainer.max_epochs=3"], tmp_path)
    if trainer == "cpu":
        built = instantiate(cfg.trainer, logger=False)
        assert isinstance(built, L.Trainer) and built.max_epochs == 3
    if trainer == "ddp":
        assert cfg.trainer.strategy == "ddp"


@pytest.mark.parametrize("logger", group_options("logger"))
def test_every_logger_instantiates(tmp_path, logger, monkeypatch):
    monkeypatch.delenv("WANDB_MODE", raising=False)
    cfg = compose_config("train", [f"logger={logger}"], tmp_path)
    if logger == "wandb":
        assert cfg.logger.wandb.mode == "offline"
        pytest.importorskip("wandb")
    loggers = [instantiate(node) for node in cfg.logger.values()]
    assert loggers and all(str(tmp_path) in str(lg.save_dir) for lg in loggers)


def test_callbacks_instantiate(tmp_path):
    cfg = compose_config("train", [], tmp_path)
    callbacks = [instantiate(node) for node in cfg.callbacks.values()]
    best, last = (c for c in callbacks if isinstance(c, L.pytorch.callbacks.ModelCheckpoint))
    assert best.monitor == "val/select" and best.mode == "max" and best.save_top_k == 1
    assert last.monitor is None and last.filename == "last" and not last._enable_version_counter


def test_module_instantiates_with_net(tmp_path):
    cfg = compose_config("train", ["model=ggcnn2", "data.modality=d"], tmp_path)
    module = instantiate(cfg.module, net=instantiate(cfg.model))
    optimizer = module.configure_optimizers()
    assert isinstance(optimizer, torch.optim.Adam)


@pytest.mark.parametrize("data", group_options("data"))
def test_every_data_config_has_the_documented_overrides(tmp_path, data):
    overrides = [f"data={data}", "data.root=/some/where", "data.batch_size=2", "data.modality=d",
                 "data.split=object", "data.fold=3", "seed=7", "++trainer.limit_train_batches=2"]
    cfg = compose_config("train", overrides, tmp_path)
    datamodule = instantiate(cfg.data, representation=instantiate(cfg.representation))
    # the overrides reach the objects built from them: the reader looks in data.root, the net takes 1 channel
    assert (datamodule.batch_size, datamodule.fold, datamodule.split, datamodule.seed) == (2, 3, "object", 7)
    assert instantiate(cfg.model).forward(torch.zeros(1, 1, 32, 32))["q"].shape == (1, 1, 32, 32)
    with pytest.raises(Exception, match="/some/where"):
        datamodule.setup("fit")


@pytest.mark.parametrize("name", ["eval", "predict", "export"])
def test_other_entry_configs_compose(tmp_path, name):
    cfg = compose_config(name, ["ckpt_path=x.ckpt", *(["out=x.onnx"] if name == "export" else [])], tmp_path)
    assert cfg.ckpt_path == "x.ckpt" and OmegaConf.missing_keys(cfg) == set()


def test_eval_logger_is_off_by_default_and_selectable(tmp_path):
    """``effgrasp-eval`` logs nowhere unless ``logger=…`` is given, and then it builds that logger."""
    from effgrasp.runs import instantiate_group

    assert instantiate_group(compose_config("eval", ["ckpt_path=x.ckpt"], tmp_path).get("logger")) == []
    loggers = instantiate_group(compose_config("eval", ["ckpt_path=x.ckpt", "logger=csv"], tmp_path).logger)
    assert [type(lg).__name__ for lg in loggers] == ["CSVLogger"]
