"""The Python detector API: grasps from RGB / depth arrays, in pixels and, with intrinsics, in metres.

    from effgrasp.detector import GraspDetector

    detector = GraspDetector.from_checkpoint("weights/effgrasp_lite-rgbd-cornell.ckpt")  # or effgrasp_lite-d.ckpt (depth only)
    grasps = detector.detect(rgb=rgb, depth=depth_mm, depth_scale=0.001,
                             intrinsics={"fx": 615.0, "fy": 615.0, "cx": 319.5, "cy": 239.5})
    best = grasps[0]   # best.position_m (x, y, z) metres, best.yaw radians, best.opening_m metres

Pipeline of one frame (what `effgrasp-predict` runs too):

1. inputs: ``rgb`` ``(H, W, 3)`` uint8 RGB (uint16, grey and RGBA accepted), ``depth`` ``(H, W)`` in any
   numeric dtype, times ``depth_scale`` = metres (uint16 millimetres from a driver: ``depth_scale=0.001``);
   holes (0, NaN, inf) get no weight when the frame is resampled to the network input, where the pixels
   left without a valid neighbour are inpainted (`effgrasp.data.depth.resample_depth`); the metric
   fields ignore them.
2. the eval transform of training (`effgrasp.data.transforms.SampleTransform`, ``augment=False``): a centre
   square crop resized to the network input ``S × S``. Its side is ``crop_size`` when given, else, with
   ``rescale="auto"``, intrinsics, depth and a checkpoint that records its training pixel scale, the side
   at which objects on the table appear at the training scale (see `effgrasp.camera.scale_aware_crop`),
   else the shorter image side.
3. the network, once prepared with `effgrasp.precision.prepare_net`, run by `effgrasp.precision.run_net`
   (channels_last, this hardware's default precision; ``precision=`` overrides), fp32 maps out.
4. `effgrasp.decoding.decode` with the checkpoint's decoder settings; grasps mapped back to input pixels.
5. with ``intrinsics`` and ``depth``: the metric fields (`effgrasp.camera.metric_grasp`) and each grasp's
   gripper command (`effgrasp.gripper.plan_grasps` with the detector's ``gripper``: the fingers recentred on the
   object, the pre-grasp opening wider than the object, both fingers' footprints free down to their depth);
   with the gripper's ``reorder`` (an option) the first grasp whose fingers reach their depth is put first.

Conventions (docs/design.md, "Camera frame (the detector's metric output)"):

- pixels: ``(cx, cy)`` with pixel centres at integer coordinates (the same convention as OpenCV's K and
  the principal point ``(W - 1) / 2`` of an ideal camera); ``angle`` radians in [-π/2, π/2) from the image
  x-axis toward image *up* (counter-clockwise as seen), modulo π.
- camera frame (OpenCV): x right, y down, z out of the lens (forward); metres. ``position_m`` is the
  back-projected grasp centre ``((u - cx) Z / fx, (v - cy) Z / fy, Z)``, ``Z`` the median of the valid
  depths in a ``(2 r + 1)²`` window around the centre (``depth_window`` = r pixels, default 3), clipped to
  the image. A grasp whose window holds no valid depth (holes, or a centre outside the image: the padded
  border of a crop larger than the image) keeps ``position_m`` and the other metric fields None.
- ``yaw``: the right-handed rotation about +z of the opening direction from the camera x-axis, in
  [-π/2, π/2): ``yaw = -angle`` (mod π). The opening direction is ``(cos yaw, sin yaw, 0)`` in the camera frame.
- ``opening_m`` / ``jaw_m``: the pixel lengths back-projected at ``Z`` along their own image directions
  (``length · Z · sqrt((cos a / fx)² + (sin a / fy)²)``).
- ``approach``: ``(0, 0, 1)``, the camera's +z: these are top-down planar grasps along the optical axis.

Intrinsics: a dict (or any object with attributes) ``fx, fy, cx, cy`` in pixels of the image passed, a
3×3 K matrix (``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``), a sequence ``(fx, fy, cx, cy)``, or a camera
file (`effgrasp.camera.load_camera_file`). Bad input raises `effgrasp.errors.InputError` with a one-line message.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from effgrasp.camera import (
    RESCALE_MODES,
    Intrinsics,
    metric_grasp,
    parse_intrinsics,
    plane_depth,
    scale_aware_crop,
)
from effgrasp.data.sample import MODALITY_CHANNELS, network_input
from effgrasp.data.transforms import SampleTransform
from effgrasp.decoding import decode, decode_settings
from effgrasp.errors import InputError
from effgrasp.frame_grasps import commanded_grasps, log_grasps_without_depth, per_frame, pixel_grasps
from effgrasp.frames import as_depth, as_rgb
from effgrasp.geometry import Grasp
from effgrasp.gripper import Gripper
from effgrasp.precision import inference_precision, prepare_net, run_net
from effgrasp.runtime import (
    FP32_LAYERS,
    INT8_SUFFIX,
    check_runtime,
    file_sha256,
    net_session,
    read_sidecar,
    sidecar_matches,
    synthetic_calibration,
    write_sidecar,
)
from effgrasp.sessions import model_session

log = logging.getLogger("effgrasp.detector")


@dataclass
class Detection:
    """What one frame gives: the grasps, the network's maps and the input → network matrix.

    Attributes:
        grasps: best first.
        maps: dict(q, cos, sin, width), each ``(1, 1, S, S)`` float32 (network pixels).
        matrix: ``(3, 3)`` input pixels → network pixels (scale and shift).
        crop_size: side of the centre crop used, input pixels.
    """

    grasps: list[Grasp]
    maps: dict[str, torch.Tensor]
    matrix: np.ndarray
    crop_size: float


# ----------------------------------------------------------------------------------------------- detector


class GraspDetector:
    """A trained grasp network with its preprocessing and decoding, for arrays straight from a camera.

    Args:
        net: the grasp network (eval mode).
        info: the checkpoint's run description (`effgrasp.config.load_checkpoint`): ``data.modality``,
            ``data.output_size``, ``module`` (decoder settings), ``pixel_scale_m``.
        device: torch device for the network.
        precision: any Lightning precision name (`effgrasp.precision.inference_precision`: ``*-mixed``
            autocasts, ``*-true`` casts the net; ``32`` is ``32-true``), or ``"int8"`` on an exported runtime;
            None: this hardware's default. Another name is a one-line `effgrasp.errors.ConfigError` here, not
            at the first frame.
        rescale: ``"auto"`` (resample to the training pixel scale when intrinsics, depth and the
            checkpoint's scale are known) or ``"off"``.
        crop_size: side of the centre crop in input pixels (wins over ``rescale``); None: see the module doc.
        threshold: smallest q of a reported grasp; None: the checkpoint's.
        depth_window: radius (pixels) of the depth median at a grasp centre.
        gripper: the gripper the commands are planned for (`effgrasp.gripper.Gripper`, or its fields as a
            mapping: the ``gripper=`` config group); None: the default gripper.
        runtime: ``"torch"`` (eager PyTorch, ``device`` and ``precision`` as given), ``"onnxruntime"`` or
            ``"openvino"`` (the net exported to ONNX and run on the CPU with torch's thread count,
            `effgrasp.runtime`): ``precision`` None / ``"32-true"`` runs fp32 (ONNX Runtime fp32: 1.03-1.3×
            faster than eager fp32 for ``effgrasp_lite`` on a CPU without bf16 units, `benchmarks/RESULTS.md`),
            ``precision="int8"`` quantises the net statically when the detector is built.
        calibration: int8 only, what the activation ranges are measured on: None (`effgrasp.runtime.
            synthetic_calibration`: built-in synthetic scenes with this checkpoint's modality, size and
            depth normalisation), network inputs ``(N, C, S, S)`` float32, or frames ``[(rgb, depth), ...]``
            (arrays as `detect` takes them, prepared exactly as `detect` prepares them: ``depth *
            calibration_depth_scale`` is metres, checked and holed by `effgrasp.frames.as_depth`, and the crop
            is the one `detect` takes with ``calibration_intrinsics``: with ``rescale="auto"`` it depends on them).
        calibration_depth_scale: the ``depth_scale`` of the calibration frames (uint16 millimetres: 0.001).
        calibration_intrinsics: the camera of the calibration frames (one, or one per frame), as `detect` takes it.
        quantized_to: int8 only: keep the quantised model in this file (``.onnx`` / ``.xml``) instead of a
            temporary one (`write_sidecar` then describes it).
        session: a session of an already quantised model (what `from_checkpoint` passes for a model file
            with its sidecar; ``net`` is then None).

    ``timings`` holds the per-stage wall times (ms) of the last call: ``preprocess``, ``net``, ``decode``,
    ``backproject``.
    """

    def __init__(self, net: nn.Module | None, info: Mapping[str, Any], device: str | torch.device = "cpu",
                 precision: str | None = None, rescale: str = "auto", crop_size: float | None = None,
                 threshold: float | None = None, depth_window: int = 3, runtime: str = "torch",
                 calibration: Any = None, calibration_depth_scale: float = 1.0, calibration_intrinsics: Any = None,
                 quantized_to: str | Path | None = None, session: Any = None,
                 gripper: Gripper | Mapping[str, Any] | None = None) -> None:
        if rescale not in RESCALE_MODES:
            raise InputError(f"rescale={rescale!r}: expected one of {', '.join(RESCALE_MODES)}")
        # one canonical name (`effgrasp.precision.inference_precision`), checked against the runtime and device:
        # ConfigError for a name no check knows, InputError for int8 on torch, another one on an exported runtime
        precision = check_runtime(runtime, precision, device)
        self.device = torch.device(device)
        self.info = dict(info)
        data = self.info.get("data", {}) or {}
        self.modality = str(data.get("modality", "rgbd"))
        self.depth_norm = str(data.get("depth_norm", "mean"))  # checkpoints before depth_norm: mean
        self.output_size = int(data.get("output_size", 300))
        self.runtime = runtime
        self.session = session
        self.calibration: dict[str, Any] | None = None  # int8: the calibration set's description
        self.pixel_scale_m = self.info.get("pixel_scale_m")
        self.precision = {"fp32": "32-true"}.get(precision, precision)
        self.rescale = rescale
        self.crop_size = crop_size
        self.depth_window = int(depth_window)
        self.gripper = Gripper.from_dict(gripper)
        module_cfg = self.info.get("module", {}) or {}
        self.max_width_px = float(module_cfg.get("max_width_px", 150.0))
        self.decode_settings = decode_settings(module_cfg)
        if threshold is not None:
            self.decode_settings["threshold"] = float(threshold)
        self.timings: dict[str, float] = {}
        self.net = net
        if runtime == "torch":
            self.net = prepare_net(net.to(self.device).eval(), precision)
        elif self.session is None:
            inputs = None
            if precision == "int8":
                inputs, self.calibration = self.calibration_inputs(calibration, calibration_depth_scale,
                                                                   calibration_intrinsics)
            self.session = net_session(net.eval(), MODALITY_CHANNELS[self.modality], self.output_size, runtime,
                                       precision, inputs, Path(quantized_to) if quantized_to else None)

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu", precision: str | None = None,
                        cache: bool = False, **kwargs: Any) -> GraspDetector:
        """Load an effgrasp checkpoint (``weights_only``), or a quantised model file (``.onnx`` / ``.xml``
        written by ``effgrasp-export precision=int8``, with its JSON sidecar); ``kwargs`` go to the constructor.

        With ``precision="int8"`` a checkpoint is quantised on load; ``cache=True`` keeps the quantised model
        next to the checkpoint (``<stem>.<runtime>-int8.onnx|xml`` + sidecar) and reuses it while the
        checkpoint's bytes, the calibration set and the crop settings are the same."""
        from effgrasp.config import load_checkpoint

        path = Path(path)
        if path.suffix.lower() in (".onnx", ".xml"):
            return cls.from_quantized(path, device=device, precision=precision, **kwargs)
        runtime = kwargs.get("runtime", "torch")
        cached = path.with_name(f"{path.stem}.{runtime}-int8{INT8_SUFFIX.get(runtime, '')}")
        if (cache and inference_precision(precision) == "int8" and runtime in INT8_SUFFIX
                and kwargs.get("calibration") is None):
            crop = {"crop_size": kwargs.get("crop_size"), "rescale": kwargs.get("rescale", "auto")}
            if cached.is_file() and sidecar_matches(cached, path, runtime, crop):
                return cls.from_quantized(cached, device=device, precision=precision, **kwargs)
            kwargs["quantized_to"] = cached
        net, info = load_checkpoint(path)
        detector = cls(net, info, device=device, precision=precision, **kwargs)
        if kwargs.get("quantized_to"):
            detector.write_sidecar(kwargs["quantized_to"], path)
        return detector

    @classmethod
    def from_quantized(cls, model: str | Path, device: str | torch.device = "cpu", precision: str | None = "int8",
                       runtime: str | None = None, **kwargs: Any) -> GraspDetector:
        """A detector running a quantised model file with its sidecar (`write_sidecar`). ``runtime`` None or
        "torch" (the default of `from_checkpoint`): the sidecar's; another runtime than the sidecar's is refused.
        ``crop_size`` None (or not given) and ``rescale`` not given: the sidecar's, those the model was
        calibrated with; another ``rescale`` than the calibration's is logged as a warning."""
        record = read_sidecar(model)
        if runtime not in (None, "torch", record["runtime"]):
            raise InputError(f"{model}: quantised for runtime={record['runtime']}, not runtime={runtime}")
        precision = inference_precision(precision)
        check_runtime(record["runtime"], "int8" if precision is None else precision, device)
        if precision not in (None, "int8"):
            raise InputError(f"{model}: an int8 model; pass precision=int8 (or none), not precision={precision}")
        kwargs.pop("quantized_to", None)
        kwargs.pop("calibration", None)
        kwargs.pop("calibration_depth_scale", None)
        kwargs.pop("calibration_intrinsics", None)
        given = record.get("input", {}) or {}
        if kwargs.get("crop_size") is None:
            kwargs["crop_size"] = given.get("crop_size")
        calibrated_rescale = given.get("rescale", "auto")
        if kwargs.setdefault("rescale", calibrated_rescale) != calibrated_rescale:
            log.warning("%s: calibrated with rescale=%s, run with rescale=%s: the crops differ from the "
                        "calibration's", model, calibrated_rescale, kwargs["rescale"])
        detector = cls(None, record["info"], device=device, precision="int8", runtime=record["runtime"],
                       session=model_session(model, record["runtime"]), **kwargs)
        detector.calibration = record.get("calibration")
        return detector

    def calibration_inputs(self, calibration: Any, depth_scale: float = 1.0, intrinsics: Any = None
                           ) -> tuple[np.ndarray, dict[str, Any]]:
        """``(network inputs (N, C, S, S) float32, description)`` of a ``calibration`` argument (see the class
        doc); frames go through `_prepare` with ``depth_scale`` and ``intrinsics``, as `detect`'s frames do."""
        if calibration is None:
            data = {"modality": self.modality, "output_size": self.output_size, "depth_norm": self.depth_norm}
            return synthetic_calibration(data)
        if isinstance(calibration, np.ndarray):
            inputs = np.asarray(calibration, np.float32)
            shape = (MODALITY_CHANNELS[self.modality], self.output_size, self.output_size)
            if inputs.ndim != 4 or inputs.shape[1:] != shape or len(inputs) == 0:
                raise InputError(f"calibration inputs have shape {inputs.shape}; expected (N, {', '.join(map(str, shape))})")
            return inputs, {"source": "arrays", "images": len(inputs)}
        frames = list(calibration)
        if not frames:
            raise InputError("calibration: no frames")
        cameras = list(intrinsics) if per_frame(intrinsics, len(frames)) else [intrinsics] * len(frames)
        inputs = [self._prepare(rgb, depth, camera, depth_scale, f"calibration frame {i}")[0]
                  for i, ((rgb, depth), camera) in enumerate(zip(frames, cameras, strict=True))]
        return np.stack(inputs), {"source": "frames", "images": len(inputs), "depth_scale": float(depth_scale),
                                  "intrinsics": intrinsics is not None, "crop_size": self.crop_size,
                                  "rescale": self.rescale}

    def write_sidecar(self, model: str | Path, checkpoint: str | Path | None = None,
                      extra: Mapping[str, Any] | None = None) -> Path:
        """Write the JSON sidecar of the int8 model file ``model`` this detector runs: runtime, precision, the
        input (shape, the crop side and rescale mode it was calibrated with; modality, size, depth
        normalisation), the checkpoint's decode settings, its pixel scale, the calibration set, the layers kept
        fp32 and the checkpoint (path and SHA-256); ``extra`` (plain data) is added as it is."""
        module_cfg = self.info.get("module", {}) or {}
        record = {"runtime": self.runtime, "precision": "int8",
                  "input": {"name": "image", "shape": [None, MODALITY_CHANNELS[self.modality], self.output_size,
                                                       self.output_size],
                            "crop_size": self.crop_size, "rescale": self.rescale},
                  "info": {"data": {"modality": self.modality, "output_size": self.output_size,
                                    "depth_norm": self.depth_norm},
                           "module": decode_settings(module_cfg), "pixel_scale_m": self.pixel_scale_m},
                  "calibration": self.calibration, "fp32_layers": list(FP32_LAYERS),
                  "checkpoint": None if checkpoint is None else {"path": str(checkpoint),
                                                                 "sha256": file_sha256(checkpoint)},
                  **(extra or {})}
        return write_sidecar(model, record)

    @property
    def needs_rgb(self) -> bool:
        return "rgb" in self.modality

    @property
    def needs_depth(self) -> bool:
        return "d" in self.modality

    # -------------------------------------------------------------------- one frame's preprocessing
    def _prepare(self, rgb: Any, depth: Any, intrinsics: Any, depth_scale: float, what: str,
                 depth_in_metres: bool = False) -> tuple[np.ndarray, np.ndarray | None, Intrinsics | None,
                                                          np.ndarray, float]:
        """Validate one frame; returns ``(net input (C, S, S), raw depth metres or None, intrinsics or None,
        input → network matrix, crop side)``."""
        if intrinsics is not None and depth is None:
            raise InputError(f"{what}: intrinsics without depth: metric grasps need a depth image "
                             "(pass depth, or drop intrinsics for pixel grasps)")
        if self.needs_rgb and rgb is None:
            raise InputError(f"{what}: this checkpoint takes modality {self.modality!r}: pass rgb")
        if self.needs_depth and depth is None:
            raise InputError(f"{what}: this checkpoint takes modality {self.modality!r}: pass depth")
        image = as_rgb(rgb, what) if rgb is not None else None
        metres = None
        if depth is not None:
            metres = (np.asarray(depth, np.float32) if depth_in_metres else as_depth(depth, depth_scale, what))
        if image is not None and metres is not None and image.shape[:2] != metres.shape[:2]:
            raise InputError(f"{what}: depth is {metres.shape[1]}x{metres.shape[0]} but rgb is "
                             f"{image.shape[1]}x{image.shape[0]}; give registered images of one size")
        camera = parse_intrinsics(intrinsics) if intrinsics is not None else None
        reference = image if image is not None else metres
        crop = self.crop_size
        if crop is None and self.rescale == "auto" and camera is not None and self.pixel_scale_m:
            crop = scale_aware_crop(self.output_size, float(self.pixel_scale_m), camera, plane_depth(metres))
        transform = SampleTransform(output_size=self.output_size, crop_size=crop, augment=False)
        net_rgb = image if self.needs_rgb else None
        net_depth = metres if self.needs_depth else None  # holes: resample_depth, in the transform
        warped = transform(net_rgb, net_depth, None, np.zeros((0, 4, 2), np.float32), index=0)
        side = float(crop) if crop is not None else float(min(reference.shape[:2]))
        return network_input(warped.rgb, warped.depth, self.modality, self.depth_norm), metres, camera, warped.matrix, side

    # -------------------------------------------------------------------- batches
    def infer_batch(self, rgbs: Sequence[Any] | None = None, depths: Sequence[Any] | None = None, k: int = 5,
                    intrinsics: Any = None, depth_scale: float = 1.0, names: Sequence[str] | None = None,
                    depth_in_metres: bool = False) -> list[Detection]:
        """`Detection`s of a batch of frames (any sizes; one forward pass for all).

        Args:
            rgbs, depths: sequences of arrays (or None / a sequence holding None where not used).
            intrinsics: one camera for all frames, or a sequence with one per frame.
            names: what error messages call each frame (default ``frame i``).
            depth_in_metres: the depths are already validated metres with NaN holes (`effgrasp.frames.as_depth`'s output).
        """
        count = len(rgbs) if rgbs is not None else len(depths) if depths is not None else 0
        if count == 0:
            return []
        rgbs = list(rgbs) if rgbs is not None else [None] * count
        depths = list(depths) if depths is not None else [None] * count
        if len(rgbs) != len(depths):
            raise InputError(f"{len(rgbs)} rgb frames but {len(depths)} depth frames")
        cameras = list(intrinsics) if per_frame(intrinsics, count) else [intrinsics] * count
        names = list(names) if names is not None else [f"frame {i}" for i in range(count)]
        started = time.perf_counter()
        prepared = [self._prepare(rgbs[i], depths[i], cameras[i], depth_scale, names[i], depth_in_metres)
                    for i in range(count)]
        batch = torch.from_numpy(np.stack([p[0] for p in prepared])).to(self.device)
        t_net = time.perf_counter()
        if self.session is not None:
            maps = {name: torch.from_numpy(v) for name, v in self.session(batch.numpy()).items()}
        else:
            with torch.no_grad():
                maps = run_net(self.net, batch, self.precision)
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        t_decode = time.perf_counter()
        rows = decode(maps, k=int(k), **self.decode_settings).cpu()
        t_back = time.perf_counter()
        detections = []
        for i, (_, metres, camera, matrix, side) in enumerate(prepared):
            grasps = pixel_grasps(rows[i], matrix)
            if camera is not None:
                grasps = [metric_grasp(g, metres, camera, self.depth_window) for g in grasps]
                log_grasps_without_depth(grasps, names[i], self.depth_window)
                grasps = commanded_grasps(grasps, metres, camera, self.gripper)
            frame_maps = {key: value[i:i + 1].cpu() for key, value in maps.items()}
            detections.append(Detection(grasps, frame_maps, matrix, side))
        done = time.perf_counter()
        self.timings = {"preprocess": (t_net - started) * 1e3, "net": (t_decode - t_net) * 1e3,
                        "decode": (t_back - t_decode) * 1e3, "backproject": (done - t_back) * 1e3}
        return detections

    def detect_batch(self, rgbs: Sequence[Any] | None = None, depths: Sequence[Any] | None = None, k: int = 5,
                     intrinsics: Any = None, depth_scale: float = 1.0) -> list[list[Grasp]]:
        """`detect` for a batch of frames (one forward pass); one list of grasps per frame."""
        return [d.grasps for d in self.infer_batch(rgbs, depths, k, intrinsics, depth_scale)]

    def detect(self, rgb: Any = None, depth: Any = None, k: int = 5, intrinsics: Any = None,
               depth_scale: float = 1.0) -> list[Grasp]:
        """The top-``k`` grasps of one frame, best first (see the module doc for inputs and conventions).

        Args:
            rgb: ``(H, W, 3)`` uint8 RGB (when the checkpoint's modality uses colour).
            depth: ``(H, W)`` depth; ``depth * depth_scale`` is metres (uint16 mm: ``depth_scale=0.001``).
            k: number of grasps.
            intrinsics: ``fx, fy, cx, cy`` (dict or object), a 3×3 K or ``(fx, fy, cx, cy)``; with depth it
                adds the metric fields and enables ``rescale="auto"``.
        """
        return self.infer_batch([rgb], [depth], k, intrinsics, depth_scale)[0].grasps
