"""The files of ``effgrasp-predict`` (`effgrasp.predict`): the input images read and checked, the frame
settings that read them, and what it writes for each image.

- Inputs: `read_rgb_input` (PNG / JPEG, 8 or 16 bit, to ``(H, W, 3)`` uint8), `read_depth_input` (TIFF, NPY or
  16-bit PNG to ``(H, W)`` float32 metres, holes NaN), both refusing more than ``max_pixels`` pixels from the
  header before the pixels are decoded; `read_frame` pairs them (one size); `calibration_frames` reads an int8
  calibration folder or glob the same way.
- Frame settings: `FrameSettings`, made once from the config by `frame_settings` (the camera, ``depth_scale``
  and ``max_pixels``; `camera_settings` settles a camera file's depth scale against ``depth_scale=``).
- Outputs: `write_outputs` writes ``<stem>_grasps.json`` (`RESULT_FORMAT`: ``{"format", "checkpoint",
  "settings", "grasps"}``, whole or not at all) and, when asked, ``<stem>_grasps.png`` and ``<stem>_maps.png``;
  `result_settings` is what the JSON records of the run (the model's SHA-256, k, crop, runtime, precision,
  calibration, depth scale, intrinsics, ...), which a folder rerun compares before it predicts a frame again.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import tifffile
from omegaconf import DictConfig, ListConfig, OmegaConf

from effgrasp.camera import Intrinsics, load_camera_file, parse_intrinsics
from effgrasp.checks import image_header_shape
from effgrasp.detector import Detection
from effgrasp.errors import InputError
from effgrasp.frames import as_depth, as_rgb, check_depth_scale
from effgrasp.gripper import Gripper
from effgrasp.pairing import pair_inputs
from effgrasp.runtime import default_calibration, file_sha256
from effgrasp.viz import depth_picture, draw_grasps, save_maps

RESULT_FORMAT = "effgrasp-grasps/1"  # the per-image JSON: {"format", "checkpoint", "settings", "grasps"}


def check_size(shape: tuple[int, ...], path: Path, max_pixels: int) -> None:
    """Refuse images with more than ``max_pixels`` pixels."""
    pixels = int(shape[0]) * int(shape[1])
    if pixels > max_pixels:
        raise InputError(f"{path}: {shape[1]}x{shape[0]} = {pixels} pixels exceeds max_pixels={max_pixels}; "
                         "downscale the image or raise max_pixels")


def read_rgb_input(path: Path, max_pixels: int) -> np.ndarray:
    """An RGB PNG/JPEG as (H, W, 3) uint8 (8- or 16-bit files; alpha dropped)."""
    if not path.is_file():
        raise InputError(f"{path}: RGB file not found")
    shape = image_header_shape(path)
    if shape is not None:
        check_size(shape, path, max_pixels)
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(f"{path}: not a readable PNG/JPEG image")
    check_size(image.shape, path, max_pixels)
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    if image.ndim == 3:
        image = image[..., ::-1]
    return as_rgb(image, str(path))


def depth_header_shape(path: Path) -> tuple[int, ...] | None:
    """Shape of a depth TIFF / NPY / PNG from its header, without decoding the pixels (None when unknown)."""
    suffix = path.suffix.lower()
    try:
        if suffix in (".tif", ".tiff"):
            with tifffile.TiffFile(str(path)) as tif:
                return tuple(tif.pages[0].shape)
        if suffix == ".npy":
            with open(path, "rb") as handle:
                version = np.lib.format.read_magic(handle)
                read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                               else np.lib.format.read_array_header_2_0)
                shape, _, _ = read_header(handle)
            return tuple(shape)
        if suffix == ".png":
            return image_header_shape(path)
    except Exception:  # noqa: BLE001 - an unreadable header is reported by the full read below
        return None
    return None


def read_depth_input(path: Path, depth_scale: float, max_pixels: int) -> np.ndarray:
    """A depth image (TIFF / NPY / 16-bit PNG) as (H, W) float32 metres, holes (0, NaN, inf) as NaN.

    Refuses (with `InputError`): more than ``max_pixels`` pixels (checked from the header, before the
    pixels are decoded), and what `effgrasp.frames.as_depth` refuses (8-bit or non-numeric data, no
    valid pixel, an implausible median depth after ``depth_scale``). The detector inpaints the holes
    for the network.
    """
    if not path.is_file():
        raise InputError(f"{path}: depth file not found")
    suffix = path.suffix.lower()
    header = depth_header_shape(path)
    if header is not None and len(header) >= 2:
        check_size(header, path, max_pixels)
    try:
        if suffix in (".tif", ".tiff"):
            depth = tifffile.imread(str(path))
        elif suffix == ".npy":
            depth = np.load(path, allow_pickle=False)
        elif suffix == ".png":
            depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if depth is None:
                raise InputError(f"{path}: not a readable PNG image")
        else:
            raise InputError(f"{path}: unknown depth format {suffix!r}; use .tiff, .npy or 16-bit .png")
    except InputError:
        raise
    except Exception as err:  # noqa: BLE001 - any decoder failure is a bad file
        raise InputError(f"{path}: depth file cannot be read ({type(err).__name__}: {err})") from err
    depth = np.asarray(depth)
    if depth.ndim >= 2:
        check_size(depth.shape, path, max_pixels)
    return as_depth(depth, depth_scale, str(path))


def read_frame(rgb_path: Path | None, depth_path: Path | None, depth_scale: float, max_pixels: int
               ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """One frame's ``(rgb (H, W, 3) uint8 or None, depth (H, W) float32 metres or None)``; `InputError`
    for an unreadable file or an RGB and a depth image of different sizes."""
    rgb = read_rgb_input(rgb_path, max_pixels) if rgb_path is not None else None
    depth = read_depth_input(depth_path, depth_scale, max_pixels) if depth_path is not None else None
    if rgb is not None and depth is not None and rgb.shape[:2] != depth.shape[:2]:
        raise InputError(f"{depth_path}: depth is {depth.shape[1]}x{depth.shape[0]} but {rgb_path} is "
                         f"{rgb.shape[1]}x{rgb.shape[0]}; give registered images of one size")
    return rgb, depth


def calibration_frames(calib: str, depth_scale: float, modality: str, max_pixels: int = 50_000_000
                       ) -> list[tuple[np.ndarray | None, np.ndarray | None]]:
    """The int8 calibration frames of ``calib`` (a folder or glob, paired as `pair_inputs` pairs a folder given
    as both ``rgb`` and ``depth``; a depth-only ``modality`` may also name depth images alone), read like
    predict's inputs: ``[(rgb (H, W, 3) uint8 or None, depth (H, W) float32 metres or None), ...]``."""
    try:
        pairs = pair_inputs(calib, calib)
    except InputError:
        if "rgb" in modality:
            raise
        pairs = pair_inputs(None, calib)
    return [read_frame(rgb if "rgb" in modality else None, depth if "d" in modality else None, depth_scale,
                       max_pixels) for _, rgb, depth in pairs]


