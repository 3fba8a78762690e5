"""How many DataLoader worker processes a run gets, from the machine (``data.num_workers``'s default,
``${workers:...}`` in the data configs; any number given on the command line wins).

- On a GPU trainer (``trainer.accelerator=gpu|cuda``, or ``auto`` where CUDA is available): one worker per core
  this process may use, divided among the devices (one training process each; counted as Lightning counts
  ``trainer.devices``, :func:`gpu_count`: ``-1`` and ``auto`` are every visible GPU), less one for the
  training process itself, at most :data:`MAX_GPU_WORKERS` (beyond that the shards' read and augmentation
  outrun any single GPU at EffGraspNet's size and only hold memory).
- On the CPU: no worker where there are at most :data:`CPU_ONLY_CORES` cores (the network's own threads need
  them: this project's 2-core machine), else a quarter of the cores, at most 4.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

MAX_GPU_WORKERS = 8
CPU_ONLY_CORES = 4


def available_cores() -> int:
    """The cores this process may run on (its affinity mask; ``os.cpu_count()`` where there is none)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def visible_gpu_count() -> int:
    """The CUDA devices this process sees (``CUDA_VISIBLE_DEVICES`` applied): what Lightning's ``-1`` and
    ``auto`` mean."""
    import torch

    return torch.cuda.device_count()


def gpu_count(devices: Any, visible: int | None = None) -> int:
    """How many GPUs ``Trainer(accelerator="gpu", devices=devices)`` trains on, as Lightning parses ``devices``
    (``lightning.fabric.utilities.device_parser._parse_gpu_ids``; ``"auto"``: its CUDA accelerator's device
    count): ``-1``, ``"-1"`` and ``"auto"`` every one of the ``visible`` GPUs (default
    :func:`visible_gpu_count`); ``N`` or ``"N"`` the first N; a list / tuple (an OmegaConf ``ListConfig``
    too) or ``"i,j,..."`` those listed.  None requested (``0``, ``"0"``, ``[]``) or visible counts as one, so
    that the division of the cores stands (Lightning refuses such a trainer itself)."""
    if isinstance(devices, str):
        text = devices.strip()
        if text == "auto" or text == "-1":
            devices = -1
        elif "," in text:
            devices = [int(part) for part in text.split(",") if part.strip()]
        elif text.lstrip("-").isdigit():
            devices = int(text)
        else:
            raise ValueError(f"trainer.devices={devices!r}: expected an int, a list of GPU indices or 'auto'")
    if isinstance(devices, Sequence):
        count = len(devices)
    elif int(devices) == -1:
        count = visible_gpu_count() if visible is None else int(visible)
    else:
        count = int(devices)
    return max(1, count)


def default_num_workers(accelerator: str = "cpu", devices: Any = 1, cores: int | None = None,
                        visible_gpus: int | None = None) -> int:
    """``data.num_workers`` for a trainer on ``accelerator`` with ``devices`` (see the module doc);
    ``cores``: those this process may use (default :func:`available_cores`); ``visible_gpus``: the GPUs it
    sees (default :func:`visible_gpu_count`)."""
    cores = available_cores() if cores is None else int(cores)
    gpu = str(accelerator) in ("gpu", "cuda")
    if str(accelerator) == "auto":  # Lightning's choice: CUDA where there is a visible device
        visible_gpus = visible_gpu_count() if visible_gpus is None else int(visible_gpus)
        gpu = visible_gpus > 0
    if gpu:
        return max(1, min(MAX_GPU_WORKERS, cores // gpu_count(devices, visible_gpus) - 1))
    return 0 if cores <= CPU_ONLY_CORES else min(4, cores // 4)
