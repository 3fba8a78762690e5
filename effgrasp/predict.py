"""``effgrasp-predict``: grasps for your own RGB and/or depth image.

    effgrasp-predict ckpt_path=FILE rgb=FILE depth=FILE [depth_scale=0.001] [out=DIR] [k=5]

The image is cropped and resized as the eval transform does (a centre square of side
``crop_size``, default the shorter side, resized to the network input), the network's maps are
decoded, and the grasps are mapped back to the original pixels. Prints a JSON list of the top-k
grasps ``{cx, cy, angle_deg, length_px, jaw_px, score}`` (pixels of the input image; angle
counter-clockwise from the image x-axis, as seen) and writes ``<stem>_grasps.png`` (the grasps drawn
on the image), ``<stem>_maps.png`` (q / angle / width maps) and ``<stem>_grasps.json`` into ``out``.

Depth: TIFF (float metres), NPY, or 16-bit PNG; ``depth_scale`` multiplies the stored values to give
metres (0.001 for millimetres). Holes (NaN, 0) are inpainted.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import cv2
import hydra
import numpy as np
import tifffile
import torch
from omegaconf import DictConfig

from effgrasp.checks import check_predict_config
from effgrasp.config import CONF_DIR, load_checkpoint, run_entry_point
from effgrasp.data.files import inpaint_depth
from effgrasp.data.sample import network_input
from effgrasp.data.transforms import SampleTransform
from effgrasp.errors import InputError
from effgrasp.module import decode_settings
from effgrasp.precision import prepare_net, run_net
from effgrasp.representation import decode
from effgrasp.viz import draw_grasps, save_maps

log = logging.getLogger("effgrasp.predict")

# Median depth above / below this many metres after ``depth_scale`` means the units are wrong.
MAX_PLAUSIBLE_DEPTH_M = 20.0
MIN_PLAUSIBLE_DEPTH_M = 0.02


def check_size(shape: tuple[int, ...], path: Path, max_pixels: int) -> None:
    """Refuse images with more than ``max_pixels`` pixels."""
    pixels = int(shape[0]) * int(shape[1])
    if pixels > max_pixels:
        raise InputError(f"{path}: {shape[1]}x{shape[0]} = {pixels} pixels exceeds max_pixels={max_pixels}; "
                         "downscale the image or raise max_pixels")


def image_header_shape(path: Path) -> tuple[int, int] | None:
    """(H, W) of a PNG/JPEG read from its header without decoding the pixels (None when unknown)."""
    data = path.read_bytes()[:64 * 1024]
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24:
        return int.from_bytes(data[20:24], "big"), int.from_bytes(data[16:20], "big")
    if data[:2] == b"\xff\xd8":
        k = 2
        while k + 9 < len(data):
            if data[k] != 0xFF:
                k += 1
                continue
            marker, length = data[k + 1], int.from_bytes(data[k + 2:k + 4], "big")
            if marker in (0xC0, 0xC1, 0xC2):
                return int.from_bytes(data[k + 5:k + 7], "big"), int.from_bytes(data[k + 7:k + 9], "big")
            k += 2 + length
    return None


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
    if image.dtype == np.uint16:
        image = (image / 257.0).round().astype(np.uint8)
    if image.dtype != np.uint8:
        raise InputError(f"{path}: RGB image of dtype {image.dtype}; expected 8- or 16-bit")
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    elif image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    else:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    return image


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
    """A depth image (TIFF / NPY / 16-bit PNG) as (H, W) float32 metres, holes inpainted.

    Refuses (with `InputError`): more than ``max_pixels`` pixels (checked from the header, before the
    pixels are decoded), 8-bit or non-numeric data, no valid pixel (all NaN / zero), and a median depth
    outside [`MIN_PLAUSIBLE_DEPTH_M`, `MAX_PLAUSIBLE_DEPTH_M`] after ``depth_scale`` (wrong units).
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
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[..., 0]
    if depth.ndim != 2:
        raise InputError(f"{path}: depth has shape {depth.shape}; expected a single-channel (H, W) image")
    check_size(depth.shape, path, max_pixels)
    if depth.dtype == np.uint8:
        raise InputError(f"{path}: 8-bit depth cannot hold metric depth; give float metres or 16-bit millimetres "
                         "with depth_scale=0.001")
    if not (np.issubdtype(depth.dtype, np.floating) or np.issubdtype(depth.dtype, np.integer)):
        raise InputError(f"{path}: depth of dtype {depth.dtype}; expected float or 16-bit integers")
    depth = depth.astype(np.float32) * np.float32(depth_scale)
    valid = np.isfinite(depth) & (depth > 0)
    if not valid.any():
        raise InputError(f"{path}: depth has no valid pixel (all NaN or zero)")
    median = float(np.median(depth[valid]))
    if median > MAX_PLAUSIBLE_DEPTH_M:
        raise InputError(f"{path}: median depth {median:.1f} m after depth_scale={depth_scale:g} is implausible; "
                         "for depth in millimetres pass depth_scale=0.001")
    if median < MIN_PLAUSIBLE_DEPTH_M:
        raise InputError(f"{path}: median depth {median:.4f} m after depth_scale={depth_scale:g} is implausible; "
                         "depth stored in metres needs depth_scale=1 (0.001 is for millimetres)")
    return inpaint_depth(depth)


