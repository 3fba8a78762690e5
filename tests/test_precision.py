"""The precision policy (effgrasp/precision.py), channels_last, and checkpoint selection with ties broken by val loss."""

from __future__ import annotations

import copy
import json

import lightning as L
import pytest
import torch
from compose import compose_config
from hydra.utils import instantiate
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.utils.data import DataLoader

from effgrasp import precision as policy
from effgrasp.checks import check_train_config
from effgrasp.data.datamodule import collate_grasps
from effgrasp.detector import GraspDetector
from effgrasp.errors import ConfigError
from effgrasp.models.baselines import GGCNN2
from effgrasp.module import GraspModule, selection_score


@pytest.fixture
def fresh_policy(monkeypatch):
    """`default_precision` with its per-process cache cleared before and after the test."""
    policy.default_precision.cache_clear()
    yield monkeypatch
    policy.default_precision.cache_clear()


@pytest.mark.parametrize("has_bf16, expected", [(True, "bf16-mixed"), (False, "32-true")])
def test_cpu_rule_follows_bf16_matrix_instructions(fresh_policy, has_bf16, expected):
    fresh_policy.setattr(policy, "cpu_has_bf16_matmul", lambda: has_bf16)
    assert policy.default_precision("cpu") == expected


@pytest.mark.parametrize("cuda, bf16, expected", [(True, True, "bf16-mixed"), (True, False, "16-mixed"),
                                                  (False, False, "16-mixed")])
def test_gpu_rule(fresh_policy, cuda, bf16, expected):
    fresh_policy.setattr(torch.cuda, "is_available", lambda: cuda)
    fresh_policy.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: bf16)
    assert policy.default_precision("gpu") == expected


def test_auto_rule_picks_the_gpu_rule_only_with_cuda(fresh_policy):
    fresh_policy.setattr(torch.cuda, "is_available", lambda: False)
    fresh_policy.setattr(policy, "cpu_has_bf16_matmul", lambda: False)
    assert policy.default_precision("auto") == "32-true"


def test_choice_is_logged_once(fresh_policy, caplog):
    fresh_policy.setattr(policy, "cpu_has_bf16_matmul", lambda: False)
    with caplog.at_level("INFO", logger="effgrasp.precision"):
        for _ in range(3):
            policy.default_precision("cpu")
    assert sum("precision 32-true" in r.getMessage() for r in caplog.records) == 1


def test_bf16_detection_matches_the_cpu_flags():
    """torch's detection agrees with /proc/cpuinfo (AVX512-BF16 or AMX-BF16 flags)."""
    assert policy.cpu_has_bf16_matmul() == cpuinfo_has_bf16_matmul()


def cpuinfo_has_bf16_matmul() -> bool:
    """The oracle of the CPU rule: /proc/cpuinfo lists AVX512-BF16 or AMX-BF16 (skip where there is none)."""
    try:
        flags = next(line for line in open("/proc/cpuinfo") if line.startswith("flags")).split()
    except (OSError, StopIteration):
        pytest.skip("no /proc/cpuinfo flags on this machine")
    return "avx512_bf16" in flags or "amx_bf16" in flags


def test_cpu_info_reads_the_first_processors_fields():
    """``cpu_info`` / ``cpu_model`` (the benchmarks' and scene manifests' machine fields) give the first
    ``model name`` and ``flags`` lines of /proc/cpuinfo, read here line by line as the oracle."""
    try:
        lines = open("/proc/cpuinfo").read().splitlines()
    except OSError:
        pytest.skip("no /proc/cpuinfo on this machine")
    first = {name: next((line.split(":", 1)[1].strip() for line in lines if line.startswith(name)), None)
             for name in ("model name", "flags", "cpu family")}
    info = policy.cpu_info()
    for name, value in first.items():
        assert info.get(name) == value, name
    if first["model name"]:
        assert policy.cpu_model() == first["model name"]


def cuda_has_bf16() -> bool:
    """The oracle of the GPU rule: a visible GPU of compute capability 8.0 or newer (Ampere on) has bf16."""
    return torch.cuda.is_available() and torch.cuda.get_device_capability(0) >= (8, 0)


