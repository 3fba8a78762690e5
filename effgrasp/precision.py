"""The precision and memory-format policy: how the networks run on this hardware, decided in one place.

Policy (docs/design.md, "Precision"):

- CPU: ``bf16-mixed`` (bf16 autocast) when the CPU has bf16 matrix instructions (AVX512-BF16 or AMX,
  as torch reports them), else ``32-true``. Without those instructions oneDNN emulates bf16 through
  fp32 and is slower than fp32 — EffGraspNet's 1×4×300² forward 2.6× slower under bf16 autocast than
  in fp32 (`benchmarks/RESULTS.md`, row "EffGraspNet latency bf16-mixed eager (forced, channels_last)":
  2.09 s against 792 ms fp32 eager, ratio 0.378; ``make bench`` on a 2-core AVX512 Xeon without bf16
  instructions, 2026-12-15, commit 3fb393d) — so fp32 is the right default there.
- GPU: ``bf16-mixed`` where the GPU supports bf16, else ``16-mixed``.
- Any ``trainer.precision=…`` on the command line wins (the configs write ``${precision:cpu}``, an
  OmegaConf resolver registered by `effgrasp.config`, which an override simply replaces).
- Every Lightning precision name is accepted (`canonical_precision`): ``*-mixed`` autocasts, ``*-true``
  runs the whole net (parameters and input) in that dtype, and the aliases ``16``, ``bf16``, ``32``,
  ``64`` mean what Lightning makes of them (``16-mixed``, ``bf16-mixed``, ``32-true``, ``64-true``).
  ``transformer-engine*`` exists for Lightning training only; outside it (`run_net`) it is refused.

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

from effgrasp.errors import ConfigError

log = logging.getLogger("effgrasp.precision")

# Lightning's short names and what it makes of them (lightning.fabric.plugins.precision.precision).
PRECISION_ALIASES = {"16": "16-mixed", "bf16": "bf16-mixed", "32": "32-true", "64": "64-true"}
# Lightning precision → (autocast dtype, dtype of the net's parameters and input); None: no autocast / fp32.
RUN_DTYPES: dict[str, tuple[torch.dtype | None, torch.dtype]] = {
    "bf16-mixed": (torch.bfloat16, torch.float32),
    "16-mixed": (torch.float16, torch.float32),
    "32-true": (None, torch.float32),
    "bf16-true": (None, torch.bfloat16),
    "16-true": (None, torch.float16),
    "64-true": (None, torch.float64),
}
# Accepted by Lightning for training (with NVIDIA's Transformer Engine installed), not by `run_net`.
TRAINING_ONLY = ("transformer-engine", "transformer-engine-float16")
PRECISION_NAMES = (*RUN_DTYPES, *TRAINING_ONLY, *PRECISION_ALIASES)


def canonical_precision(precision: str | int, runs_outside_lightning: bool = True) -> str:
    """Lightning's full name of a precision (``16`` → ``"16-mixed"``, ``"bf16"`` → ``"bf16-mixed"``).

    Args:
        precision: any name (or integer) Lightning's ``Trainer(precision=...)`` takes.
        runs_outside_lightning: refuse the names `run_net` cannot run (``transformer-engine*``).
    Raises:
        ConfigError: one line naming the value and the accepted names.
    """
    key = PRECISION_ALIASES.get(str(precision), str(precision))
    accepted = RUN_DTYPES if runs_outside_lightning else (*RUN_DTYPES, *TRAINING_ONLY)
    if isinstance(precision, bool) or key not in accepted:
        names = ", ".join(accepted)
        raise ConfigError(f"precision={precision!r}: expected one of {names} (or an alias: "
                          f"{', '.join(PRECISION_ALIASES)}); e.g. precision=32-true")
    return key


INT8 = "int8"  # the exported runtimes' static int8 (`effgrasp.runtime`); not a Lightning precision


def inference_precision(precision: str | int | None) -> str | None:
    """The one name of the precision an inference entry point was given (predict, export, the detector), made
    before any check reads it: None (this hardware's default), ``"int8"``, or Lightning's full name
    (`canonical_precision`: ``32`` — what Hydra makes of ``precision=32`` — and ``"32"`` are ``"32-true"``).

    Raises:
        ConfigError: one line naming the value, for a name that is none of these (``"fp32"`` included:
            Lightning has no such name; ``32-true`` is fp32).
    """
    if precision is None:
        return None
    if str(precision) == INT8 and not isinstance(precision, bool):
        return INT8
    try:
        return canonical_precision(precision)
    except ConfigError as err:
        raise ConfigError(f"{err}, or int8 (runtime=onnxruntime|openvino)") from None


def cpu_info() -> dict[str, str]:
    """The first processor's ``key: value`` fields of ``/proc/cpuinfo`` (``"model name"``, ``"flags"``,
    ``"cpu family"``, ``"model"``, ...); empty where the file cannot be read."""
    from pathlib import Path

    fields: dict[str, str] = {}
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return fields
    for line in lines:
        if not line.strip():
            if fields:
                break
            continue
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    return fields


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else ``platform.processor()``, else ``"unknown"``."""
    import platform

    return cpu_info().get("model name") or platform.processor() or "unknown"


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


def autocast_dtype(precision: str | int) -> torch.dtype | None:
    """The autocast dtype of a Lightning precision (``"bf16-mixed"`` → bfloat16; ``32``, ``"bf16-true"``
    → None: no autocast). `ConfigError` for a name Lightning does not know."""
    return RUN_DTYPES[canonical_precision(precision)][0]


def parameter_dtype(precision: str | int) -> torch.dtype:
    """The dtype a net's parameters and input have under ``precision`` (fp32 unless ``*-true``)."""
    return RUN_DTYPES[canonical_precision(precision)][1]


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


def prepare_net(net: nn.Module, precision: str | int | None = None) -> nn.Module:
    """Move a network's 4-D parameters to ``channels_last`` in place, and for a ``*-true`` ``precision``
    cast its parameters (and buffers) to that dtype; returns ``net``."""
    net = net.to(memory_format=torch.channels_last)
    if precision is not None and parameter_dtype(precision) != torch.float32:
        net = net.to(parameter_dtype(precision))
    return net


def float_maps(maps: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The network's output maps as contiguous fp32 tensors (what the loss, decode and the metric take)."""
    return {key: value.float().contiguous() for key, value in maps.items()}


def run_net(net: nn.Module, image: torch.Tensor, precision: str | int | None = None) -> dict[str, torch.Tensor]:
    """One forward pass outside Lightning, as training ran: channels_last, the default autocast.

    Args:
        net: a grasp network, prepared once with `prepare_net` (for a ``*-true`` precision: with that
            precision, so that its parameters have the dtype the input is cast to).
        image: (B, C, H, W) float32 on the net's device.
        precision: any Lightning precision name (`canonical_precision`); None: `default_precision` for
            the image's device.
    Returns:
        dict(q, cos, sin, width), each (B, 1, H, W) float32.
    Raises:
        ConfigError: an unknown precision, or a ``*-true`` one for a net whose parameters have another dtype.
    """
    if precision is None:
        precision = default_precision("cpu" if image.device.type == "cpu" else "gpu")
    wanted = parameter_dtype(precision)
    have = next((parameter.dtype for parameter in net.parameters()), wanted)
    if have != wanted:
        raise ConfigError(f"precision={precision!r}: the net's parameters are {have}, not {wanted}; prepare "
                          f"it with prepare_net(net, {precision!r})")
    with autocast(image.device.type, precision):
        return float_maps(net(to_channels_last(image.to(wanted))))