def grasp_records(grasps: torch.Tensor, matrix: np.ndarray) -> list[dict]:
    """(k, 6) decoded rows in network pixels → dicts in the input image's pixels (rows with score 0 dropped).

    ``matrix`` is the (3, 3) input → network similarity of the eval transform (scale and shift only),
    so the angle is unchanged and lengths divide by the scale.
    """
    scale = float(matrix[0, 0])
    records = []
    for cx, cy, angle, length, jaw, score in grasps.tolist():
        if score <= 0:
            continue
        records.append({
            "cx": float((cx - matrix[0, 2]) / scale),
            "cy": float((cy - matrix[1, 2]) / scale),
            "angle_deg": math.degrees(angle),
            "length_px": length / scale,
            "jaw_px": jaw / scale,
            "score": score,
        })
    return records


def out_files(out: Path, stem: str) -> list[Path]:
    """The files `predict` writes into ``out`` for an input named ``stem``."""
    return [out / f"{stem}_grasps.png", out / f"{stem}_maps.png", out / f"{stem}_grasps.json"]


def check_out_files(out: Path, stem: str, overwrite: bool) -> None:
    """Refuse (before any work) to replace earlier results in ``out`` unless ``overwrite`` is set."""
    existing = [path for path in out_files(out, stem) if path.exists()]
    if existing and not overwrite:
        raise InputError(f"{existing[0]}: already exists; choose another out=DIR or pass overwrite=true")


def predict(cfg: DictConfig) -> list[dict]:
    """Run ``cfg.ckpt_path`` on ``cfg.rgb`` / ``cfg.depth``; print and return the grasp list."""
    check_predict_config(cfg)
    out = Path(cfg.out)
    stem = Path(cfg.rgb or cfg.depth or "image").stem
    check_out_files(out, stem, bool(cfg.get("overwrite", False)))
    net, info = load_checkpoint(cfg.ckpt_path)
    data = info.get("data", {})
    modality, size = data.get("modality", "rgbd"), int(data.get("output_size", 300))
    max_pixels = int(cfg.get("max_pixels", 50_000_000))
    rgb = depth = None
    if "rgb" in modality:
        if not cfg.get("rgb"):
            raise InputError(f"this checkpoint takes modality {modality!r}: pass rgb=FILE")
        rgb = read_rgb_input(Path(cfg.rgb), max_pixels)
    if "d" in modality:
        if not cfg.get("depth"):
            raise InputError(f"this checkpoint takes modality {modality!r}: pass depth=FILE")
        depth = read_depth_input(Path(cfg.depth), float(cfg.get("depth_scale", 1.0)), max_pixels)
    if rgb is not None and depth is not None and rgb.shape[:2] != depth.shape[:2]:
        raise InputError(f"{cfg.depth}: depth is {depth.shape[1]}x{depth.shape[0]} but {cfg.rgb} is "
                         f"{rgb.shape[1]}x{rgb.shape[0]}; give registered images of one size")

    transform = SampleTransform(output_size=size, crop_size=cfg.get("crop_size"), augment=False)
    warped = transform(rgb, depth, None, np.zeros((0, 4, 2), np.float32), index=0)
    image = torch.from_numpy(network_input(warped.rgb, warped.depth, modality))[None]
    with torch.no_grad():
        maps = run_net(prepare_net(net), image, cfg.get("precision"))
    module_cfg = info.get("module", {})
    max_width_px = float(module_cfg.get("max_width_px", 150.0))
    settings = decode_settings(module_cfg)
    if cfg.get("threshold") is not None:
        settings["threshold"] = float(cfg.threshold)
    grasps = decode(maps, k=int(cfg.get("k", 5)), **settings)[0]
    records = grasp_records(grasps, warped.matrix)

    out.mkdir(parents=True, exist_ok=True)
    shown = rgb if rgb is not None else cv2.applyColorMap(
        cv2.normalize(depth, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8), cv2.COLORMAP_VIRIDIS)[..., ::-1]
    cv2.imwrite(str(out / f"{stem}_grasps.png"), draw_grasps(np.ascontiguousarray(shown), records))
    save_maps(out / f"{stem}_maps.png", maps, max_width_px)
    (out / f"{stem}_grasps.json").write_text(json.dumps(records, indent=2) + "\n")
    print(json.dumps(records, indent=2))
    return records


@hydra.main(config_path=CONF_DIR, config_name="predict", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_entry_point("effgrasp-predict", predict, cfg)


if __name__ == "__main__":
    main()
