"""Which runtime and precision an exported grasp network runs at, and its static int8: calibration,
quantisation and the quantised model's sidecar. The sessions themselves (the ONNX export, ONNX Runtime,
OpenVINO) are `effgrasp.sessions`.

Below the entry points: `effgrasp.export`, `effgrasp.predict` and `effgrasp.detector` import from here;
this module imports none of them (nor Lightning).

- ``runtime="onnxruntime"``, fp32: `effgrasp.sessions.onnx_session` (the net exported by
  `effgrasp.sessions.export_onnx` through a temporary file; intra-op threads = torch's, one inter-op thread,
  no spinning threads).
- ``runtime="onnxruntime"``, int8: `quantize_onnxruntime`, ONNX Runtime's static QDQ quantisation (uint8
  activations, int8 per-channel weights, min/max calibration).
- ``runtime="openvino"``, fp32 or int8: `effgrasp.sessions.openvino_session` of the ONNX graph, or of the
  graph quantised by `quantize_openvino` (NNCF post-training quantisation, per-channel weights). OpenVINO and
  NNCF are the ``effgrasp[int8]`` extra: without them this runtime is a one-line `InputError`.
- `net_session`: a net on either runtime at either precision (exported, quantised when int8, loaded).

Both int8 paths calibrate on network inputs ``(N, C, S, S)`` float32: by default `synthetic_calibration`,
a few hundred built-in randomised synthetic scenes of table-top views (`CALIBRATION_VIEW`: the table fills
the view, as a camera over a work surface sees it; no floor or wall beyond a table edge, whose depth steps
would set the activation ranges) read exactly as training reads them (the checkpoint's modality, size and
depth normalisation, stereo depth); the layers named by `FP32_LAYERS` stay fp32. Every ONNX Runtime session
and NNCF's calibration run on `effgrasp.sessions.thread_count` threads (torch's, which follow
``OMP_NUM_THREADS``). A quantised model is a file (``.onnx`` for ONNX Runtime, ``.xml`` + ``.bin`` for
OpenVINO) with a JSON sidecar named after it (`sidecar_path`: ``net.onnx.json``; `write_sidecar` /
`read_sidecar`) that holds what the detector needs to run it.

Every session is called as ``session(image)`` with ``image`` ``(B, C, S, S)`` float32 and returns
``{"q", "cos", "sin", "width"}``, each ``(B, 1, S, S)`` float32 numpy.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import re
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from effgrasp.errors import InputError
from effgrasp.precision import INT8, inference_precision
from effgrasp.sessions import (
    OpenVinoMaps,
    OrtMaps,
    export_onnx,
    model_session,
    onnx_session,
    openvino_core,
    openvino_session,
    ort_options,
    require_openvino,
    thread_count,
)

log = logging.getLogger("effgrasp.runtime")

RUNTIMES = ("torch", "onnxruntime", "openvino")
EXPORTED_RUNTIMES = ("onnxruntime", "openvino")  # the runtimes that run the exported graph
EXPORTED_PRECISIONS = ("fp32", "int8")
FP32_NAMES = (None, "32-true")  # the canonical precisions (`inference_precision`) an exported runtime runs as fp32
INT8_SUFFIX = {"onnxruntime": ".onnx", "openvino": ".xml"}
SIDECAR_FORMAT = "effgrasp-quantized/1"
# Calibration by default: this many built-in randomised synthetic scenes (one image each), this seed, these
# views (`CALIBRATION_VIEWS`); the export's check runs on `GATE_SCENES` other ones (`GATE_SEED`).
CALIBRATION_SCENES = 300
CALIBRATION_SEED = 9_001
CALIBRATION_VIEW = "tabletop"
GATE_SCENES = 16
GATE_SEED = 9_002
# Graph nodes (substrings of their ONNX names) that the int8 paths keep fp32: EffGraspNet's full-resolution
# input block ``down1`` (the other nets have no such node: all int8). Its input, the normalised depth, spans
# what the calibration frames span while a frame's own structure lies in a small part of it; quantised, the
# block sees it in a few levels. What it costs and buys is measured by `experiments.int8_accuracy` with
# ``--fp32-layers none`` against the default (docs/speed.md); tests/test_int8.py checks that the block's
# convolutions stay fp32 in both runtimes' models.
FP32_LAYERS: tuple[str, ...] = ("/down1/",)


# ----------------------------------------------------------------------------------------------- choices


def check_runtime(runtime: str, precision: Any, device: str | torch.device = "cpu") -> str | None:
    """Validate a runtime / precision / device choice; returns the precision the runtime runs.

    Args:
        runtime: one of `RUNTIMES`.
        precision: anything `effgrasp.precision.inference_precision` names (None, ``"int8"``, a Lightning
            precision or alias, ``32`` as Hydra gives it): exported runtimes run None / ``32-true`` (fp32)
            and ``int8``; ``runtime="torch"`` any Lightning precision.
        device: the torch device; the exported runtimes run on the CPU only.
    Returns:
        ``"fp32"`` or ``"int8"`` for an exported runtime; for torch the canonical Lightning name (or None).
    Raises:
        ConfigError: a precision name that `inference_precision` does not know (``"fp32"`` included).
        InputError: one line, for an unknown runtime, int8 on torch, another precision or a non-CPU device
            on an exported runtime.
    """
    if runtime not in RUNTIMES:
        raise InputError(f"runtime={runtime!r}: expected one of {', '.join(RUNTIMES)}")
    canonical = inference_precision(precision)
    if runtime == "torch":
        if canonical == INT8:
            raise InputError("precision=int8 runs on runtime=onnxruntime or runtime=openvino, not runtime=torch")
        return canonical
    if canonical not in FP32_NAMES + (INT8,) or torch.device(device).type != "cpu":
        raise InputError(f"runtime={runtime} runs fp32 on the CPU (precision 32-true) or int8: got device={device}, "
                         f"precision={precision} (use runtime=torch for these)")
    return "int8" if canonical == INT8 else "fp32"


# ----------------------------------------------------------------------------------------------- calibration


def cache_root() -> Path:
    """Where effgrasp keeps generated files between runs: ``$EFFGRASP_CACHE``, default ``~/.cache/effgrasp``."""
    return Path(os.environ.get("EFFGRASP_CACHE", Path.home() / ".cache" / "effgrasp"))


# The looks of the scenes the shipped checkpoints were trained on (`effgrasp.synth.randomize.Randomization`
# before the object families and textured looks of issue 41): random_urdfs meshes only, plain objects, no
# shadows, exposure or blur, that light. The int8 figures of docs/results/int8.md were calibrated on them; the
# new looks moved a tiny net's int8 top-1 by 2 of 50 held-out scenes (tests/test_int8.py), so the calibration
# keeps them until a calibration on the new looks is measured.
TRAINED_LOOKS: dict[str, Any] = {"tall_box": 0.0, "thin": 0.0, "long_middle": 0.0, "table_neutral": 0.0,
                                 "background_texture": 0.0, "object_texture": 0.0, "dark_object": 0.0,
                                 "shiny_object": 0.0, "light_elevation_deg": (35.0, 90.0),
                                 "light_intensity": (0.4, 0.8), "ambient": (0.4, 0.8), "light_specular": (0.0, 0.0),
                                 "shadow": 0.0, "exposure": (1.0, 1.0), "blur": 0.0}
# Which scenes a calibration set shows (`Randomization` fields over its defaults): "randomized" the ranges the
# shipped checkpoints were trained on; "tabletop" the same with the table endless (no floor, wall or floor
# clutter in view: the views of a table-top camera).
CALIBRATION_VIEWS: dict[str, dict[str, Any]] = {"randomized": dict(TRAINED_LOOKS),
                                                "tabletop": {**TRAINED_LOOKS, "table_finite": 0.0}}


def default_calibration(scenes: int | None = None, seed: int | None = None, view: str | None = None) -> dict[str, Any]:
    """The description (plain data, what a sidecar records) of the built-in synthetic calibration set: source,
    scenes (`CALIBRATION_SCENES`), seed (`CALIBRATION_SEED`), view (`CALIBRATION_VIEW`), object family,
    randomisation and depth file; None arguments take the defaults."""
    view = CALIBRATION_VIEW if view is None else str(view)
    if view not in CALIBRATION_VIEWS:
        raise InputError(f"calibration view {view!r}: expected one of {', '.join(CALIBRATION_VIEWS)}")
    return {"source": "synthetic", "scenes": CALIBRATION_SCENES if scenes is None else int(scenes),
            "seed": CALIBRATION_SEED if seed is None else int(seed), "view": view, "objects": "train",
            "randomize": True, "depth": "stereo"}


def synthetic_calibration(data: Mapping[str, Any], scenes: int | None = None, seed: int | None = None,
                          root: str | Path | None = None, view: str | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """Calibration inputs from built-in randomised synthetic scenes, as training and the detector feed the net.

    Args:
        data: a checkpoint's data settings (``modality``, ``output_size``, ``depth_norm``).
        scenes: how many scenes (one image each) of the train object family, rendered at ``output_size`` px
            (None: `CALIBRATION_SCENES`).
        seed: the scenes' seed (None: `CALIBRATION_SEED`).
        root: their folder (None: ``cache_root()/calibration/<size>px-<scenes>-seed<seed>-<view>``, reused by
            `effgrasp.synth.generate.ensure_scenes` when it holds this very set).
        view: which views (`CALIBRATION_VIEWS`; None: `CALIBRATION_VIEW`).
    Returns:
        ``(inputs (N, C, S, S) float32, description)``: `default_calibration`'s description, with ``images``.
    """
    from effgrasp.data.jacquard import JacquardDataset
    from effgrasp.synth.generate import ensure_scenes
    from effgrasp.synth.randomize import Randomization

    described = default_calibration(scenes, seed, view)
    scenes, seed, view = described["scenes"], described["seed"], described["view"]
    size, modality = int(data.get("output_size", 300)), str(data.get("modality", "rgbd"))
    depth_norm = str(data.get("depth_norm", "mean"))
    own = root is None  # effgrasp's own cache folder: another set there (an older generator's) is replaced
    root = Path(root) if root is not None else cache_root() / "calibration" / f"{size}px-{scenes}-seed{seed}-{view}"
    ensure_scenes(root, scenes, regenerate=own, res=size, seed=seed, objects="train", randomize=True, progress=False,
                  randomization=Randomization(**CALIBRATION_VIEWS[view]))
    dataset = JacquardDataset(root, output_size=size, modality=modality, depth="stereo", depth_norm=depth_norm,
                              cache=None)
    inputs = np.stack([dataset[index]["image"].numpy() for index in range(len(dataset))]).astype(np.float32)
    return inputs, {**described, "images": len(inputs)}


def gate_inputs(data: Mapping[str, Any]) -> tuple[np.ndarray, dict[str, Any]]:
    """Network inputs the built-in calibration never saw, for the export's check: `GATE_SCENES` scenes of the
    default views with seed `GATE_SEED` (`synthetic_calibration`)."""
    return synthetic_calibration(data, scenes=GATE_SCENES, seed=GATE_SEED)


def batches(inputs: np.ndarray) -> Iterator[np.ndarray]:
    """The calibration inputs one at a time as ``(1, C, S, S)`` float32 arrays."""
    for index in range(len(inputs)):
        yield np.ascontiguousarray(inputs[index:index + 1], np.float32)


# ----------------------------------------------------------------------------------------------- int8


def fp32_nodes(onnx_path: Path, patterns: Sequence[str]) -> list[str]:
    """Names of the ONNX graph's nodes whose name contains one of ``patterns`` (kept fp32)."""
    import onnx

    graph = onnx.load(str(onnx_path), load_external_data=False).graph
    return [node.name for node in graph.node if any(pattern in node.name for pattern in patterns)]


