"""What `effgrasp.app`'s server holds and does behind its routes: the checkpoints it was started with, the files
uploaded into its temporary folder, the example frames, each frame run through `effgrasp-predict`'s own steps,
and the simulated trials of an example frame's grasps.

- Checkpoints (`checkpoint_paths`): a list of files and folders (a folder: its ``*.ckpt``), fixed at start; the
  browser names one by its index in that list or its label (the file's stem), never by a path.
- Uploads (`AppState.add_upload`): the bytes go to ``<root>/uploads/<token>/<name>`` (``name`` the browser's
  file name reduced to ``[A-Za-z0-9._-]``, so that its suffix picks the reader as in ``effgrasp-predict``); the
  browser then names the upload by its random ``token``. The oldest uploads and results beyond `KEEP` are
  deleted. Nothing is written outside ``root`` (the server's temporary folder).
- Detection (`AppState.detect`): the predict config ``conf/predict.yaml`` (composed once per gripper of
  ``conf/gripper/``) with the page's ``k``, ``threshold``, ``depth_scale``, intrinsics or camera file, and then
  `effgrasp.predict.predict`'s steps one by one, with its own functions: the config checks, ``frame_settings``,
  ``build_detector`` (kept between requests per checkpoint and settings), ``check_inputs_for``, ``read_frame``,
  ``infer_batch`` and ``write_outputs`` (the JSON only, ``<root>/results/<token>/<stem>_grasps.json``): the
  download is the file ``effgrasp-predict`` writes for that frame with those settings. Bad input is the CLI's
  one-line message (`effgrasp.errors.USER_ERRORS`), the folder part of the server's paths left out.
- Examples (`AppState.examples`): a few scenes of `effgrasp.synth.generate.generate_scenes` (unseen objects,
  three a scene, 480 x 480), made on first use into ``<root>/examples``; a frame is its RGB, its perfect depth
  and its ``scene.json`` as the camera file.
- Trials (`AppState.trials`): on an example frame, each grasp's command executed by
  `effgrasp.synth.trials.execute` with the detection's gripper: its `effgrasp.synth.trials.TrialOutcome`.
"""

from __future__ import annotations

import copy
import re
import secrets
import shutil
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from effgrasp.checks import check_detector_config, check_predict_config
from effgrasp.config import CONF_DIR
from effgrasp.detector import GraspDetector
from effgrasp.errors import USER_ERRORS, ConfigError, InputError
from effgrasp.precision import inference_precision
from effgrasp.predict import build_detector, check_inputs_for
from effgrasp.predict_files import frame_settings, gripper_of, read_frame, result_settings, write_outputs

KEEP = 64  # uploads (and results) kept; older ones are deleted from the temporary folder
MAX_K = 50
DETECTORS_KEPT = 8  # built detectors kept (a checkpoint x threshold x gripper each)
FRAMES_KEPT = 4  # frames kept decoded (a file pair x depth scale each; uploads and examples never change)
EXAMPLES = {"scenes": 3, "res": 480, "seed": 7, "objects": "test", "objects_per_scene": 3, "shape": "mixed"}
DETECTOR_KEYS = ("ckpt_path", "device", "precision", "rescale", "crop_size", "threshold", "depth_window", "runtime")