def test_trainer_configs_resolve_to_the_hardware_and_overrides_win():
    """The configs' ``${precision:...}`` give what the hardware calls for — read from /proc/cpuinfo and the
    GPU's compute capability, not from the policy function — and a command-line value replaces them."""
    policy.default_precision.cache_clear()
    cpu_expected = "bf16-mixed" if cpuinfo_has_bf16_matmul() else "32-true"
    assert compose_config("train", ["data=synthetic"]).trainer.precision == cpu_expected
    assert compose_config("eval", ["ckpt_path=x"]).trainer.precision == cpu_expected
    assert compose_config("train", ["data=synthetic", "trainer.precision=32"]).trainer.precision == 32
    assert compose_config("train", ["data=synthetic", "trainer.precision=bf16-mixed"]).trainer.precision == "bf16-mixed"
    gpu_expected = "bf16-mixed" if cuda_has_bf16() else "16-mixed"
    assert compose_config("train", ["data=synthetic", "trainer=gpu"]).trainer.precision == gpu_expected
    ddp_expected = gpu_expected if torch.cuda.is_available() else cpu_expected
    assert compose_config("train", ["data=synthetic", "trainer=ddp"]).trainer.precision == ddp_expected
    policy.default_precision.cache_clear()


LIGHTNING_NAMES = ["bf16-mixed", "16-mixed", "32-true", "bf16-true", "16-true", "64-true", "bf16", "16", "32", "64",
                   16, 32, 64]
# tolerance of the maps against the fp32 eager net, by the precision the convolutions run in
ATOL = {"bf16": 6e-2, "16-": 1e-2, "32": 1e-5, "64": 1e-5}


@pytest.mark.parametrize("name", LIGHTNING_NAMES, ids=str)
def test_every_lightning_precision_runs_outside_lightning(name):
    """Lightning's own names (its aliases mapped as Lightning maps them) run through `run_net` and give fp32
    maps close to the fp32 eager net's."""
    from lightning.fabric.connector import _convert_precision_to_unified_args

    assert policy.canonical_precision(name) == _convert_precision_to_unified_args(name)
    torch.manual_seed(0)
    net = GGCNN2(in_channels=4).eval()
    x = torch.randn(2, 4, 32, 32)
    with torch.no_grad():
        reference = net(x)
        maps = policy.run_net(policy.prepare_net(copy.deepcopy(net), name), x, name)
    atol = next(value for key, value in ATOL.items() if policy.canonical_precision(name).startswith(key))
    for key, value in maps.items():
        assert value.dtype == torch.float32, key
        assert torch.allclose(value, reference[key].float(), atol=atol), (key, (value - reference[key]).abs().max())


@pytest.mark.parametrize("name", ["fp32", "bf16-trve", "half", "transformer-engine"])
def test_unknown_precision_is_a_one_line_config_error(name):
    with pytest.raises(ConfigError, match=f"precision='{name}': expected one of") as caught:
        policy.canonical_precision(name)
    assert "\n" not in str(caught.value)
    net = GGCNN2(in_channels=1).eval()
    with pytest.raises(ConfigError, match=f"precision='{name}'"):
        GraspDetector(net, {"data": {"modality": "d", "output_size": 32}}, precision=name)
    with pytest.raises(ConfigError, match=f"precision='{name}'"):
        policy.run_net(net, torch.zeros(1, 1, 32, 32), name)


def test_true_precision_needs_a_net_prepared_for_it():
    net = policy.prepare_net(GGCNN2(in_channels=1).eval())
    with pytest.raises(ConfigError, match="parameters are torch.float32, not torch.bfloat16"):
        policy.run_net(net, torch.zeros(1, 1, 32, 32), "bf16-true")


def test_train_config_checks_the_trainer_precision(tmp_path):
    """Every Lightning name passes (transformer-engine too: Lightning trains with it); a typo is one line."""
    for name in ("bf16-true", "16", "transformer-engine"):
        check_train_config(compose_config("train", ["data=synthetic", f"trainer.precision={name}"], tmp_path))
    with pytest.raises(ConfigError, match="trainer.precision='fp32' \\(str\\): expected one of bf16-mixed"):
        check_train_config(compose_config("train", ["data=synthetic", "trainer.precision=fp32"], tmp_path))


def test_autocast_dtypes():
    assert policy.autocast_dtype("bf16-mixed") is torch.bfloat16
    assert policy.autocast_dtype("16-mixed") is torch.float16
    assert policy.autocast_dtype(32) is None and policy.autocast_dtype("32-true") is None
    with pytest.raises(ConfigError, match="precision='fp8'"):
        policy.autocast_dtype("fp8")


@pytest.mark.parametrize("precision, atol", [("32-true", 1e-5), ("bf16-mixed", 5e-2)])
def test_run_net_matches_the_fp32_eager_net(precision, atol):
    torch.manual_seed(0)
    net = GGCNN2(in_channels=4).eval()
    x = torch.randn(2, 4, 64, 64)
    with torch.no_grad():
        reference = net(x)
        maps = policy.run_net(policy.prepare_net(net), x, precision)
    for key, value in maps.items():
        assert value.dtype == torch.float32 and value.is_contiguous()
        assert torch.allclose(value, reference[key], atol=atol), key