# ----------------------------------------------------------------------------------------------- outputs


def out_files(out: Path, stem: str, images: bool = True) -> list[Path]:
    """The files `effgrasp.predict.predict` writes into ``out`` for an input named ``stem`` (the PNGs when
    ``images``)."""
    pngs = [out / f"{stem}_grasps.png", out / f"{stem}_maps.png"] if images else []
    return [*pngs, out / f"{stem}_grasps.json"]


def check_out_files(out: Path, stem: str, overwrite: bool, images: bool = True) -> None:
    """Refuse (before any work) to replace earlier results in ``out`` unless ``overwrite`` is set."""
    existing = [path for path in out_files(out, stem, images) if path.exists()]
    if existing and not overwrite:
        raise InputError(f"{existing[0]}: already exists; choose another out=DIR or pass overwrite=true")


def write_outputs(out: Path, stem: str, detection: Detection, rgb: np.ndarray | None, depth: np.ndarray | None,
                  records: list[dict], max_width_px: float, images: bool, settings: dict[str, Any],
                  checkpoint: str) -> Path:
    """Write ``<stem>_grasps.json`` (``{"format", "checkpoint": path, "settings", "grasps": records}``) and, with
    ``images``, the two PNGs; returns the JSON path."""
    out.mkdir(parents=True, exist_ok=True)
    if images:
        if rgb is not None:
            shown = rgb
        else:
            shown = depth_picture(depth)
        cv2.imwrite(str(out / f"{stem}_grasps.png"), draw_grasps(np.ascontiguousarray(shown), records))
        save_maps(out / f"{stem}_maps.png", detection.maps, max_width_px)
    path = out / f"{stem}_grasps.json"
    partial = path.with_name(path.name + ".partial")  # written whole, then renamed: a killed run leaves no
    result = {"format": RESULT_FORMAT, "checkpoint": checkpoint, "settings": settings, "grasps": records}
    partial.write_text(json.dumps(result, indent=2) + "\n")  # half JSON that a rerun would take as done
    partial.replace(path)
    return path


def model_sha256(path: str | Path) -> str:
    """SHA-256 of a model file (`effgrasp.runtime.file_sha256`); an OpenVINO ``.xml`` with its ``.bin`` (the
    weights) hashed after it."""
    path = Path(path)
    digest = file_sha256(path)
    weights = path.with_suffix(".bin")
    if path.suffix.lower() == ".xml" and weights.is_file():
        digest = f"{digest}+{file_sha256(weights)}"
    return digest


