"""``effgrasp-predict``: grasps for your own RGB and/or depth images — a thin wrapper over `effgrasp.detector`.

    effgrasp-predict ckpt_path=FILE rgb=FILE depth=FILE [depth_scale=0.001] [out=DIR] [k=5]
        [intrinsics='{fx: 615, fy: 615, cx: 319.5, cy: 239.5}' | camera=FILE.yaml|json] [rescale=auto|off]
    effgrasp-predict ckpt_path=FILE rgb=DIR|'GLOB' depth=DIR|'GLOB' [batch_size=8] [out=DIR]

One image (``rgb`` / ``depth`` are files): the image goes through `effgrasp.detector.GraspDetector` (the
eval crop/resize of training, the network at this hardware's default precision, decode, grasps mapped
back to the input's pixels). Prints a JSON list of the top-k grasps ``{cx, cy, angle_deg, length_px,
jaw_px, score}`` (pixels of the input image; angle counter-clockwise from the image x-axis, as seen) and
writes ``<stem>_grasps.png`` (the grasps drawn on the image), ``<stem>_maps.png`` (q / angle / width maps)
and ``<stem>_grasps.json`` into ``out``. With ``intrinsics=`` or ``camera=`` (and a depth image) each grasp
also gets ``position_m`` (camera frame, OpenCV: x right, y down, z forward; metres), ``yaw_deg``
(= -angle_deg mod 180), ``opening_m``, ``jaw_m`` and ``approach`` (see `effgrasp.detector`).

Folders and globs (``rgb`` and/or ``depth`` a directory — its files, not recursive — or a glob pattern with
``*``, ``?``, ``[`` or ``**``, quoted for the shell): images are processed in batches of ``batch_size`` with a
progress bar, one ``<stem>_grasps.json`` per image (the PNGs only with ``save_images=true``) plus
``predict_summary.json`` (images, seconds, images/s, one line per image, and under ``failed`` each frame that
could not be used, with its files and a one-line reason: the other frames go on). A frame whose JSON is
already in ``out`` and records the same settings (`effgrasp.predict_files.result_settings`: the checkpoint's
SHA-256, k, threshold, crop, rescale, runtime, precision, calibration, depth scale, intrinsics, ...) is not
predicted again, so a rerun resumes; a JSON written under other settings is predicted again. Which files are
RGB, which depth and which pair (by name: ``0_a_RGB.png`` + ``0_a_perfect_depth.tiff``, Cornell's
``pcdNNNNr`` + ``pcdNNNNd``): the pairing rule in `effgrasp.pairing`. Outputs are named after the RGB file (the
depth file without RGB).

Each ``<stem>_grasps.json`` holds ``{"format", "checkpoint", "settings", "grasps"}``: ``grasps`` the list one
image prints, ``settings`` `effgrasp.predict_files.result_settings`; the files read and written:
`effgrasp.predict_files`.

Depth: TIFF (float metres), NPY, or 16-bit PNG; ``depth_scale`` multiplies the stored values to give metres
(0.001 for millimetres); a camera file's own ``depth_scale`` is used when ``depth_scale=`` is left at its
default 1.0 (a different value on the command line is refused as a contradiction); the same depth scale and
camera read the ``calib=`` frames of an int8 calibration (`effgrasp.predict_files.frame_settings`, made once).
Holes (NaN, 0) are inpainted for the network and ignored for the metric fields. One image: existing outputs
are never overwritten (checked before any work) unless ``overwrite=true``; folders: see above
(``overwrite=true`` predicts every frame again).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import hydra
import numpy as np
from omegaconf import DictConfig

from effgrasp.camera import Intrinsics
from effgrasp.checks import check_detector_config, check_predict_config
from effgrasp.config import CONF_DIR, load_checkpoint, run_entry_point
from effgrasp.detector import Detection, GraspDetector
from effgrasp.errors import InputError
from effgrasp.pairing import is_many, pair_inputs
from effgrasp.precision import inference_precision
from effgrasp.predict_files import (
    RESULT_FORMAT,
    FrameSettings,
    calibration_frames,
    check_out_files,
    frame_settings,
    gripper_of,
    read_frame,
    result_settings,
    write_outputs,
)

log = logging.getLogger("effgrasp.predict")

SUMMARY_NAME = "predict_summary.json"


def frame_entry(rgb_path: Path | None, depth_path: Path | None, json_path: Path, records: list[dict],
                resumed: bool = False) -> dict[str, Any]:
    """The summary's line of one predicted frame: its files, how many grasps, the best one."""
    return {"rgb": str(rgb_path) if rgb_path else None, "depth": str(depth_path) if depth_path else None,
            "json": str(json_path), "n_grasps": len(records), "best": records[0] if records else None,
            "resumed": resumed}


