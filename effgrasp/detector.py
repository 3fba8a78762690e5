"""The Python detector API: grasps from RGB / depth arrays, in pixels and, with intrinsics, in metres.

    from effgrasp.detector import GraspDetector

    detector = GraspDetector.from_checkpoint("weights/effgrasp_lite-d-cornell.ckpt")  # or effgrasp_lite-d.ckpt
    grasps = detector.detect(rgb=rgb, depth=depth_mm, depth_scale=0.001,
                             intrinsics={"fx": 615.0, "fy": 615.0, "cx": 319.5, "cy": 239.5})
    best = grasps[0]   # best.position_m (x, y, z) metres, best.yaw radians, best.opening_m metres

Pipeline of one frame (what `effgrasp-predict` runs too):

1. inputs: ``rgb`` ``(H, W, 3)`` uint8 RGB (uint16, grey and RGBA accepted), ``depth`` ``(H, W)`` in any
   numeric dtype, times ``depth_scale`` = metres (uint16 millimetres from a driver: ``depth_scale=0.001``);
   holes (0, NaN, inf) get no weight when the frame is resampled to the network input, where the pixels
   left without a valid neighbour are inpainted (`effgrasp.data.transforms.resample_depth`); the metric
   fields ignore them.
2. the eval transform of training (`effgrasp.data.transforms.SampleTransform`, ``augment=False``): a centre
   square crop resized to the network input ``S × S``. Its side is ``crop_size`` when given, else, with
   ``rescale="auto"``, intrinsics, depth and a checkpoint that records its training pixel scale, the side
   at which objects on the table appear at the training scale (see `effgrasp.camera.scale_aware_crop`),
   else the shorter image side.
3. the network, once prepared with `effgrasp.precision.prepare_net`, run by `effgrasp.precision.run_net`
   (channels_last, this hardware's default precision; ``precision=`` overrides), fp32 maps out.
4. `effgrasp.decoding.decode` with the checkpoint's decoder settings; grasps mapped back to input pixels.
5. with ``intrinsics`` and ``depth``: the metric fields (`effgrasp.camera.metric_grasp`).

Conventions (DESIGN.md, "Precision, weights and the camera frame"):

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

import json
import logging
import math
import numbers
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from effgrasp.camera import Intrinsics, metric_grasp, parse_intrinsics, plane_depth, scale_aware_crop
from effgrasp.data.sample import MODALITY_CHANNELS, network_input
from effgrasp.data.transforms import SampleTransform
from effgrasp.decoding import decode, decode_settings
from effgrasp.errors import InputError
from effgrasp.geometry import Grasp
from effgrasp.precision import canonical_precision, prepare_net, run_net

log = logging.getLogger("effgrasp.detector")

RESCALE_MODES = ("auto", "off")
RUNTIMES = ("torch", "onnxruntime")
# Median depth above / below this many metres after ``depth_scale`` means the units are wrong.
MAX_PLAUSIBLE_DEPTH_M = 20.0
MIN_PLAUSIBLE_DEPTH_M = 0.02


# ----------------------------------------------------------------------------------------------- inputs


def as_rgb(rgb: Any, what: str = "rgb") -> np.ndarray:
    """An RGB array as ``(H, W, 3)`` uint8 (uint16 divided by 257; grey replicated; alpha dropped).

    Channel order is taken as given (RGB); for OpenCV's BGR arrays pass ``bgr[..., ::-1]``.
    """
    image = np.asarray(rgb)
    if image.dtype == np.uint16:
        image = (image / 257.0).round().astype(np.uint8)
    if image.dtype != np.uint8:
        raise InputError(f"{what}: RGB image of dtype {image.dtype}; expected 8- or 16-bit")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    elif image.ndim != 3 or image.shape[2] not in (3, 4):
        raise InputError(f"{what}: RGB image has shape {image.shape}; expected (H, W, 3)")
    return np.ascontiguousarray(image[..., :3])


def check_depth_scale(depth_scale: Any, what: str = "depth") -> float:
    """``depth_scale`` (metres per stored depth unit) as a float: any finite real number > 0, numpy scalars
    included; `InputError` naming ``what`` otherwise (booleans and strings too)."""
    real = isinstance(depth_scale, numbers.Real) and not isinstance(depth_scale, (bool, np.bool_))
    if not (real and math.isfinite(depth_scale) and depth_scale > 0):
        raise InputError(f"{what}: depth_scale={depth_scale!r}; expected a number > 0 (metres per stored unit)")
    return float(depth_scale)


def as_depth(depth: Any, depth_scale: float = 1.0, what: str = "depth") -> np.ndarray:
    """A depth array times ``depth_scale`` as ``(H, W)`` float32 metres, holes (0, NaN, inf) kept as NaN.

    Refuses (with `InputError`): 8-bit or non-numeric data, a non-(H, W) shape, no valid pixel, and a
    median depth outside [`MIN_PLAUSIBLE_DEPTH_M`, `MAX_PLAUSIBLE_DEPTH_M`] (wrong units or scale).
    """
    depth = np.asarray(depth)
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[..., 0]
    if depth.ndim != 2:
        raise InputError(f"{what}: depth has shape {depth.shape}; expected a single-channel (H, W) image")
    if depth.dtype == np.uint8:
        raise InputError(f"{what}: 8-bit depth cannot hold metric depth; give float metres or 16-bit millimetres "
                         "with depth_scale=0.001")
    if depth.dtype == np.bool_ or not (np.issubdtype(depth.dtype, np.floating)
                                       or np.issubdtype(depth.dtype, np.integer)):
        raise InputError(f"{what}: depth of dtype {depth.dtype}; expected float or 16-bit integers")
    depth_scale = check_depth_scale(depth_scale, what)
    metres = depth.astype(np.float32) * np.float32(depth_scale)
    valid = np.isfinite(metres) & (metres > 0)
    if not valid.any():
        raise InputError(f"{what}: depth has no valid pixel (all NaN or zero)")
    metres[~valid] = np.nan
    median = float(np.median(metres[valid]))
    if median > MAX_PLAUSIBLE_DEPTH_M:
        raise InputError(f"{what}: median depth {median:.1f} m after depth_scale={depth_scale:g} is implausible; "
                         "for depth in millimetres pass depth_scale=0.001")
    if median < MIN_PLAUSIBLE_DEPTH_M:
        raise InputError(f"{what}: median depth {median:.4f} m after depth_scale={depth_scale:g} is implausible; "
                         "depth stored in metres needs depth_scale=1 (0.001 is for millimetres)")
    return metres


def data_pixel_scale(data: Mapping[str, Any]) -> float | None:
    """Metres per network-input pixel at the object plane of a data config's training images, when known.

    Synthetic scenes (a ``scene.json`` under ``data.root/*/``): ``eye_z / fx`` (the camera looks straight
    down at the plane z = 0) times the eval resize factor ``crop / output_size`` (``crop`` the dataset's
    ``crop_size``, else the shorter image side). Cornell and Jacquard record no camera: None (the detector
    then never rescales; see README "Use it on your robot"). Domain-randomised scenes (``scene.json`` with a
    ``randomization`` entry) span a range of scales on purpose: None too, as no single training scale exists.
    """
    root = data.get("root")
    if not root:
        return None
    scenes = sorted(Path(str(root)).glob("*/scene.json"))[:1]
    if not scenes:
        return None
    try:
        scene = json.loads(scenes[0].read_text())
        if scene.get("randomization"):
            return None
        camera = scene["camera"]
        metres_per_px = float(camera["eye"][2]) / float(camera["fx"])
        crop = (data.get("dataset") or {}).get("crop_size") or min(int(camera["width"]), int(camera["height"]))
        return metres_per_px * float(crop) / float(data.get("output_size", 300))
    except (OSError, KeyError, TypeError, ValueError, IndexError):
        return None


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
        precision: any Lightning precision name (`effgrasp.precision.canonical_precision`: ``*-mixed``
            autocasts, ``*-true`` casts the net); None: this hardware's default. Another name is a
            one-line `effgrasp.errors.ConfigError` here, not at the first frame.
        rescale: ``"auto"`` (resample to the training pixel scale when intrinsics, depth and the
            checkpoint's scale are known) or ``"off"``.
        crop_size: side of the centre crop in input pixels (wins over ``rescale``); None: see the module doc.
        threshold: smallest q of a reported grasp; None: the checkpoint's.
        depth_window: radius (pixels) of the depth median at a grasp centre.
        runtime: ``"torch"`` (eager PyTorch, ``device`` and ``precision`` as given) or ``"onnxruntime"``
            (the net exported to ONNX through a temporary file and run by ONNX Runtime on the CPU, fp32,
            torch's thread count: 1.03-1.3× faster than eager fp32 for ``effgrasp_lite`` on a CPU without
            bf16 units, `benchmarks/RESULTS.md`).

    ``timings`` holds the per-stage wall times (ms) of the last call: ``preprocess``, ``net``, ``decode``,
    ``backproject``.
    """

    def __init__(self, net: nn.Module, info: Mapping[str, Any], device: str | torch.device = "cpu",
                 precision: str | None = None, rescale: str = "auto", crop_size: float | None = None,
                 threshold: float | None = None, depth_window: int = 3, runtime: str = "torch") -> None:
        if rescale not in RESCALE_MODES:
            raise InputError(f"rescale={rescale!r}: expected one of {', '.join(RESCALE_MODES)}")
        if runtime not in RUNTIMES:
            raise InputError(f"runtime={runtime!r}: expected one of {', '.join(RUNTIMES)}")
        self.device = torch.device(device)
        if precision is not None:
            precision = canonical_precision(precision)  # ConfigError for a name Lightning does not know
        if runtime == "onnxruntime" and (self.device.type != "cpu" or precision not in (None, "32-true")):
            raise InputError(f"runtime=onnxruntime runs fp32 on the CPU: got device={device}, "
                             f"precision={precision} (use runtime=torch for these)")
        self.info = dict(info)
        data = self.info.get("data", {}) or {}
        self.modality = str(data.get("modality", "rgbd"))
        self.depth_norm = str(data.get("depth_norm", "mean"))  # checkpoints before depth_norm: mean
        self.output_size = int(data.get("output_size", 300))
        self.runtime = runtime
        self.session = None
        if runtime == "onnxruntime":
            from effgrasp.export import OUTPUT_NAMES, onnx_session

            self.session = onnx_session(net.eval(), MODALITY_CHANNELS[self.modality], self.output_size)
            self.session_outputs = list(OUTPUT_NAMES)
            precision = "32-true"
        self.net = prepare_net(net.to(self.device).eval(), precision)
        self.pixel_scale_m = self.info.get("pixel_scale_m")
        self.precision = precision
        self.rescale = rescale
        self.crop_size = crop_size
        self.depth_window = int(depth_window)
        module_cfg = self.info.get("module", {}) or {}
        self.max_width_px = float(module_cfg.get("max_width_px", 150.0))
        self.decode_settings = decode_settings(module_cfg)
        if threshold is not None:
            self.decode_settings["threshold"] = float(threshold)
        self.timings: dict[str, float] = {}

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu", precision: str | None = None,
                        **kwargs: Any) -> GraspDetector:
        """Load an effgrasp checkpoint (``weights_only``); ``kwargs`` go to the constructor."""
        from effgrasp.config import load_checkpoint

        net, info = load_checkpoint(path)
        return cls(net, info, device=device, precision=precision, **kwargs)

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
            depth_in_metres: the depths are already validated metres with NaN holes (`as_depth`'s output).
        """
        count = len(rgbs) if rgbs is not None else len(depths) if depths is not None else 0
        if count == 0:
            return []
        rgbs = list(rgbs) if rgbs is not None else [None] * count
        depths = list(depths) if depths is not None else [None] * count
        if len(rgbs) != len(depths):
            raise InputError(f"{len(rgbs)} rgb frames but {len(depths)} depth frames")
        cameras = list(intrinsics) if _per_frame(intrinsics, count) else [intrinsics] * count
        names = list(names) if names is not None else [f"frame {i}" for i in range(count)]
        started = time.perf_counter()
        prepared = [self._prepare(rgbs[i], depths[i], cameras[i], depth_scale, names[i], depth_in_metres)
                    for i in range(count)]
        batch = torch.from_numpy(np.stack([p[0] for p in prepared])).to(self.device)
        t_net = time.perf_counter()
        if self.session is not None:
            outputs = self.session.run(self.session_outputs, {"image": batch.numpy()})
            maps = {name: torch.from_numpy(v) for name, v in zip(self.session_outputs, outputs, strict=True)}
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


def log_grasps_without_depth(grasps: Sequence[Grasp], what: str, radius: int) -> None:
    """Log (warning) how many of a frame's ``grasps`` got no metric fields for want of a valid depth."""
    missing = sum(grasp.position_m is None for grasp in grasps)
    if missing:
        log.warning("%s: %d of %d grasps have no valid depth within %d px of their centre (holes, or outside "
                    "the image): position_m is None for them", what, missing, len(grasps), radius)


def _per_frame(intrinsics: Any, count: int) -> bool:
    """True when ``intrinsics`` is a list / tuple of ``count`` cameras rather than one camera (a nested
    3×3 K list or ``(fx, fy, cx, cy)`` is one camera)."""
    if not isinstance(intrinsics, (list, tuple)) or len(intrinsics) != count:
        return False
    try:
        shape = np.asarray(intrinsics, dtype=np.float64).shape
    except (TypeError, ValueError):
        return True
    return shape not in ((3, 3), (4,))


def pixel_grasps(rows: torch.Tensor, matrix: np.ndarray) -> list[Grasp]:
    """``(k, 6)`` decoded rows in network pixels → `Grasp`s in input pixels (rows with score ≤ 0 dropped).

    ``matrix`` is the ``(3, 3)`` input → network map of the eval transform (isotropic scale and shift), so
    the angle is unchanged and lengths divide by the scale.
    """
    scale = float(matrix[0, 0])
    grasps = []
    for cx, cy, angle, length, jaw, score in rows.tolist():
        if score <= 0:
            continue
        grasps.append(Grasp(cx=float((cx - matrix[0, 2]) / scale), cy=float((cy - matrix[1, 2]) / scale),
                            angle=float(angle), length_px=length / scale, jaw_px=jaw / scale, score=score))
    return grasps