def gripper_of(cfg: DictConfig) -> Gripper:
    """The config's ``gripper`` group as a `Gripper` (the default gripper without one)."""
    node = cfg.get("gripper")
    return Gripper.from_dict(None if node is None else OmegaConf.to_container(node, resolve=True))


def result_settings(cfg: DictConfig, frames: FrameSettings, precision: str | None) -> dict[str, Any]:
    """Everything that changes the grasps of an image, as plain JSON data (what a per-image JSON records and a
    folder rerun compares): the model's bytes (`model_sha256`: not its path, so a moved checkpoint still
    resumes), ``k``, ``threshold``, ``crop_size``, ``rescale``, ``depth_window``, ``runtime``, ``precision``
    (the canonical name), ``device``, the depth scale and intrinsics in force (`frame_settings`), the gripper
    (`effgrasp.gripper.Gripper`'s fields: the commands and their order depend on it) and, for int8 on a
    checkpoint, the calibration (the ``calib`` folder or glob as given, or the built-in set's description; a
    quantised model file's hash covers its calibration)."""
    rescale = cfg.get("rescale", "auto")
    calibration = None
    if precision == "int8" and Path(str(cfg.ckpt_path)).suffix.lower() not in (".onnx", ".xml"):
        calibration = {"calib": str(cfg.calib)} if cfg.get("calib") else default_calibration()
    settings = {"checkpoint_sha256": model_sha256(cfg.ckpt_path), "k": int(cfg.get("k", 5)),
                "threshold": cfg.get("threshold"), "crop_size": cfg.get("crop_size"),
                "rescale": "off" if rescale is False else str(rescale), "depth_window": int(cfg.get("depth_window", 3)),
                "runtime": str(cfg.get("runtime", "torch")), "precision": precision,
                "device": str(cfg.get("device", "cpu")), "depth_scale": frames.depth_scale,
                "intrinsics": None if frames.intrinsics is None else asdict(frames.intrinsics),
                "gripper": gripper_of(cfg).to_dict(),
                "calibration": calibration}
    return json.loads(json.dumps(settings))  # as a JSON file gives it back (tuples as lists)


# ----------------------------------------------------------------------------------------------- frame settings


@dataclass(frozen=True)
class FrameSettings:
    """How predict reads and places every frame it is given, its int8 calibration frames included; made once
    from the config by `frame_settings` (the one place that reads ``depth_scale`` and ``max_pixels``).

    Attributes:
        intrinsics: the camera (``intrinsics=`` or ``camera=FILE``), or None.
        depth_scale: metres per stored depth unit in force (the camera file's, or ``depth_scale=``).
        max_pixels: larger images are refused.
    """

    intrinsics: Intrinsics | None
    depth_scale: float
    max_pixels: int


def frame_settings(cfg: DictConfig) -> FrameSettings:
    """The `FrameSettings` of a predict (or export) config (`camera_settings`, ``max_pixels``)."""
    intrinsics, depth_scale = camera_settings(cfg)
    return FrameSettings(intrinsics, depth_scale, int(cfg.get("max_pixels", 50_000_000)))


def camera_settings(cfg: DictConfig) -> tuple[Intrinsics | None, float]:
    """``(intrinsics or None, depth_scale)`` of a predict config.

    Intrinsics: ``cfg.intrinsics`` (fx, fy, cx, cy / K / [fx, fy, cx, cy]) or ``cfg.camera`` (a file).
    ``depth_scale``: the camera file's ``depth_scale`` when it has one, else ``cfg.depth_scale``. A
    ``depth_scale=`` other than the default 1.0 that disagrees with the file's is refused (`InputError`
    naming the file and both values): which one is meant cannot be told.
    """
    value, camera = cfg.get("intrinsics"), cfg.get("camera")
    given = float(cfg.get("depth_scale", 1.0))
    if value is not None and camera:
        raise InputError("give intrinsics= or camera=FILE, not both")
    if camera:
        intrinsics, record = load_camera_file(camera)
        return intrinsics, file_depth_scale(record, str(camera), given)
    if value is None:
        return None, given
    if isinstance(value, (DictConfig, ListConfig)):
        value = OmegaConf.to_container(value, resolve=True)
    return parse_intrinsics(value, "intrinsics"), given


def file_depth_scale(record: dict, path: str, given: float) -> float:
    """The depth scale of a camera file's ``record`` (see `camera_settings`); ``given``: ``cfg.depth_scale``."""
    if record.get("depth_scale") is None:
        return given
    scale = check_depth_scale(record["depth_scale"], path)
    if given != 1.0 and not math.isclose(given, scale, rel_tol=1e-9):
        raise InputError(f"{path}: depth_scale: {scale:g} in the file but depth_scale={given:g} on the command "
                         "line; drop one (the default 1.0 defers to the file)")
    return scale