class RequestError(ValueError):
    """A request the server refuses: an HTTP status and a one-line message for the page."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


@dataclass
class Result:
    """One detection kept for its download and trials: the JSON written, the grasps, the gripper, the scene
    folder of an example frame (None for uploads) and its trials once run."""

    json_path: Path
    grasps: list
    gripper: Any
    scene: Path | None
    trials: list[dict[str, Any]] | None = None


def checkpoint_paths(given: list[str]) -> list[str]:
    """The checkpoint files of ``given`` (files, and folders: their ``*.ckpt`` sorted), as given; `ConfigError`
    for a path that is neither or when none is found."""
    found = []
    for item in given:
        path = Path(item)
        if path.is_dir():
            found.extend(str(p) for p in sorted(path.glob("*.ckpt")))
        elif path.is_file():
            found.append(str(path))
        else:
            raise ConfigError(f"--checkpoints {item}: no such file or folder")
    if not found:
        raise ConfigError(f"--checkpoints {' '.join(given)}: no .ckpt file there; pass checkpoint files or folders")
    return found


def checkpoint_labels(paths: list[str]) -> list[str]:
    """One label a checkpoint: its file's stem, with ``-2``, ``-3``, ... for stems already taken."""
    labels: list[str] = []
    for path in paths:
        stem, label, n = Path(path).stem, Path(path).stem, 1
        while label in labels:
            n += 1
            label = f"{stem}-{n}"
        labels.append(label)
    return labels


def safe_name(name: str, default: str) -> str:
    """A browser's file name as a plain file name: its last path part, characters outside ``[A-Za-z0-9._-]``
    replaced by ``_``, no leading dot, at most 100 characters; ``default`` when nothing is left."""
    last = re.split(r"[\\/]", str(name))[-1]
    cleaned = re.sub(r"[^A-Za-z0-9._-]", "_", last).lstrip(".")[-100:]
    return cleaned or default


def grippers() -> list[str]:
    """The gripper configs of ``conf/gripper/`` (``default`` first)."""
    names = sorted(p.stem for p in (Path(CONF_DIR) / "gripper").glob("*.yaml"))
    return sorted(names, key=lambda name: name != "default")