def ort_calibration_ranges(prepared: Path, inputs: np.ndarray, folder: Path, threads: int | None = None) -> Path:
    """ONNX Runtime's min/max ranges of the tensors it quantises, collected on ``inputs`` ``(N, C, S, S)`` in a
    session with `ort_options` (``threads``); written as ORT's calibration cache (``folder/ranges.json``).

    ``quantize_static`` calibrates in a session of its own with ORT's default options, every core whatever
    ``OMP_NUM_THREADS`` says; this is its calibrator (`MinMaxCalibrater`, the same tensors and reductions)
    with the thread count passed through, and ``quantize_static`` reads the ranges from the cache instead."""
    import onnxruntime as ort
    from onnxruntime.quantization.calibrate import MinMaxCalibrater, save_tensors_data
    from onnxruntime.quantization.registry import QDQRegistry, QLinearOpsRegistry

    class Calibrater(MinMaxCalibrater):
        def create_inference_session(self) -> None:
            options = ort_options(threads)
            options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL  # as ORT's own
            self.infer_session = ort.InferenceSession(self.augmented_model_path, options,
                                                      providers=self.execution_providers)

    class Reader:
        def __init__(self) -> None:
            self.items = batches(inputs)

        def get_next(self) -> dict[str, np.ndarray] | None:
            item = next(self.items, None)
            return None if item is None else {"image": item}

    op_types = sorted(set(QLinearOpsRegistry) | set(QDQRegistry))  # quantize_static's default list
    calibrator = Calibrater(prepared, op_types, augmented_model_path=str(folder / "augmented.onnx"))
    calibrator.augment_graph()
    calibrator.create_inference_session()
    calibrator.collect_data(Reader())
    cache = folder / "ranges.json"
    save_tensors_data(calibrator.compute_data(), cache)
    return cache


