"""``effgrasp-export``: write a checkpoint's network as ONNX with a dynamic batch axis.

    effgrasp-export ckpt_path=FILE out=FILE.onnx

The export is fp32 whatever precision the model trained and runs with in PyTorch (`effgrasp.precision`:
bf16 autocast is a runtime choice, not part of the weights): the graph is traced from the fp32 eager network
in NCHW, run with ONNX Runtime on random input and compared with that fp32 eager network; success is
reported only when the largest absolute difference is at most ``atol`` (1e-4).
Inputs: ``image`` (B, C, S, S) float32; outputs ``q``, ``cos``, ``sin``, ``width``, each (B, 1, S, S).

    effgrasp-export ckpt_path=FILE out=FILE precision=int8 [runtime=onnxruntime|openvino] [calib=DIR|GLOB]
        [depth_scale=0.001] [camera=FILE | intrinsics=...] [crop_size=N] [rescale=auto|off]

``precision=int8`` writes the statically quantised model (`effgrasp.runtime`: ``FILE.onnx`` for ONNX
Runtime, ``FILE.xml`` + ``FILE.bin`` for OpenVINO) and its JSON sidecar beside it, named after the model file
(``FILE.onnx.json``, ``FILE.xml.json``: one per runtime; `effgrasp.runtime.sidecar_path`) — runtime, modality,
size, depth normalisation, the crop side and rescale mode it was calibrated with, decode settings, pixel
scale, calibration set, layers kept fp32, checkpoint SHA-256 and the check below — which
`effgrasp.detector.GraspDetector.from_checkpoint` and ``effgrasp-predict ckpt_path=FILE.onnx`` run (at that
crop and rescale unless told otherwise). Calibration: ``calib`` frames paired like ``effgrasp-predict``'s
folders, read and placed as predict reads and places its frames (``depth_scale`` or the camera file's,
``camera`` / ``intrinsics``, ``crop_size``, ``rescale``: `effgrasp.predict_files.frame_settings`), else built-in
synthetic scenes (`effgrasp.runtime.synthetic_calibration`). Its check: the int8 q maps correlate with fp32
eager's at least `MIN_Q_CORRELATION` on inputs the calibration did not see — every `GATE_EVERY`-th ``calib``
frame, held back from the calibration, or `effgrasp.runtime.GATE_SCENES` synthetic scenes of another seed;
a model that fails it is deleted.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import torch
from omegaconf import DictConfig
from torch import nn

from effgrasp.checks import check_export_config
from effgrasp.config import CONF_DIR, load_checkpoint, modality_channels, run_entry_point
from effgrasp.errors import ExportError, InputError
from effgrasp.precision import inference_precision
from effgrasp.representation import MAP_KEYS as OUTPUT_NAMES  # the graph's outputs, the maps' order
from effgrasp.runtime import INT8_SUFFIX, check_runtime, gate_inputs, sidecar_path
from effgrasp.sessions import TupleOutputs, export_onnx, ort_session

log = logging.getLogger("effgrasp.export")

MIN_Q_CORRELATION = 0.98  # an int8 export whose q maps agree less with fp32 is refused
GATE_EVERY = 5  # every 5th calib frame is held back from the calibration for the check


def check_onnx(net: nn.Module, path: Path, in_channels: int, size: int, batch: int = 2,
               seed: int = 0, threads: int | None = None) -> float:
    """Largest |ONNX Runtime − eager| over the four maps for a random (batch, C, size, size) input (the ONNX
    Runtime session with ``threads`` intra-op threads, `effgrasp.sessions.ort_session`)."""
    generator = torch.Generator().manual_seed(seed)
    image = torch.randn(batch, in_channels, size, size, generator=generator)
    with torch.no_grad():
        eager = TupleOutputs(net).eval()(image)
    session = ort_session(path, threads)
    outputs = session.run(list(OUTPUT_NAMES), {"image": image.numpy()})
    return max(float(np.abs(o - e.numpy()).max()) for o, e in zip(outputs, eager, strict=True))


def check_int8(detector: Any, net: nn.Module, inputs: np.ndarray) -> dict[str, float]:
    """How the int8 model of ``detector`` agrees with the fp32 eager ``net`` on ``inputs`` ``(N, C, S, S)``:
    ``{"q_correlation", "max_abs_diff_q"}`` (Pearson correlation of the q maps over all pixels; largest |Δq|)."""
    with torch.no_grad():
        eager = net.eval()(torch.from_numpy(inputs))["q"].numpy().ravel()
    int8 = np.concatenate([detector.session(inputs[i:i + 1])["q"].ravel() for i in range(len(inputs))])
    return {"q_correlation": float(np.corrcoef(int8, eager)[0, 1]), "max_abs_diff_q": float(np.abs(int8 - eager).max())}


def split_frames(frames: list[Any], what: str, every: int | None = None) -> tuple[list[Any], list[Any]]:
    """``(calibration frames, check frames)``: every ``every``-th frame (`GATE_EVERY`; at least the last one)
    is held back from the calibration for the check; `InputError` naming ``what`` for fewer than 2 frames."""
    every = GATE_EVERY if every is None else int(every)
    if len(frames) < 2:
        raise InputError(f"calib={what}: {len(frames)} frame(s); give at least 2 (one is held back to check "
                         "the int8 model on a frame the calibration did not see)")
    held = set(range(every - 1, len(frames), every)) or {len(frames) - 1}
    return ([f for i, f in enumerate(frames) if i not in held], [f for i, f in enumerate(frames) if i in held])


def model_files(model: Path) -> list[Path]:
    """The files of a quantised model: the ``.onnx``, or the ``.xml`` and its ``.bin``."""
    return [model, model.with_suffix(".bin")] if model.suffix == ".xml" else [model]


def export_int8(cfg: DictConfig) -> dict:
    """``precision=int8``: quantise ``cfg.ckpt_path`` for ``cfg.runtime`` (calibrated on ``cfg.calib`` frames, less
    those held back, or the built-in synthetic scenes), check its q maps against fp32 on inputs the calibration
    did not see (an `ExportError` below `MIN_Q_CORRELATION`, the model deleted), then write its JSON sidecar."""
    from effgrasp.detector import GraspDetector
    from effgrasp.predict_files import calibration_frames, frame_settings

    runtime = str(cfg.get("runtime", "onnxruntime"))
    out = Path(cfg.out).with_suffix(INT8_SUFFIX.get(runtime, Path(cfg.out).suffix))
    net, info = load_checkpoint(cfg.ckpt_path)
    modality = str(info.get("data", {}).get("modality", "rgbd"))
    frames = frame_settings(cfg)
    calibration = held = None
    if cfg.get("calib"):
        read = calibration_frames(str(cfg.calib), frames.depth_scale, modality, frames.max_pixels)
        calibration, held = split_frames(read, str(cfg.calib))
    sidecar_path(out).unlink(missing_ok=True)  # it described the model this export replaces
    rescale = cfg.get("rescale", "auto")
    detector = GraspDetector(net, info, runtime=runtime, precision="int8", calibration=calibration,
                             calibration_intrinsics=frames.intrinsics, quantized_to=out, crop_size=cfg.get("crop_size"),
                             rescale="off" if rescale is False else str(rescale))
    if held is not None:  # read as the calibration frames were: metres already, the same camera
        check_inputs, _ = detector.calibration_inputs(held, 1.0, frames.intrinsics)
        source = f"{len(held)} calib frames held back from the calibration"
    else:
        check_inputs, described = gate_inputs({"modality": detector.modality, "output_size": detector.output_size,
                                               "depth_norm": detector.depth_norm})
        source = f"{len(check_inputs)} built-in synthetic scenes of seed {described['seed']}"
    agreement = check_int8(detector, net, check_inputs)
    if not agreement["q_correlation"] >= MIN_Q_CORRELATION:
        for path in model_files(out):
            path.unlink(missing_ok=True)
        raise ExportError(f"{out}: int8 q maps correlate {agreement['q_correlation']:.3f} < {MIN_Q_CORRELATION} with "
                          f"fp32 on {source}; model deleted; calibrate on frames like yours (calib=DIR|GLOB)")
    check = {**agreement, "images": len(check_inputs), "source": source}
    sidecar = detector.write_sidecar(out, cfg.ckpt_path, extra={"check": check})
    print(f"exported {out} ({runtime} int8, sidecar {sidecar.name}): q correlation with fp32 "
          f"{agreement['q_correlation']:.4f} on {source}")
    return {"out": str(out), "sidecar": str(sidecar), "runtime": runtime, "precision": "int8", "check": check,
            **agreement}


def export(cfg: DictConfig) -> dict:
    """Export ``cfg.ckpt_path`` to ``cfg.out`` and check it; returns ``{"out", "max_abs_diff"}`` (fp32) or
    `export_int8`'s record (``precision=int8``)."""
    check_export_config(cfg)
    precision = check_runtime(str(cfg.get("runtime", "onnxruntime")), inference_precision(cfg.get("precision")))
    if precision == "int8":
        return export_int8(cfg)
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
