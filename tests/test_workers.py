"""`effgrasp.workers`: the default DataLoader workers divide the cores among the GPUs that Lightning's trainer
uses, counted as Lightning counts ``trainer.devices`` (-1, "-1" and "auto": every visible GPU; "0,1" and lists:
those), with the visible GPUs injected."""

from __future__ import annotations

import pytest

from effgrasp import workers


@pytest.mark.parametrize(("devices", "used"), [
    (-1, 4), ("-1", 4), ("auto", 4), (1, 1), ("2", 2), (3, 3), ("0,1", 2), ("1,3", 2), ("2,", 1), ([0, 1, 2], 3),
    ((1,), 1),
])
def test_gpus_are_counted_as_lightnings_trainer_counts_them(devices, used, monkeypatch):
    """The count on a machine with 4 visible GPUs, and the same as Lightning's own parser of ``devices`` (its
    device list's length; "auto": its CUDA accelerator's device count) with those 4 GPUs."""
    from lightning.fabric.accelerators import cuda
    from lightning.fabric.utilities.device_parser import _parse_gpu_ids

    assert workers.gpu_count(devices, visible=4) == used
    monkeypatch.setattr(cuda, "_get_all_visible_cuda_devices", lambda: [0, 1, 2, 3])
    monkeypatch.setattr(cuda, "num_cuda_devices", lambda: 4)
    lightning_count = cuda.CUDAAccelerator.auto_device_count() if devices == "auto" else len(
        _parse_gpu_ids(devices, include_cuda=True))
    assert lightning_count == used


def test_all_gpus_divide_the_cores_among_their_processes():
    """The issue's machine: 16 cores and 4 GPUs, ``devices=-1``: 3 workers per training process (16 / 4 - 1,
    12 in all), not 8 (32 in all, counted as one device)."""
    for devices in (-1, "-1", "auto", 4, "0,1,2,3", [0, 1, 2, 3]):
        assert workers.default_num_workers("gpu", devices, cores=16, visible_gpus=4) == 3, devices
    assert workers.default_num_workers("auto", "auto", cores=16, visible_gpus=4) == 3  # auto: CUDA is there
    assert workers.default_num_workers("auto", "auto", cores=16, visible_gpus=0) == 4  # no GPU: the CPU rule
    assert workers.default_num_workers("cuda", "0,1", cores=16, visible_gpus=4) == 7
    assert workers.default_num_workers("gpu", 1, cores=16, visible_gpus=4) == 8  # MAX_GPU_WORKERS


def test_the_composed_configs_count_every_gpu(monkeypatch):
    """``trainer=gpu trainer.devices=-1`` (and a list, which Hydra hands the resolver as a ListConfig) resolve
    ``data.num_workers`` per device; ``trainer=ddp`` (devices auto) too."""
    from hydra import compose, initialize_config_dir

    from effgrasp.config import CONF_DIR

    monkeypatch.setattr(workers, "available_cores", lambda: 16)
    monkeypatch.setattr(workers, "visible_gpu_count", lambda: 4)
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        every = compose(config_name="train", overrides=["data=cornell", "trainer=gpu", "trainer.devices=-1"])
        listed = compose(config_name="train", overrides=["data=cornell", "trainer=gpu", "trainer.devices=[0,1]"])
        ddp = compose(config_name="train", overrides=["data=cornell", "trainer=ddp"])
        assert every.data.num_workers == 3 and listed.data.num_workers == 7 and ddp.data.num_workers == 3