def finished_entry(out: Path, stem: str, rgb_path: Path | None, depth_path: Path | None,
                   settings: dict[str, Any]) -> dict[str, Any] | None:
    """The `frame_entry` of a frame an earlier run predicted under these very ``settings`` (its
    ``<stem>_grasps.json`` records them, `result_settings`), else None (no JSON, an unreadable one, one of
    another format, or one written under other settings: another checkpoint, threshold, crop, ...)."""
    path = out / f"{stem}_grasps.json"
    try:
        result = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not (isinstance(result, dict) and result.get("format") == RESULT_FORMAT and result.get("settings") == settings
            and isinstance(result.get("grasps"), list)):
        return None
    return frame_entry(rgb_path, depth_path, path, result["grasps"], resumed=True)


def check_inputs_for(detector: GraspDetector, cfg: DictConfig, intrinsics: Intrinsics | None, form: str) -> None:
    """Refuse, before any image is read, inputs that the checkpoint's modality (or the camera) lacks;
    ``form`` names what the command line should give (``FILE``, ``DIR|GLOB``)."""
    if detector.needs_rgb and not cfg.get("rgb"):
        raise InputError(f"this checkpoint takes modality {detector.modality!r}: pass rgb={form}")
    if detector.needs_depth and not cfg.get("depth"):
        raise InputError(f"this checkpoint takes modality {detector.modality!r}: pass depth={form}")
    if intrinsics is not None and not cfg.get("depth"):
        raise InputError(f"intrinsics without depth: metric grasps need depth={form} (or drop intrinsics/camera)")


def build_detector(cfg: DictConfig, frames: FrameSettings, precision: str | None) -> GraspDetector:
    """The `GraspDetector` of ``cfg.ckpt_path`` with the config's rescale, crop and threshold, at ``precision``
    (`inference_precision`'s name). int8 of a ``.ckpt``: quantised on load, on ``cfg.calib``'s frames when given,
    read and placed as predict's frames are (``frames``: the same depth scale, size limit and camera)."""
    rescale = cfg.get("rescale", "auto")
    extra: dict[str, Any] = {}
    if precision == "int8":
        extra["cache"] = bool(cfg.get("cache_int8", False))
        if cfg.get("calib") and Path(str(cfg.ckpt_path)).suffix.lower() not in (".onnx", ".xml"):
            _, info = load_checkpoint(cfg.ckpt_path)
            extra["calibration"] = calibration_frames(cfg.calib, frames.depth_scale,
                                                      str(info["data"].get("modality", "rgbd")), frames.max_pixels)
            extra["calibration_intrinsics"] = frames.intrinsics  # depths are metres already: depth_scale 1
    return GraspDetector.from_checkpoint(
        cfg.ckpt_path, device=str(cfg.get("device", "cpu")), precision=precision,
        rescale="off" if rescale is False else str(rescale), crop_size=cfg.get("crop_size"),
        threshold=cfg.get("threshold"), depth_window=int(cfg.get("depth_window", 3)),
        runtime=str(cfg.get("runtime", "torch")), gripper=gripper_of(cfg), **extra)


# ----------------------------------------------------------------------------------------------- entry