def predict_configs(names: list[str]) -> dict[str, DictConfig]:
    """``conf/predict.yaml`` composed once per gripper name (``gripper=NAME``), as ``effgrasp-predict`` composes it."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return {name: compose(config_name="predict", overrides=[f"gripper={name}"]) for name in names}


class AppState:
    """The server's state (see the module doc); safe to use from the server's threads.

    Args:
        checkpoints: checkpoint files (`checkpoint_paths`).
        root: the server's temporary folder: everything it writes goes there.
        device, precision, runtime: the detectors' (``effgrasp-predict``'s keys of the same names).
        max_upload_bytes: larger uploads are refused.
    """

    def __init__(self, checkpoints: list[str], root: Path, device: str = "cpu", precision: str | None = None,
                 runtime: str = "torch", max_upload_bytes: int = 32 << 20) -> None:
        self.root = Path(root)
        self.paths = list(checkpoints)
        self.labels = checkpoint_labels(self.paths)
        self.max_upload_bytes = int(max_upload_bytes)
        self.grippers = grippers()
        self.configs = predict_configs(self.grippers)
        for cfg in self.configs.values():
            cfg.device, cfg.precision, cfg.runtime = device, precision, runtime
        self.uploads: OrderedDict[str, Path] = OrderedDict()
        self.results: OrderedDict[str, Result] = OrderedDict()
        self.detectors: OrderedDict[str, GraspDetector] = OrderedDict()
        self.frames: OrderedDict[tuple, tuple] = OrderedDict()
        self.scenes: list[Path] | None = None
        self.lock = threading.Lock()  # the registries
        self.compute = threading.Lock()  # one detection at a time (the cores are shared anyway)
        self.sim = threading.Lock()  # pybullet: the example scenes and the trials
        self.modalities = [warm_up(self.detector(self.config(path, {}))[0]) for path in self.paths]

    # ------------------------------------------------------------------------------------------- naming
    def checkpoint_index(self, name: Any) -> int:
        """The index of the checkpoint the browser names (its index or its label); `RequestError` otherwise."""
        if isinstance(name, int) and not isinstance(name, bool) and 0 <= name < len(self.paths):
            return name
        if isinstance(name, str) and name in self.labels:
            return self.labels.index(name)
        listed = ", ".join(f"{i}: {label}" for i, label in enumerate(self.labels))
        raise RequestError(400, f"checkpoint {name!r}: not one of this app's checkpoints ({listed})")

    def add_upload(self, name: str, data: bytes) -> str:
        """Keep an uploaded file under a new token (see the module doc); returns the token."""
        token = secrets.token_hex(8)
        folder = self.root / "uploads" / token
        folder.mkdir(parents=True)
        (folder / safe_name(name, "upload")).write_bytes(data)
        with self.lock:
            self.uploads[token] = folder / safe_name(name, "upload")
            while len(self.uploads) > KEEP:
                shutil.rmtree(self.uploads.popitem(last=False)[1].parent, ignore_errors=True)
        return token

    def upload(self, token: Any, what: str) -> Path | None:
        """The file of an upload token (None for None); `RequestError` for a token this server did not give."""
        if token is None:
            return None
        with self.lock:
            path = self.uploads.get(token) if isinstance(token, str) else None
        if path is None:
            raise RequestError(400, f"{what}: {str(token)[:40]!r} is not an upload of this page (upload the file again)")
        return path

    def result(self, token: str) -> Result:
        with self.lock:
            found = self.results.get(token)
        if found is None:
            raise RequestError(404, f"result {token[:40]!r}: not found (run the detection again)")
        return found

    def one_line(self, err: BaseException) -> str:
        """An error's first line with the server's temporary folders left out (``frame.png: ...`` as the CLI
        says it of a file in the current folder)."""
        text = str(err).splitlines()[0] if str(err) else type(err).__name__
        text = re.sub(re.escape(str(self.root / "uploads")) + r"/[0-9a-f]+/", "", text)
        return text.replace(str(self.root) + "/", "")

    # ------------------------------------------------------------------------------------------- examples
    def examples(self) -> list[Path]:
        """The example scene folders, generated on first use (see the module doc)."""
        from effgrasp.synth.generate import generate_scenes

        with self.sim:
            if self.scenes is None:
                self.scenes = generate_scenes(self.root / "examples", EXAMPLES["scenes"], progress=False,
                                              **{k: v for k, v in EXAMPLES.items() if k != "scenes"})
            return list(self.scenes)

    def example(self, name: Any) -> Path:
        for scene in self.examples():
            if name == scene.name:
                return scene
        raise RequestError(400, f"example {str(name)[:40]!r}: not one of this page's example frames")

    # ------------------------------------------------------------------------------------------- detection
    def config(self, path: str, frame: dict[str, Any], gripper: str = "default") -> DictConfig:
        """A copy of the gripper's predict config with ``ckpt_path=path`` and the ``frame``'s keys set."""
        if gripper not in self.configs:
            raise RequestError(400, f"gripper {str(gripper)[:40]!r}: expected one of {', '.join(self.grippers)}")
        cfg = copy.deepcopy(self.configs[gripper])
        cfg.ckpt_path = path
        for key, value in frame.items():
            cfg[key] = value
        return cfg

    def detector(self, cfg: DictConfig) -> tuple[GraspDetector, str | None]:
        """``effgrasp-predict``'s checks and `effgrasp.predict.build_detector` for ``cfg``, the detector kept
        for the next request with the same settings; returns ``(detector, precision)``."""
        check_predict_config(cfg)
        check_detector_config(cfg)
        precision = inference_precision(cfg.get("precision"))
        key = repr(([cfg.get(k) for k in DETECTOR_KEYS], gripper_of(cfg).to_dict(), precision))
        with self.lock:
            found = self.detectors.get(key)
        if found is None:
            found = build_detector(cfg, frame_settings(cfg), precision)
            with self.lock:
                self.detectors[key] = found
                while len(self.detectors) > DETECTORS_KEPT:
                    self.detectors.popitem(last=False)
        return found, precision

    def frame_keys(self, request: dict[str, Any]) -> tuple[dict[str, Any], Path | None]:
        """The predict config keys of the request's frame (``rgb``, ``depth``, ``camera``, ``intrinsics``, ``k``,
        ``threshold``, ``depth_scale``) and the example's scene folder (None for uploads)."""
        scene = None
        if request.get("example") is not None:
            if any(request.get(key) is not None for key in ("rgb", "depth", "camera")):
                raise RequestError(400, "an example frame or uploaded files, not both")
            scene = self.example(request["example"])
            rgb, depth = next(scene.glob("*_RGB.png")), next(scene.glob("*_perfect_depth.tiff"))
            keys = {"rgb": str(rgb), "depth": str(depth), "camera": str(scene / "scene.json"), "intrinsics": None}
        else:
            paths = {key: self.upload(request.get(key), key) for key in ("rgb", "depth", "camera")}
            if paths["rgb"] is None and paths["depth"] is None:
                raise RequestError(400, "give an RGB and/or a depth image, or pick an example frame")
            keys = {key: None if path is None else str(path) for key, path in paths.items()}
            keys["intrinsics"] = intrinsics_of(request.get("intrinsics"))
            keys["depth_scale"] = number(request.get("depth_scale", 1.0), "depth scale")
        k = request.get("k", 5)
        if not (isinstance(k, int) and not isinstance(k, bool) and 1 <= k <= MAX_K):
            raise RequestError(400, f"k={str(k)[:20]}: expected an integer from 1 to {MAX_K}")
        threshold = request.get("threshold")
        keys.update(k=k, threshold=None if threshold is None else number(threshold, "score threshold"))
        return keys, scene

    def detect(self, request: dict[str, Any]) -> list[dict[str, Any]]:
        """One result per checkpoint the request names (one, or two side by side): the page's record
        (`effgrasp.app_record.page_record`, with ``result`` the token of its download and trials and
        ``timings``) or ``{"ok": False, "checkpoint", "error": the CLI's one-line message}``."""
        names = request.get("checkpoints")
        if not isinstance(names, list) or not 1 <= len(names) <= 2:
            raise RequestError(400, "checkpoints: expected a list of one or two checkpoint indices or labels")
        indices = [self.checkpoint_index(name) for name in names]
        keys, scene = self.frame_keys(request)
        cfg = self.config(self.paths[indices[0]], keys, request.get("gripper", "default"))
        out = []
        for index in indices:
            cfg.ckpt_path = self.paths[index]
            try:
                out.append(self.detect_one(cfg, index, scene))
            except USER_ERRORS as err:
                out.append({"ok": False, "checkpoint": self.labels[index], "error": self.one_line(err)})
        return out

    def frame(self, rgb: str | None, depth: str | None, depth_scale: float, max_pixels: int
              ) -> tuple[Any, Any]:
        """`effgrasp.predict_files.read_frame` of these files, kept for the next request of the same frame."""
        key = (rgb, depth, depth_scale, max_pixels)
        with self.lock:
            found = self.frames.get(key)
        if found is None:
            found = read_frame(Path(rgb) if rgb else None, Path(depth) if depth else None, depth_scale, max_pixels)
            with self.lock:
                self.frames[key] = found
                while len(self.frames) > FRAMES_KEPT:
                    self.frames.popitem(last=False)
        return found

    def detect_one(self, cfg: DictConfig, index: int, scene: Path | None) -> dict[str, Any]:
        """`effgrasp.predict.predict`'s steps for one image (see the module doc) and the page's record."""
        from effgrasp.app_record import page_record

        started = time.perf_counter()
        with self.compute:
            detector, precision = self.detector(cfg)
            frames = frame_settings(cfg)
            check_inputs_for(detector, cfg, frames.intrinsics, "FILE")
            rgb, depth = self.frame(cfg.get("rgb"), cfg.get("depth"), frames.depth_scale, frames.max_pixels)
            t_detect = time.perf_counter()
            detection = detector.infer_batch([rgb], [depth], k=int(cfg.get("k", 5)), intrinsics=frames.intrinsics,
                                             names=[str(cfg.depth or cfg.rgb)], depth_in_metres=True)[0]
            detect_ms = (time.perf_counter() - t_detect) * 1e3
            stages = dict(detector.timings)
        records = [grasp.to_record() for grasp in detection.grasps]
        token = secrets.token_hex(8)
        stem = Path(cfg.rgb or cfg.depth or "image").stem
        path = write_outputs(self.root / "results" / token, stem, detection, rgb, depth, records,
                             detector.max_width_px, False, result_settings(cfg, frames, precision), str(cfg.ckpt_path))
        with self.lock:
            self.results[token] = Result(path, detection.grasps, detector.gripper, scene)
            while len(self.results) > KEEP:
                shutil.rmtree(self.results.popitem(last=False)[1].json_path.parent, ignore_errors=True)
        record = page_record(self.labels[index], detector.modality, records, detection.maps, detector.max_width_px,
                             rgb, depth)
        record.update(result=token, download=path.name, example=scene is not None,
                      timings={"detect_ms": detect_ms, "stages_ms": stages,
                               "server_ms": (time.perf_counter() - started) * 1e3})
        return record

    # ------------------------------------------------------------------------------------------- trials
    def trials(self, token: str) -> list[dict[str, Any]]:
        """Each grasp of an example frame's result tried in simulation (`effgrasp.synth.trials.execute` of its
        command with the detection's gripper): ``[{"rank", "cause", "success", "detail"}]`` best first; a grasp
        without a command (no depth at its centre) is ``no_depth``, nothing run."""
        from effgrasp.synth.trials import execute

        found = self.result(token)
        if found.scene is None:
            raise RequestError(400, "simulated trials need an example frame (a generated scene)")
        with self.sim:
            if found.trials is None:
                rows = []
                for rank, grasp in enumerate(found.grasps):
                    if grasp.command is None:
                        rows.append({"rank": rank, "cause": "no_depth", "success": False,
                                     "detail": "no command: no valid depth at the centre"})
                        continue
                    outcome = execute(found.scene, grasp.command, found.gripper)
                    rows.append({"rank": rank, "cause": outcome.cause, "success": outcome.success,
                                 "detail": outcome.detail})
                found.trials = rows
        return found.trials


