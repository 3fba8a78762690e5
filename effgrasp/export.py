"""``effgrasp-export``: write a checkpoint's network as ONNX with a dynamic batch axis.

    effgrasp-export ckpt_path=FILE out=FILE.onnx

The export is fp32 whatever precision the model trained and runs with in PyTorch (`effgrasp.precision`:
bf16 autocast is a runtime choice, not part of the weights): the graph is traced from the fp32 eager network
in NCHW, run with ONNX Runtime on random input and compared with that fp32 eager network; success is
reported only when the largest absolute difference is at most ``atol`` (1e-4).
Inputs: ``image`` (B, C, S, S) float32; outputs ``q``, ``cos``, ``sin``, ``width``, each (B, 1, S, S).
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import torch
from omegaconf import DictConfig
from torch import nn

from effgrasp.checks import check_export_config
from effgrasp.config import CONF_DIR, load_checkpoint, modality_channels, run_entry_point
from effgrasp.errors import ExportError
from effgrasp.representation import MAP_KEYS as OUTPUT_NAMES  # the graph's outputs, the maps' order

log = logging.getLogger("effgrasp.export")


class TupleOutputs(nn.Module):
    """Wrap a grasp net so that it returns the four maps as a tuple in `OUTPUT_NAMES` order."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, ...]:
        maps = self.net(image)
        return tuple(maps[name] for name in OUTPUT_NAMES)


def export_onnx(net: nn.Module, out: Path, in_channels: int, size: int, opset: int = 17) -> None:
    """Trace ``net`` at (1, C, size, size) and write ONNX with a dynamic batch axis to ``out``."""
    wrapped = TupleOutputs(net).eval()
    example = torch.zeros(1, in_channels, size, size)
    out.parent.mkdir(parents=True, exist_ok=True)
    dynamic = {"image": {0: "batch"}, **{name: {0: "batch"} for name in OUTPUT_NAMES}}
    torch.onnx.export(wrapped, (example,), str(out), input_names=["image"], output_names=list(OUTPUT_NAMES),
                      dynamic_axes=dynamic, opset_version=opset, dynamo=False)


def onnx_session(net: nn.Module, in_channels: int, size: int, threads: int | None = None) -> Any:
    """An ONNX Runtime CPU session of ``net``, exported by `export_onnx` through a temporary file.

    Args:
        net: a grasp network (fp32 weights).
        in_channels, size: the input ``(B, in_channels, size, size)`` it is traced at (B is dynamic).
        threads: intra-op threads (None: torch's current ``torch.get_num_threads()``).
    Returns:
        an ``onnxruntime.InferenceSession``: ``session.run(list(OUTPUT_NAMES), {"image": array})``.
    """
    import onnxruntime as ort

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "net.onnx"
        export_onnx(net, path, in_channels, size)
        options = ort.SessionOptions()
        options.intra_op_num_threads = int(threads or torch.get_num_threads())
        options.inter_op_num_threads = 1
        # no busy-waiting of ORT's threads after a run: they would take the CPU from the decoder that follows
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def check_onnx(net: nn.Module, path: Path, in_channels: int, size: int, batch: int = 2,
               seed: int = 0) -> float:
    """Largest |ONNX Runtime − eager| over the four maps for a random (batch, C, size, size) input."""
    import onnxruntime as ort

    generator = torch.Generator().manual_seed(seed)
    image = torch.randn(batch, in_channels, size, size, generator=generator)
    with torch.no_grad():
        eager = TupleOutputs(net).eval()(image)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    outputs = session.run(list(OUTPUT_NAMES), {"image": image.numpy()})
    return max(float(np.abs(o - e.numpy()).max()) for o, e in zip(outputs, eager, strict=True))


def export(cfg: DictConfig) -> dict:
    """Export ``cfg.ckpt_path`` to ``cfg.out`` and check it; returns ``{"out", "max_abs_diff"}``."""
    check_export_config(cfg)
    net, info = load_checkpoint(cfg.ckpt_path)
    data = info.get("data", {})
    in_channels = modality_channels(data.get("modality", "rgbd"))
    size = int(data.get("output_size", 300))
    out = Path(cfg.out)
    export_onnx(net, out, in_channels, size, opset=int(cfg.get("opset", 17)))
    diff = check_onnx(net, out, in_channels, size)
    atol = float(cfg.get("atol", 1e-4))
    if not diff <= atol:
        raise ExportError(f"{out}: ONNX Runtime differs from eager by {diff:.3g} > atol {atol:g}")
    log.info("exported %s (max |onnx - eager| = %.2e)", out, diff)
    print(f"exported {out}: input (B, {in_channels}, {size}, {size}), max |onnx - eager| = {diff:.2e}")
    return {"out": str(out), "max_abs_diff": diff}


@hydra.main(config_path=CONF_DIR, config_name="export", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_entry_point("effgrasp-export", export, cfg)


if __name__ == "__main__":
    main()
