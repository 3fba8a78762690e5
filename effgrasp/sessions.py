"""Running an exported grasp network on the CPU: the ONNX export and the ONNX Runtime / OpenVINO sessions.

- `export_onnx`: the net traced at ``(1, C, S, S)`` with a dynamic batch axis, the four maps as outputs in
  `effgrasp.representation.MAP_KEYS` order (`TupleOutputs`).
- ONNX Runtime: `ort_session` of a file (fp32 or QDQ int8), `onnx_session` of a net (exported through a
  temporary file), both with `ort_options`: intra-op threads = `thread_count` (torch's, which follow
  ``OMP_NUM_THREADS``), one inter-op thread, no spinning threads.
- OpenVINO (the ``effgrasp[int8]`` extra; `require_openvino`): `openvino_session` of an ONNX graph or an
  int8 ``.xml``, f32 wherever the model is not int8, compiled on the process's one Core (`openvino_core`).

Every session (`OrtMaps`, `OpenVinoMaps`, `model_session`) is called as ``session(image)`` with ``image``
``(B, C, S, S)`` float32 and returns ``{"q", "cos", "sin", "width"}``, each ``(B, 1, S, S)`` float32 numpy.
Which runtime and precision a run uses, the int8 calibration and quantisation: `effgrasp.runtime`.
"""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from effgrasp.errors import InputError
from effgrasp.representation import MAP_KEYS


def require_openvino() -> Any:
    """The ``openvino`` module, or a one-line `InputError` saying how to install it."""
    try:
        import openvino
    except ImportError as err:
        raise InputError("runtime=openvino needs the openvino package: pip install 'effgrasp[int8]' "
                         "(or make install)") from err
    return openvino


# ----------------------------------------------------------------------------------------------- export


class TupleOutputs(nn.Module):
    """Wrap a grasp net so that it returns the four maps as a tuple in `MAP_KEYS` order."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, ...]:
        maps = self.net(image)
        return tuple(maps[name] for name in MAP_KEYS)


def export_onnx(net: nn.Module, out: Path, in_channels: int, size: int, opset: int = 17) -> None:
    """Trace ``net`` at (1, C, size, size) and write ONNX with a dynamic batch axis to ``out``."""
    wrapped = TupleOutputs(net).eval()
    example = torch.zeros(1, in_channels, size, size)
    out.parent.mkdir(parents=True, exist_ok=True)
    dynamic = {"image": {0: "batch"}, **{name: {0: "batch"} for name in MAP_KEYS}}
    torch.onnx.export(wrapped, (example,), str(out), input_names=["image"], output_names=list(MAP_KEYS),
                      dynamic_axes=dynamic, opset_version=opset, dynamo=False)


# ----------------------------------------------------------------------------------------------- sessions


def thread_count(threads: int | None = None) -> int:
    """The intra-op threads of every session effgrasp runs (inference, calibration, checks): ``threads``, or
    torch's current count (which follows ``OMP_NUM_THREADS``)."""
    return int(threads or torch.get_num_threads())


def ort_options(threads: int | None = None) -> Any:
    """ONNX Runtime session options: ``threads`` intra-op threads (None: torch's), one inter-op thread, and no
    busy-waiting of the threads after a run (they would take the CPU from the decoder that follows)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = thread_count(threads)
    options.inter_op_num_threads = 1
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return options


def ort_session(path: str | Path, threads: int | None = None) -> Any:
    """An ``onnxruntime.InferenceSession`` of the ONNX file ``path`` (fp32 or QDQ int8) with `ort_options`."""
    import onnxruntime as ort

    return ort.InferenceSession(str(path), ort_options(threads), providers=["CPUExecutionProvider"])


def onnx_session(net: nn.Module, in_channels: int, size: int, threads: int | None = None) -> Any:
    """An ONNX Runtime CPU session of ``net``, exported by `export_onnx` through a temporary file.

    Args:
        net: a grasp network (fp32 weights).
        in_channels, size: the input ``(B, in_channels, size, size)`` it is traced at (B is dynamic).
        threads: intra-op threads (None: torch's current ``torch.get_num_threads()``).
    Returns:
        an ``onnxruntime.InferenceSession``: ``session.run(list(MAP_KEYS), {"image": array})``.
    """
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "net.onnx"
        export_onnx(net, path, in_channels, size)
        return ort_session(path, threads)


class OrtMaps:
    """``OrtMaps(session)(image)``: the four maps of an ONNX Runtime session as a dict of numpy arrays."""

    def __init__(self, session: Any) -> None:
        self.session = session

    def __call__(self, image: np.ndarray) -> dict[str, np.ndarray]:
        outputs = self.session.run(list(MAP_KEYS), {"image": np.ascontiguousarray(image, np.float32)})
        return dict(zip(MAP_KEYS, outputs, strict=True))


class OpenVinoMaps:
    """``OpenVinoMaps(compiled)(image)``: the four maps of a compiled OpenVINO model as numpy arrays (copies:
    the infer request reuses its buffers)."""

    def __init__(self, compiled: Any) -> None:
        self.request = compiled.create_infer_request()
        self.outputs = [compiled.output(name) for name in MAP_KEYS]

    def __call__(self, image: np.ndarray) -> dict[str, np.ndarray]:
        results = self.request.infer({"image": np.ascontiguousarray(image, np.float32)})
        return {name: np.array(results[port]) for name, port in zip(MAP_KEYS, self.outputs, strict=True)}


@functools.cache
def openvino_core() -> Any:
    """The process's one ``ov.Core``: every model effgrasp compiles (sessions, NNCF's calibration) uses it.

    OpenVINO's CPU plugin (one per ``Core``) gives the thread that creates it an alternate signal stack and,
    when destroyed, unmaps it but restores the previous one only if its own is still current: two plugins
    released in the order they were made leave that thread on unmapped memory, and the next signal with a
    Python handler (torch's SIGCHLD handler once a loader has had workers, Ctrl-C) kills the process with
    SIGSEGV and no traceback (openvino 2026.5, docs/install.md). One Core, kept to the end, makes one plugin."""
    return require_openvino().Core()


def openvino_session(path: str | Path, threads: int | None = None) -> OpenVinoMaps:
    """OpenVINO's CPU plugin running the model file ``path`` (ONNX, or an int8 ``.xml``), ``threads``
    inference threads (None: torch's), latency hint, and f32 as the precision of whatever is not int8 (the
    plugin would pick bf16 on a CPU with AMX: figures would then depend on the host)."""
    require_openvino()
    config = {"INFERENCE_NUM_THREADS": thread_count(threads), "PERFORMANCE_HINT": "LATENCY",
              "INFERENCE_PRECISION_HINT": "f32"}
    return OpenVinoMaps(openvino_core().compile_model(str(path), "CPU", config))


def model_session(path: str | Path, runtime: str, threads: int | None = None) -> OrtMaps | OpenVinoMaps:
    """The session (`OrtMaps` or `OpenVinoMaps`) of a model file for ``runtime``."""
    if runtime == "onnxruntime":
        return OrtMaps(ort_session(path, threads))
    return openvino_session(path, threads)