def quantize_onnxruntime(fp32_onnx: Path, out: Path, inputs: np.ndarray, keep_fp32: Sequence[str] = FP32_LAYERS,
                         threads: int | None = None) -> Path:
    """ONNX Runtime static QDQ int8 of the fp32 graph ``fp32_onnx``, written to ``out`` (.onnx).

    uint8 activations, int8 per-channel weights, min/max ranges from ``inputs`` ``(N, C, S, S)``
    (`ort_calibration_ranges`, ``threads`` intra-op threads); the nodes whose names contain one of
    ``keep_fp32`` are not quantised."""
    from onnxruntime.quantization import QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as folder:
        prepared = Path(folder) / "prepared.onnx"
        quant_pre_process(str(fp32_onnx), str(prepared), skip_symbolic_shape=True)
        ranges = ort_calibration_ranges(prepared, inputs, Path(folder), threads)
        quantize_static(str(prepared), str(out), None, quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        nodes_to_exclude=fp32_nodes(prepared, keep_fp32), calibration_cache_path=ranges)
    return out


@contextlib.contextmanager
def nncf_threads(threads: int | None = None) -> Iterator[None]:
    """Within the block NNCF compiles the models it infers while quantising (statistics, bias correction) with
    ``threads`` inference threads (`thread_count`) and f32 precision; by itself it passes only the precision,
    so OpenVINO takes every core whatever ``OMP_NUM_THREADS`` says. They are compiled on `openvino_core`."""
    require_openvino()
    from nncf.openvino import engine

    original = engine.OVNativeEngine.__init__

    def compile_with_threads(self: Any, model: Any, use_fp32_precision: bool = True) -> None:
        config: dict[str, Any] = {"INFERENCE_NUM_THREADS": thread_count(threads)}
        if use_fp32_precision:
            config["INFERENCE_PRECISION_HINT"] = "f32"
        compiled = openvino_core().compile_model(model, "CPU", config)
        self.engine = engine.OVCompiledModelEngine(compiled, engine.model_has_state(model))

    engine.OVNativeEngine.__init__ = compile_with_threads
    try:
        yield
    finally:
        engine.OVNativeEngine.__init__ = original