def test_module_runs_channels_last_and_returns_fp32_maps_under_autocast():
    module = GraspModule(GGCNN2(in_channels=4))
    conv_weights = [p for p in module.net.parameters() if p.dim() == 4]
    assert conv_weights and all(p.is_contiguous(memory_format=torch.channels_last) for p in conv_weights)
    with torch.autocast("cpu", dtype=torch.bfloat16), torch.no_grad():
        maps = module(torch.randn(1, 4, 32, 32))
    assert all(v.dtype == torch.float32 for v in maps.values())
    # BatchNorm statistics and parameters stay fp32 under bf16-mixed
    assert all(p.dtype == torch.float32 for p in module.parameters())
    plain = GraspModule(GGCNN2(in_channels=4), channels_last=False)
    assert all(p.is_contiguous() for p in plain.net.parameters())


# --- checkpoint selection -----------------------------------------------------------------------------------

@settings(max_examples=300, deadline=None)
@given(n=st.integers(1, 100_000), a=st.integers(0, 100_000), b=st.integers(0, 100_000),
       loss_a=st.floats(0, 1e6), loss_b=st.floats(0, 1e6))
def test_selection_score_is_accuracy_first_then_lower_loss(n, a, b, loss_a, loss_b):
    a, b = min(a, n), min(b, n)
    score_a, score_b = selection_score(a / n, loss_a, n), selection_score(b / n, loss_b, n)
    if a != b:
        assert (score_a > score_b) == (a > b)
    elif loss_a < loss_b:
        assert score_a >= score_b  # never prefers the higher loss
        if loss_b / (1 + loss_b) - loss_a / (1 + loss_a) > 1e-6:
            assert score_a > score_b  # and prefers the lower one whenever float64 resolves the difference


def test_selection_score_worked_example():
    # 4 val images: 1.0 with loss 0.3 beats 1.0 with loss 0.5; 0.75 with loss 0 loses to both
    assert selection_score(1.0, 0.3, 4) == pytest.approx(1.0 - 0.125 * 0.3 / 1.3)
    assert selection_score(1.0, 0.3, 4) > selection_score(1.0, 0.5, 4) > selection_score(0.75, 0.0, 4)


class ScriptedVal(L.LightningModule):
    """Logs scripted val/acc and val/loss per epoch, and val/select as GraspModule does."""

    ACC = (0.5, 1.0, 1.0, 1.0, 0.75)
    LOSS = (0.9, 0.5, 0.3, 0.4, 0.2)

    def __init__(self) -> None:
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(1))

    def training_step(self, batch, batch_idx):
        return (self.weight * batch).sum()

    def validation_step(self, batch, batch_idx):
        pass

    def on_validation_epoch_end(self):
        if self.trainer.sanity_checking:
            return
        epoch = self.current_epoch
        self.log("val/acc", self.ACC[epoch])
        self.log("val/loss", self.LOSS[epoch])
        self.log("val/select", selection_score(self.ACC[epoch], self.LOSS[epoch], 4))

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.0)


def test_checkpoint_config_keeps_the_lowest_loss_among_saturated_epochs(tmp_path):
    """With the project's callbacks config, a val set that saturates at 1.0 from epoch 1 selects epoch 2
    (acc 1.0, lowest loss among the perfect epochs), not the first perfect epoch, nor epoch 4 (lower loss
    but lower accuracy)."""
    cfg = compose_config("train", ["data=synthetic", "~callbacks.progress_bar", "~callbacks.lr_monitor"], tmp_path)
    callbacks = [instantiate(node) for node in cfg.callbacks.values() if node is not None]
    trainer = L.Trainer(max_epochs=5, logger=False, callbacks=callbacks, enable_progress_bar=False,
                        enable_model_summary=False, num_sanity_val_steps=0)
    data = DataLoader(torch.ones(2, 1), batch_size=1)
    trainer.fit(ScriptedVal(), data, data)
    assert "epoch002" in trainer.checkpoint_callback.best_model_path, trainer.checkpoint_callback.best_model_path