def predict(cfg: DictConfig) -> list[dict] | dict[str, Any]:
    """Run ``cfg.ckpt_path`` on ``cfg.rgb`` / ``cfg.depth``.

    One image: print and return the grasp list. Folders / globs: return the summary (`predict_many`).
    The precision's name (`inference_precision`) and the frame settings (`frame_settings`) are made once, here,
    and everything after reads them.
    """
    check_predict_config(cfg)
    check_detector_config(cfg)
    precision = inference_precision(cfg.get("precision"))
    if is_many(cfg.get("rgb")) or is_many(cfg.get("depth")):
        return predict_many(cfg, precision)
    out = Path(cfg.out)
    stem = Path(cfg.rgb or cfg.depth or "image").stem
    check_out_files(out, stem, bool(cfg.get("overwrite", False)))
    frames = frame_settings(cfg)
    detector = build_detector(cfg, frames, precision)
    check_inputs_for(detector, cfg, frames.intrinsics, "FILE")
    rgb, depth = read_frame(Path(cfg.rgb) if cfg.get("rgb") else None, Path(cfg.depth) if cfg.get("depth") else None,
                            frames.depth_scale, frames.max_pixels)
    detection = detector.infer_batch([rgb], [depth], k=int(cfg.get("k", 5)), intrinsics=frames.intrinsics,
                                     names=[str(cfg.depth or cfg.rgb)], depth_in_metres=True)[0]
    records = [grasp.to_record() for grasp in detection.grasps]
    images = cfg.get("save_images")
    write_outputs(out, stem, detection, rgb, depth, records, detector.max_width_px, images is None or bool(images),
                  result_settings(cfg, frames, precision), str(cfg.ckpt_path))
    print(json.dumps(records, indent=2))
    return records


def predict_many(cfg: DictConfig, precision: str | None) -> dict[str, Any]:
    """Folder / glob mode (see the module doc): batches, a progress bar, one JSON per image and a summary.

    A frame that cannot be used (an unreadable file, sizes that differ, a depth the detector refuses) is
    listed under ``failed`` and the others go on. A frame whose ``<stem>_grasps.json`` is already in ``out``
    and records this run's `result_settings` is not predicted again (``overwrite=true`` does): a rerun after
    an interruption or a failure resumes; a JSON of other settings (another checkpoint, threshold, ...) is
    replaced.

    Returns the summary written to ``out/predict_summary.json``: ``images`` (predicted by this run),
    ``resumed`` (taken from earlier JSONs), ``outdated`` (earlier JSONs of other settings, predicted again),
    ``seconds``, ``images_per_s`` (this run's frames; reading, the network, decoding and writing included),
    ``checkpoint``, ``rescale``, ``intrinsics``, ``settings``, ``files`` (one entry per frame with a JSON, in
    pairing order: ``rgb``, ``depth``, ``json``, ``n_grasps``, ``best``, ``resumed``) and ``failed`` (``rgb``,
    ``depth``, ``error``: the one-line reason).
    """
    from tqdm import tqdm

    out = Path(cfg.out)
    overwrite = bool(cfg.get("overwrite", False))
    images = bool(cfg.get("save_images")) if cfg.get("save_images") is not None else False
    pairs = pair_inputs(cfg.get("rgb"), cfg.get("depth"))
    stems = [stem for stem, _, _ in pairs]
    repeated = sorted({stem for stem in stems if stems.count(stem) > 1})
    if repeated:
        raise InputError(f"{repeated[0]}: several input images share this name; their outputs would collide")
    frames = frame_settings(cfg)
    detector = build_detector(cfg, frames, precision)
    check_inputs_for(detector, cfg, frames.intrinsics, "DIR|GLOB")
    settings = result_settings(cfg, frames, precision)
    entries = {} if overwrite else {stem: entry for stem, r, d in pairs
                                    if (entry := finished_entry(out, stem, r, d, settings)) is not None}
    todo = [pair for pair in pairs if pair[0] not in entries]
    outdated = 0 if overwrite else sum((out / f"{stem}_grasps.json").is_file() for stem, _, _ in todo)
    if outdated:
        log.info("%d frames have a JSON in %s written under other settings (or in another format): predicting "
                 "them again", outdated, out)
    batch_size = int(cfg.get("batch_size", 8))
    k = int(cfg.get("k", 5))
    failed: list[dict[str, Any]] = []
    started = time.perf_counter()
    progress = tqdm(total=len(todo), unit="img", desc="predict", disable=not cfg.get("progress", True))
    for first in range(0, len(todo), batch_size):
        chunk = todo[first:first + batch_size]
        arrays_of = {}
        for stem, rgb_path, depth_path in chunk:
            try:
                arrays_of[stem] = read_frame(rgb_path, depth_path, frames.depth_scale, frames.max_pixels)
            except InputError as err:
                failed.append(frame_failure(rgb_path, depth_path, err))
        readable = [pair for pair in chunk if pair[0] in arrays_of]
        arrays = [arrays_of[stem] for stem, _, _ in readable]
        found = detect_each(detector, arrays, [str(d or r) for _, r, d in readable], k, frames.intrinsics)
        for (stem, rgb_path, depth_path), (rgb, depth), detection in zip(readable, arrays, found, strict=True):
            if isinstance(detection, InputError):
                failed.append(frame_failure(rgb_path, depth_path, detection))
                continue
            records = [grasp.to_record() for grasp in detection.grasps]
            path = write_outputs(out, stem, detection, rgb, depth, records, detector.max_width_px, images, settings,
                                 str(cfg.ckpt_path))
            entries[stem] = frame_entry(rgb_path, depth_path, path, records)
        progress.update(len(chunk))
    progress.close()
    seconds = time.perf_counter() - started
    done = len(todo) - len(failed)
    summary = {"checkpoint": str(cfg.ckpt_path), "images": done, "resumed": len(pairs) - len(todo),
               "outdated": outdated, "seconds": round(seconds, 3),
               "images_per_s": round(done / seconds, 3) if seconds > 0 and done else None,
               "batch_size": batch_size, "rescale": detector.rescale,
               "intrinsics": None if frames.intrinsics is None else asdict(frames.intrinsics), "settings": settings,
               "files": [entries[stem] for stem in stems if stem in entries], "failed": failed}
    out.mkdir(parents=True, exist_ok=True)
    (out / SUMMARY_NAME).write_text(json.dumps(summary, indent=2) + "\n")
    print(f"effgrasp-predict: {done} images in {seconds:.2f} s ({summary['images_per_s']} images/s), "
          f"{summary['resumed']} already done, {len(failed)} failed; grasps in {out}, summary {out / SUMMARY_NAME}")
    return summary