def quantize_openvino(fp32_onnx: Path, out: Path, inputs: np.ndarray, keep_fp32: Sequence[str] = FP32_LAYERS,
                      threads: int | None = None) -> Path:
    """OpenVINO + NNCF post-training int8 of the fp32 graph ``fp32_onnx``, written to ``out`` (.xml + .bin).

    NNCF's default preset (per-channel symmetric int8 weights, per-tensor activations) with the activation
    ranges taken as the min / max over all of ``inputs`` ``(N, C, S, S)``, as ONNX Runtime's (NNCF's default,
    the mean of the per-image extremes, clips the rare large activations). The operations whose names contain
    one of ``keep_fp32`` stay fp32. NNCF's inference runs with ``threads`` threads (`nncf_threads`)."""
    ov = require_openvino()
    import nncf
    from nncf.quantization.advanced_parameters import AdvancedQuantizationParameters
    from nncf.quantization.range_estimator import RangeEstimatorParametersSet

    nncf.set_log_level(logging.WARNING)
    model = ov.convert_model(str(fp32_onnx))
    advanced = AdvancedQuantizationParameters(activations_range_estimator_params=RangeEstimatorParametersSet.MINMAX)
    ignored = nncf.IgnoredScope(patterns=[f".*{re.escape(pattern)}.*" for pattern in keep_fp32], validate=False)
    with nncf_threads(threads):
        quantized = nncf.quantize(model, nncf.Dataset(list(batches(inputs))), subset_size=len(inputs),
                                  ignored_scope=ignored, advanced_parameters=advanced)
    out.parent.mkdir(parents=True, exist_ok=True)
    ov.save_model(quantized, str(out), compress_to_fp16=False)
    return out


def quantize(fp32_onnx: Path, out: Path, runtime: str, inputs: np.ndarray,
             keep_fp32: Sequence[str] = FP32_LAYERS, threads: int | None = None) -> Path:
    """`quantize_onnxruntime` or `quantize_openvino` by ``runtime``; ``out`` gets the runtime's suffix."""
    out = Path(out).with_suffix(INT8_SUFFIX[runtime])
    if runtime == "onnxruntime":
        return quantize_onnxruntime(fp32_onnx, out, inputs, keep_fp32, threads)
    return quantize_openvino(fp32_onnx, out, inputs, keep_fp32, threads)


