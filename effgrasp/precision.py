"""The precision and memory-format policy: how the networks run on this hardware, decided in one place.

Policy (DESIGN.md, "Precision"):

- CPU: ``bf16-mixed`` (bf16 autocast) when the CPU has bf16 matrix instructions (AVX512-BF16 or AMX,
  as torch reports them), else ``32-true``. Without those instructions oneDNN emulates bf16 through
  fp32 and is slower than fp32 (measured on an AVX512 Skylake-SP: EffGraspNet's 1×4×300² forward
  3.7× slower under bf16 autocast), so fp32 is the right default there.
- GPU: ``bf16-mixed`` where the GPU supports bf16, else ``16-mixed``.
- Any ``trainer.precision=…`` on the command line wins (the configs write ``${precision:cpu}``, an
  OmegaConf resolver registered by `effgrasp.config`, which an override simply replaces).

Under autocast only the matrix operations (convolutions, linear layers) run in the low precision: the
parameters, the BatchNorm statistics, the loss (`GraspModule` casts the network's maps to fp32), decode
and the metric stay fp32. The ONNX export is fp32 (`effgrasp.export`).

``torch.compile`` is a separate switch (``module.compile``, `GraspModule`), off by default.

Memory format: the networks run ``channels_last`` (NHWC) with ``channels_last`` inputs — oneDNN's
native layout on CPUs and the tensor cores' on GPUs. `GraspModule` applies it for training and
evaluation, `run_net` for everything outside Lightning (predict, the detector, `experiments.model_size`).
"""

from __future__ import annotations

import functools
import logging
from contextlib import AbstractContextManager, nullcontext

import torch
from torch import nn

log = logging.getLogger("effgrasp.precision")

# Lightning precision strings → the autocast dtype they mean (None: no autocast).
AUTOCAST_DTYPES: dict[str, torch.dtype | None] = {
    "bf16-mixed": torch.bfloat16,
    "16-mixed": torch.float16,
    "32-true": None,
    "32": None,
    "64-true": None,
    "64": None,
}


def cpu_has_bf16_matmul() -> bool:
    """True when this CPU has bf16 matrix instructions (AVX512-BF16 or AMX tiles), as torch detects them."""
    return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())


@functools.cache
def default_precision(accelerator: str = "cpu") -> str:
    """The Lightning precision this hardware should train and infer with (logged once per process).

    Args:
        accelerator: ``"cpu"``, ``"gpu"`` (also ``"cuda"``) or ``"auto"`` (the GPU rule when CUDA is
            available, else the CPU rule).
    Returns:
        ``"bf16-mixed"``, ``"16-mixed"`` or ``"32-true"``.
    """
    if accelerator not in ("cpu", "gpu", "cuda", "auto"):
        raise ValueError(f"accelerator {accelerator!r}: expected cpu, gpu or auto")
    on_gpu = accelerator in ("gpu", "cuda") or (accelerator == "auto" and torch.cuda.is_available())
    if on_gpu:
        bf16 = torch.cuda.is_available() and torch.cuda.is_bf16_supported()
        choice = "bf16-mixed" if bf16 else "16-mixed"
        reason = "the GPU supports bf16" if bf16 else "no bf16 on this GPU (or no GPU visible)"
    else:
        bf16 = cpu_has_bf16_matmul()
        choice = "bf16-mixed" if bf16 else "32-true"
        reason = ("the CPU has bf16 matrix instructions (AVX512-BF16/AMX)" if bf16 else
                  "the CPU has no bf16 matrix instructions: bf16 would be emulated, slower than fp32")
    log.info("precision %s for %s: %s (override with trainer.precision=...)", choice, accelerator, reason)
    return choice


def autocast_dtype(precision: str | int | None) -> torch.dtype | None:
    """The autocast dtype of a Lightning precision (``"bf16-mixed"`` → bfloat16, ``32`` → None)."""
    key = str(precision)
    if key not in AUTOCAST_DTYPES:
        raise ValueError(f"precision {precision!r}: expected one of {', '.join(AUTOCAST_DTYPES)}")
    return AUTOCAST_DTYPES[key]


def autocast(device_type: str, precision: str | int | None = None) -> AbstractContextManager:
    """The autocast context of ``precision`` on ``device_type`` (None: this hardware's default)."""
    if precision is None:
        precision = default_precision("cpu" if device_type == "cpu" else "gpu")
    dtype = autocast_dtype(precision)
    if dtype is None:
        return nullcontext()
    return torch.autocast(device_type, dtype=dtype)


def to_channels_last(image: torch.Tensor) -> torch.Tensor:
    """A (B, C, H, W) batch in ``channels_last`` memory format (same values, NHWC strides)."""
    return image.contiguous(memory_format=torch.channels_last)


def prepare_net(net: nn.Module) -> nn.Module:
    """Move a network's 4-D parameters to ``channels_last`` in place; returns ``net``."""
    return net.to(memory_format=torch.channels_last)


def float_maps(maps: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The network's output maps as contiguous fp32 tensors (what the loss, decode and the metric take)."""
    return {key: value.float().contiguous() for key, value in maps.items()}


def run_net(net: nn.Module, image: torch.Tensor, precision: str | int | None = None) -> dict[str, torch.Tensor]:
    """One forward pass outside Lightning, as training ran: channels_last, the default autocast.

    Args:
        net: a grasp network (best prepared once with `prepare_net`).
        image: (B, C, H, W) float32 on the net's device.
        precision: a Lightning precision string; None: `default_precision` for the image's device.
    Returns:
        dict(q, cos, sin, width), each (B, 1, H, W) float32.
    """
    with autocast(image.device.type, precision):
        return float_maps(net(to_channels_last(image)))