def frame_failure(rgb_path: Path | None, depth_path: Path | None, err: Exception) -> dict[str, Any]:
    """The summary's line of a frame that could not be predicted (and a warning on the log)."""
    log.warning("skipped: %s", err)
    return {"rgb": str(rgb_path) if rgb_path else None, "depth": str(depth_path) if depth_path else None,
            "error": str(err).splitlines()[0] if str(err) else type(err).__name__}


def detect_each(detector: GraspDetector, frames: list[tuple[np.ndarray | None, np.ndarray | None]],
                names: list[str], k: int, intrinsics: Intrinsics | None) -> list[Detection | InputError]:
    """One `Detection` per frame (one forward pass), or, where a frame is refused, its `InputError`.

    The batch runs whole; only when the detector refuses it are the frames run one by one, so that one
    bad frame costs the others nothing but a second pass.
    """
    if not frames:
        return []
    rgbs, depths = [rgb for rgb, _ in frames], [depth for _, depth in frames]
    try:
        return detector.infer_batch(rgbs, depths, k=k, intrinsics=intrinsics, names=names, depth_in_metres=True)
    except InputError:
        if len(frames) == 1:
            raise
    found: list[Detection | InputError] = []
    for frame, name in zip(frames, names, strict=True):
        try:
            found.extend(detect_each(detector, [frame], [name], k, intrinsics))
        except InputError as err:
            found.append(err)
    return found


@hydra.main(config_path=CONF_DIR, config_name="predict", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_entry_point("effgrasp-predict", predict, cfg)


if __name__ == "__main__":
    main()