def net_session(net: nn.Module, in_channels: int, size: int, runtime: str, precision: str,
                inputs: np.ndarray | None = None, out: Path | None = None,
                threads: int | None = None, keep_fp32: Sequence[str] = FP32_LAYERS) -> OrtMaps | OpenVinoMaps:
    """A session of ``net`` on an exported runtime, at ``precision`` ``"fp32"`` or ``"int8"``.

    Args:
        net: the fp32 grasp network; in_channels, size: its input ``(B, C, size, size)``.
        runtime: ``"onnxruntime"`` or ``"openvino"``.
        inputs: int8 only: the calibration inputs ``(N, C, size, size)``.
        out: int8 only: where to keep the quantised model (None: a temporary file, gone after loading).
        threads: intra-op threads (None: torch's).
        keep_fp32: int8 only: the node-name patterns left fp32 (`FP32_LAYERS`).
    """
    if runtime == "onnxruntime" and precision == "fp32":
        return OrtMaps(onnx_session(net, in_channels, size, threads))
    if runtime == "openvino":
        require_openvino()
    with tempfile.TemporaryDirectory() as folder:
        fp32 = Path(folder) / "net.onnx"
        export_onnx(net, fp32, in_channels, size)
        if precision == "fp32":
            return openvino_session(fp32, threads)
        if inputs is None:
            raise InputError("precision=int8: no calibration inputs")
        model = quantize(fp32, out if out is not None else Path(folder) / "int8", runtime, inputs, keep_fp32, threads)
        return model_session(model, runtime, threads)


# ----------------------------------------------------------------------------------------------- sidecar


def sidecar_path(model: str | Path) -> Path:
    """The JSON sidecar of a quantised model file: the model's own name plus ``.json`` (``net.onnx.json``,
    ``net.xml.json``), so that an ONNX Runtime and an OpenVINO export to one ``out`` keep one sidecar each."""
    return Path(f"{model}.json")


def legacy_sidecar_path(model: str | Path) -> Path:
    """Where sidecars were written before `sidecar_path` named them per file: ``<model without suffix>.json``
    (shared by ``net.onnx`` and ``net.xml``; read only when its runtime matches the model's suffix)."""
    return Path(model).with_suffix(".json")


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes (what ties a cached quantised model to its checkpoint)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_sidecar(model: str | Path, record: Mapping[str, Any]) -> Path:
    """Write ``record`` (plain JSON data) as the sidecar of ``model``, tagged with `SIDECAR_FORMAT`."""
    path = sidecar_path(model)
    path.write_text(json.dumps({"format": SIDECAR_FORMAT, **record}, indent=2, default=float) + "\n")
    return path


def read_sidecar(model: str | Path) -> dict[str, Any]:
    """The sidecar record of a quantised model file (`sidecar_path`; a `legacy_sidecar_path` one when there is
    none). `InputError` when it is missing, not a sidecar, or written for a runtime whose models have another
    suffix than ``model`` (an ``.onnx`` file is never run by OpenVINO's sidecar, nor an ``.xml`` by ONNX
    Runtime's)."""
    path = sidecar_path(model)
    if not path.is_file() and legacy_sidecar_path(model).is_file():
        path = legacy_sidecar_path(model)
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise InputError(f"{model}: no readable sidecar {path.name} beside it ({type(err).__name__}); "
                         "write quantised models with effgrasp-export precision=int8") from err
    if not isinstance(record, dict) or record.get("format") != SIDECAR_FORMAT:
        raise InputError(f"{path}: not an effgrasp quantised-model sidecar (format {SIDECAR_FORMAT})")
    suffix = INT8_SUFFIX.get(str(record.get("runtime")))
    if suffix != Path(model).suffix.lower():
        raise InputError(f"{path}: describes a runtime={record.get('runtime')} model ({suffix} file), not {model}; "
                         "export it again with effgrasp-export precision=int8")
    return record


def sidecar_matches(model: str | Path, checkpoint: str | Path, runtime: str,
                    crop: Mapping[str, Any] | None = None) -> bool:
    """True when the sidecar of the cached int8 ``model`` records ``runtime``, the default synthetic calibration
    (`default_calibration`), `FP32_LAYERS`, the very bytes of ``checkpoint`` and (when given) the ``crop``
    settings ``{"crop_size", "rescale"}`` the detector asks for."""
    try:
        record = read_sidecar(model)
    except InputError:
        return False
    calibration = dict(record.get("calibration") or {})
    calibration.pop("images", None)
    given = record.get("input") or {}
    same_crop = crop is None or all(given.get(key) == value for key, value in crop.items())
    return (record.get("runtime") == runtime and list(record.get("fp32_layers", [])) == list(FP32_LAYERS)
            and calibration == default_calibration() and same_crop
            and (record.get("checkpoint") or {}).get("sha256") == file_sha256(checkpoint))