def warm_up(detector: GraspDetector) -> str:
    """Run ``detector`` and the page's pictures once on a blank 640 x 480 frame (a table 0.6 m away), so that the
    first click does not pay the first pass's costs (the net's kernels chosen, the codecs' and colour maps'
    tables made: 50-100 ms on a 2-core EPYC); returns its modality."""
    import numpy as np

    from effgrasp.app_record import page_record

    rgb, depth = np.full((480, 640, 3), 128, np.uint8), np.full((480, 640), 0.6, np.float32)
    camera = {"fx": 615.0, "fy": 615.0, "cx": 319.5, "cy": 239.5}
    detection = detector.infer_batch([rgb if detector.needs_rgb else None], [depth], k=5, intrinsics=camera,
                                     depth_in_metres=True)[0]
    page_record("warm-up", detector.modality, [g.to_record() for g in detection.grasps], detection.maps,
                detector.max_width_px, rgb, depth)
    return detector.modality


def number(value: Any, what: str) -> float:
    """A finite JSON number; `RequestError` naming ``what`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, int | float) or value != value or abs(value) == float("inf"):
        raise RequestError(400, f"{what}: {str(value)[:20]!r} is not a number")
    return float(value)


def intrinsics_of(value: Any) -> dict[str, float] | None:
    """The page's ``{fx, fy, cx, cy}`` (pixels) as predict's ``intrinsics=``; None for none."""
    if value is None:
        return None
    if not isinstance(value, dict) or set(value) != {"fx", "fy", "cx", "cy"}:
        raise InputError("intrinsics: give all four of fx, fy, cx, cy (pixels), or none")
    return {key: number(value[key], f"intrinsics {key}") for key in ("fx", "fy", "cx", "cy")}
