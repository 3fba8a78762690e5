"""The paper's network-size table: parameters and forward latency of each model, no training.

    python -m experiments.model_size -m experiment=model_size [latency.device=cuda] [data.output_size=300]

A Hydra app on ``conf/train.yaml`` (so ``model=…`` and ``data.modality=…`` mean what they mean for
training). Each job builds ``cfg.model``, counts its trainable parameters, times ``latency.repeats``
forward passes of a ``(latency.batch_size, C, S, S)`` zero input (S = ``data.output_size``) after
``latency.warmup`` untimed ones, in eval mode under ``torch.inference_mode``, the way training and
predict run the net (`effgrasp.precision.run_net`: channels_last, ``latency.precision`` — null for this
hardware's default, or any Lightning precision such as ``32-true``), and writes ``metrics.json``:
``{"model" (class path), "params", "latency_ms" (median), "latency": {device, input_shape, mean_ms, std_ms, min_ms, …},
"overrides", "commit"}``.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig
from torch import nn

from effgrasp.config import (
    CONF_DIR,
    git_commit,
    run_entry_point,
    task_overrides,
    write_json,
)
from effgrasp.models.blocks import count_parameters
from effgrasp.precision import default_precision, prepare_net, run_net


def time_forward(net: nn.Module, shape: tuple[int, ...], device: str, warmup: int, repeats: int,
                 precision: str | None = None) -> list[float]:
    """Wall-clock milliseconds of ``repeats`` forward passes of a zero tensor of ``shape`` on ``device``
    (`run_net` at ``precision``; None: the hardware's default)."""
    net = prepare_net(net.to(device).eval())
    x = torch.zeros(shape, device=device)
    synchronize = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    times: list[float] = []
    with torch.inference_mode():
        for index in range(warmup + repeats):
            synchronize()
            start = time.perf_counter()
            run_net(net, x, precision)
            synchronize()
            if index >= warmup:
                times.append(1000.0 * (time.perf_counter() - start))
    return times


def measure(cfg: DictConfig) -> dict[str, Any]:
    """Build, count and time ``cfg.model``; write and return the ``metrics.json`` payload."""
    settings = cfg.latency
    if settings.get("threads"):
        torch.set_num_threads(int(settings.threads))
    net = instantiate(cfg.model)
    shape = (int(settings.batch_size), int(cfg.model.in_channels), int(cfg.data.output_size),
             int(cfg.data.output_size))
    precision = settings.get("precision") or default_precision("cpu" if str(settings.device) == "cpu" else "gpu")
    times = time_forward(net, shape, str(settings.device), int(settings.warmup), int(settings.repeats), precision)
    metrics = {
        "model": str(cfg.model._target_),
        "params": count_parameters(net),
        "latency_ms": statistics.median(times),
        "latency": {"device": str(settings.device), "precision": precision, "input_shape": list(shape), "threads": torch.get_num_threads(),
                    "warmup": int(settings.warmup), "repeats": len(times), "mean_ms": statistics.fmean(times),
                    "std_ms": statistics.stdev(times) if len(times) > 1 else 0.0, "min_ms": min(times)},
        "overrides": task_overrides(),
        "commit": git_commit(),
    }
    write_json(Path(cfg.paths.output_dir) / "metrics.json", metrics)
    return metrics


@hydra.main(config_path=CONF_DIR, config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    if "latency" not in cfg:
        raise SystemExit("model_size: add experiment=model_size (it defines the latency settings)")
    metrics = run_entry_point("model_size", measure, cfg, keep_sweeping=True)
    if metrics is not None:
        print(f"{cfg.model._target_}: {metrics['params']} parameters, {metrics['latency_ms']:.2f} ms")


if __name__ == "__main__":
    main()