def test_module_logs_val_select_from_its_own_acc_and_loss():
    """GraspModule's val/select equals selection_score of the val/acc, val/loss and image count it logs."""
    torch.manual_seed(0)
    size = 32
    items = []
    for index in range(3):
        square = torch.tensor([[[10.0, 10.0], [20.0, 10.0], [20.0, 14.0], [10.0, 14.0]]]) + index
        items.append({"image": torch.randn(4, size, size), "q": torch.rand(1, size, size),
                      "cos": torch.rand(1, size, size), "sin": torch.rand(1, size, size),
                      "width": torch.rand(1, size, size), "polygons": square, "index": index})
    loader = DataLoader(items, batch_size=2, collate_fn=collate_grasps)
    module = GraspModule(GGCNN2(in_channels=4), min_distance=2, threshold=0.0)
    trainer = L.Trainer(logger=False, enable_progress_bar=False, enable_model_summary=False)
    logged = trainer.validate(module, loader, verbose=False)[0]
    expected = selection_score(logged["val/acc"], logged["val/loss"], 3)
    assert logged["val/select"] == pytest.approx(expected, abs=1e-6)
    # and val/loss is the batch-size-weighted mean over the 3 images (batches of 2 and 1)
    with torch.no_grad():
        from effgrasp.module import grasp_loss

        batches = list(loader)
        losses = [float(grasp_loss(module(b["image"]), b)["loss"]) for b in batches]
    assert logged["val/loss"] == pytest.approx((2 * losses[0] + losses[1]) / 3, rel=1e-5)
    json.dumps(logged)  # plain numbers


def test_trained_net_gives_the_same_grasps_in_fp32_and_bf16(synthetic_root):
    """The CI-sized half of the fp32-vs-bf16 check (the demo-sized runs below stay in ``make test-full``): the
    shipped pretrained net on generated scenes under bf16 autocast gives q maps that correlate ≥ 0.99 with fp32
    and the same top-1 grasp centre (within 2 px) on most scenes."""
    from pathlib import Path

    from effgrasp.config import load_checkpoint
    from effgrasp.data.jacquard import JacquardDataset

    weights = Path(__file__).resolve().parents[1] / "weights" / "effgrasp_lite-d.ckpt"
    net, info = load_checkpoint(weights)
    net.eval()
    data = info["data"]
    dataset = JacquardDataset(synthetic_root / "test", output_size=int(data["output_size"]), modality="d",
                              depth_norm=data.get("depth_norm", "mean"), cache=None)
    images = torch.stack([dataset[i]["image"] for i in range(len(dataset))])
    with torch.no_grad():
        full = net(images)["q"].flatten(1)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            half = net(images)["q"].float().flatten(1)
    correlation = torch.nn.functional.cosine_similarity(full - full.mean(1, keepdim=True),
                                                        half - half.mean(1, keepdim=True), dim=1)
    assert bool((correlation >= 0.99).all()), correlation
    side = int(data["output_size"])
    first, second = full.argmax(1), half.argmax(1)  # each scene's peak, flat index into (side, side)
    shift = torch.maximum((first % side - second % side).abs(), (first // side - second // side).abs())
    assert len(shift) == len(dataset) and (shift <= 2).float().mean() >= 0.8, shift


@pytest.mark.slow
def test_demo_sized_runs_agree_in_fp32_and_bf16(tmp_path):
    """`make demo`-sized runs (same scenes, epochs and seed, no time cap) in fp32 and in bf16-mixed reach test
    top-1 within 3 points on the unseen objects. On a CPU without bf16 instructions the bf16 run is emulated
    and several times slower (tens of minutes): run with `make test-full` on a bf16 machine or a GPU."""
    import subprocess
    import sys

    results = {}
    for precision in ("32-true", "bf16-mixed"):
        run_dir = tmp_path / precision
        done = subprocess.run(
            [sys.executable, "-m", "effgrasp.demo", f"data_dir={tmp_path / 'scenes'}", f"hydra.run.dir={run_dir}",
             "max_time=00:03:00:00", f"train_overrides=['trainer.precision={precision}']"],
            capture_output=True, text=True, timeout=4 * 3600)
        assert done.returncode == 0, done.stderr[-3000:]
        results[precision] = json.loads((run_dir / "metrics.json").read_text())["test"]["acc"]
    assert results["32-true"] > 0.5 and results["bf16-mixed"] > 0.5, results
    assert abs(results["32-true"] - results["bf16-mixed"]) <= 0.03, results


def test_compiled_module_keeps_checkpoint_keys_and_outputs():
    """``module.compile=true`` compiles the net in place: same state-dict keys (checkpoints interchangeable),
    same maps as the eager net."""
    torch.manual_seed(0)
    eager = GraspModule(GGCNN2(in_channels=1))
    compiled = GraspModule(GGCNN2(in_channels=1), compile=True)
    compiled.load_state_dict(eager.state_dict())
    assert list(compiled.state_dict()) == list(eager.state_dict())
    x = torch.randn(2, 1, 32, 32)
    with torch.no_grad():
        a, b = eager.eval()(x), compiled.eval()(x)
    for key in a:
        assert torch.allclose(a[key], b[key], atol=1e-5), key
