"""Helpers shared by the entry points: the OmegaConf resolvers, run metadata, checkpoint loading.

Importing this module registers the ``channels`` resolver used by the model configs:
``${channels:rgbd}`` → 4, ``${channels:rgb}`` → 3, ``${channels:d}`` → 1.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from torch import nn

log = logging.getLogger("effgrasp")

MODALITY_CHANNELS = {"d": 1, "rgb": 3, "rgbd": 4}
# The Hydra configs of the checkout (the package is installed editable from it), as an absolute path so
# that the console scripts work from any working directory.
CONF_DIR = str(Path(__file__).resolve().parents[1] / "conf")


def modality_channels(modality: str) -> int:
    """Input channels of a modality: d → 1, rgb → 3, rgbd → 4 (channel order [d, r, g, b])."""
    if modality not in MODALITY_CHANNELS:
        raise ValueError(f"unknown modality {modality!r}: expected one of {sorted(MODALITY_CHANNELS)}")
    return MODALITY_CHANNELS[modality]


if not OmegaConf.has_resolver("channels"):
    OmegaConf.register_new_resolver("channels", modality_channels)


def git_commit(path: Path | str | None = None) -> str:
    """The commit hash of the checkout holding ``path`` (this package by default), or "unknown"."""
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True,
                             timeout=10, check=True)
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def task_overrides() -> list[str]:
    """The command-line overrides of the running Hydra job ([] outside a Hydra app)."""
    if HydraConfig.initialized():
        return list(HydraConfig.get().overrides.task)
    return []


def to_plain(cfg: DictConfig | dict | None) -> dict[str, Any] | None:
    """A resolved, plain-Python copy of a config node (safe for ``torch.load(weights_only=True)``)."""
    if cfg is None:
        return None
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)
    return dict(cfg)


def write_json(path: Path, payload: dict) -> None:
    """Write ``payload`` as indented JSON, creating the parent folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2, sort_keys=False, default=float) + "\n")


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used: missing, not a checkpoint, or not an effgrasp one."""


def load_checkpoint(path: Path | str) -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild the network of an effgrasp checkpoint, in eval mode, without unpickling objects.

    The file is read with ``torch.load(weights_only=True)``: only tensors and plain data. The net is
    built from the model config saved under ``checkpoint["effgrasp"]["model"]`` and given the
    ``net.*`` weights of the state dict. Returns ``(net, run_info)``, ``run_info`` being the saved
    description of the run (model, representation, data settings).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - report any unpickling failure the same way
        raise CheckpointError(f"{path}: not a loadable checkpoint ({type(err).__name__}: {err})") from err
    if not isinstance(checkpoint, dict) or "state_dict" not in checkpoint or "effgrasp" not in checkpoint:
        raise CheckpointError(f"{path}: not an effgrasp checkpoint (no 'state_dict' / 'effgrasp' entries)")
    run_info = checkpoint["effgrasp"]
    net = instantiate(run_info["model"])
    weights = {key[len("net."):]: value for key, value in checkpoint["state_dict"].items()
               if key.startswith("net.")}
    net.load_state_dict(weights)
    net.eval()
    return net, run_info


def user_errors() -> tuple[type[BaseException], ...]:
    """Exception types that mean bad input (a file, a path, a value), not a bug in effgrasp."""
    from effgrasp.data import DatasetError
    from effgrasp.export import ExportError
    from effgrasp.predict import InputError

    return (DatasetError, CheckpointError, InputError, ExportError, FileNotFoundError)


def run_entry_point(name: str, task: Callable[[DictConfig], Any], cfg: DictConfig) -> Any:
    """Run ``task(cfg)``; bad input ends the process with one line ``<name>: error: <message>`` and exit 2.

    Set ``EFFGRASP_TRACEBACK=1`` to see the full traceback instead.
    """
    try:
        return task(cfg)
    except user_errors() as err:
        if os.environ.get("EFFGRASP_TRACEBACK"):
            raise
        print(f"{name}: error: {err}", file=sys.stderr)
        sys.exit(2)
