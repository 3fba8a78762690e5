"""``make gpu-check``: the GPU path end to end in a few minutes (train, evaluate, detect) with a short report.

    python -m experiments.gpu_check [--out outputs/gpu-check] [--steps 300] [--scenes 160] [--test-scenes 40]
                                    [--model effgrasp] [--device cuda]

Where no CUDA GPU is visible it refuses with one line and exit status 2, before any work.  Otherwise:

1. generates ``--scenes`` scenes of the training object families and ``--test-scenes`` of the unseen test
   families (`effgrasp.synth.generate.generate_scenes`, ``--res`` px) into ``<out>/scenes`` (fresh every run);
2. trains ``model=<--model>`` (default ``effgrasp``, the paper's EffGraspNet) with `effgrasp.train.train` on
   ``data=synthetic`` with ``trainer=gpu`` at its default precision (``${precision:gpu}``,
   `effgrasp.precision.default_precision`: ``bf16-mixed`` where the GPU has bf16, else ``16-mixed``) for
   ``--steps`` optimiser steps (the ``trainer.max_time`` cap `TRAIN_CAP` keeps it short); the
   checkpoint is chosen on val and the unseen-object scenes are tested once;
3. loads the selected checkpoint into `effgrasp.detector.GraspDetector` on the GPU and runs ``detect`` /
   ``detect_batch`` on the test scenes' RGB-D frames with their cameras (``scene.json``);
4. writes ``<out>/gpu_check.json`` and ``<out>/gpu_check.md``: device, torch / CUDA versions, the precision
   chosen, training images/s, inference images/s, val and test top-1.

Training images/s: images of the training batches over the wall time from the end of one training batch to
the end of the next (data loading included; validation, each epoch's first batch and the first
``--warmup-steps`` steps excluded), measured by `TrainThroughput`.  Inference images/s: frames through
``detect_batch`` (preprocessing, network, decode and back-projection; batches of ``--infer-batch``) over wall
time, after ``INFER_WARMUP`` warm-up batches.

``--device cpu`` runs the same steps on the CPU with ``trainer=cpu`` (for the tests and a dry run: its
report says ``cpu`` and is no GPU check).
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.callbacks import Callback

TRAIN_CAP = "00:00:03:00"  # Lightning max_time (DD:HH:MM:SS): training stops here even if steps remain
INFER_WARMUP = 2  # detect_batch calls before the timed ones (CUDA context, cuDNN autotuning)
INFER_REPEATS = 10  # timed detect_batch calls


class NoGPUError(RuntimeError):
    """No CUDA GPU is visible: the check cannot run (one-line message)."""


def require_cuda() -> str:
    """The name of CUDA device 0; raises `NoGPUError` with a one-line reason where none is visible."""
    if not torch.cuda.is_available():
        build = torch.version.cuda or "none (a CPU-only wheel)"
        raise NoGPUError(f"no CUDA GPU visible (torch {torch.__version__}, CUDA build {build}): run it on a "
                         "machine with an NVIDIA GPU and torch's CUDA build (make install without CPU=1)")
    return torch.cuda.get_device_name(0)


def device_name(device: str) -> str:
    """What the report calls the device: the GPU's name, or the CPU's for ``--device cpu``."""
    if device == "cuda":
        return require_cuda()
    return f"CPU {platform.processor() or platform.machine()} (not a GPU check)"


def synchronize(device: torch.device) -> None:
    """Wait for queued CUDA work so that wall-clock readings cover it (no-op on the CPU)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


class TrainThroughput(Callback):
    """Training images per second of a Lightning fit, written to ``out`` (JSON) when training ends.

    Counts the images of each training batch over the wall time since the end of the previous batch of the
    same epoch (so data loading is in, validation and each epoch's first batch are out), from global step
    ``warmup_steps`` on.

    Args:
        out: JSON file written at the end of training: ``images``, ``seconds``, ``images_per_s`` (None when
            no batch was timed).
        warmup_steps: optimiser steps left untimed at the start (allocation, cuDNN autotuning).
    """

    def __init__(self, out: str, warmup_steps: int = 20) -> None:
        self.out = Path(out)
        self.warmup_steps = int(warmup_steps)
        self.images = 0
        self.seconds = 0.0
        self._previous_end: float | None = None

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self._previous_end = None

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        synchronize(pl_module.device)
        now = time.perf_counter()
        if self._previous_end is not None and trainer.global_step > self.warmup_steps:
            self.seconds += now - self._previous_end
            self.images += int(batch["image"].shape[0])
        self._previous_end = now

    def on_train_end(self, trainer, pl_module) -> None:
        if trainer.is_global_zero:
            rate = self.images / self.seconds if self.seconds > 0 else None
            self.out.write_text(json.dumps({"images": self.images, "seconds": round(self.seconds, 3),
                                            "images_per_s": rate}, indent=2) + "\n")


def make_scenes(root: Path, scenes: int, test_scenes: int, res: int) -> dict[str, Path]:
    """Fresh ``train`` (seed 0) and ``test`` (seed 1, unseen objects) scenes under ``root``."""
    from effgrasp.synth.generate import generate_scenes

    shutil.rmtree(root, ignore_errors=True)
    folders = {"train": root / "train", "test": root / "test"}
    for (objects, folder), count, seed in zip(folders.items(), (scenes, test_scenes), (0, 1), strict=True):
        generate_scenes(folder, count, res=res, seed=seed, objects=objects, progress=False)
    return folders


def train_overrides(args: argparse.Namespace, folders: dict[str, Path], throughput_json: Path) -> list[str]:
    """The ``effgrasp-train`` overrides of the check's training run."""
    return [
        "data=synthetic", f"data.root={folders['train']}", f"data.test_root={folders['test']}",
        f"model={args.model}", f"data.output_size={args.output_size}", f"data.batch_size={args.batch_size}",
        f"data.num_workers={args.num_workers}", f"trainer={'gpu' if args.device == 'cuda' else 'cpu'}",
        "trainer.max_epochs=100000", f"++trainer.max_steps={args.steps}",
        f"++trainer.max_time={TRAIN_CAP}",
        "trainer.enable_progress_bar=false", "~callbacks.progress_bar", "trainer.enable_model_summary=false",
        "logger=csv", f"paths.output_dir={args.out / 'train'}",
        "+callbacks.throughput._target_=experiments.gpu_check.TrainThroughput",
        f"+callbacks.throughput.out={throughput_json}", f"+callbacks.throughput.warmup_steps={args.warmup_steps}",
    ]


def run_training(overrides: list[str]) -> tuple[dict[str, Any], str]:
    """`effgrasp.train.train` on the composed train config; returns its metrics and the precision it ran."""
    from hydra import compose, initialize_config_dir

    from effgrasp.config import CONF_DIR
    from effgrasp.train import train

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="train", overrides=overrides)
        precision = str(cfg.trainer.precision)  # resolves ${precision:gpu|cpu}
        return train(cfg), precision


def read_frame(scene: Path) -> tuple[Any, Any, dict[str, Any]]:
    """``(rgb (H, W, 3) uint8, depth (H, W) float32 metres, scene.json)`` of one generated scene."""
    import cv2
    import tifffile

    rgb_path = next(scene.glob("*_RGB.png"))
    rgb = cv2.cvtColor(cv2.imread(str(rgb_path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    depth = tifffile.imread(next(scene.glob("*_perfect_depth.tiff")))
    return rgb, depth, json.loads((scene / "scene.json").read_text())


def measure_inference(ckpt: str, test_root: Path, device: str, batch: int) -> dict[str, Any]:
    """Frames per second of `GraspDetector.detect_batch` on ``device`` over the test scenes, and what one
    ``detect`` returned (grasps found, the best one's score and depth)."""
    from effgrasp.detector import GraspDetector
    from effgrasp.precision import default_precision

    detector = GraspDetector.from_checkpoint(ckpt, device=device)
    scenes = sorted(p for p in test_root.iterdir() if p.is_dir())[:batch]
    frames = [read_frame(scene) for scene in scenes]
    rgbs, depths = [f[0] for f in frames], [f[1] for f in frames]
    cameras = [f[2] for f in frames]
    grasps = detector.detect(rgb=rgbs[0], depth=depths[0], intrinsics=cameras[0], k=5)
    for _ in range(INFER_WARMUP):
        detector.detect_batch(rgbs, depths, intrinsics=cameras)
    net_ms = []
    started = time.perf_counter()
    for _ in range(INFER_REPEATS):
        detector.detect_batch(rgbs, depths, intrinsics=cameras)
        net_ms.append(detector.timings["net"])
    seconds = time.perf_counter() - started
    best = grasps[0] if grasps else None
    return {"images_per_s": INFER_REPEATS * len(frames) / seconds, "batch": len(frames),
            "net_ms_per_batch": statistics.median(net_ms), "detect_grasps": len(grasps),
            "detect_best_score": None if best is None else best.score,
            "detect_best_depth_m": None if best is None or best.position_m is None else best.position_m[2],
            "precision": detector.precision or default_precision("gpu" if device == "cuda" else "cpu")}


def percent(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.1f} %"


def rate(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f}"


def report_markdown(record: dict[str, Any]) -> str:
    """The Markdown report of one check (``record`` as written to ``gpu_check.json``)."""
    train, infer = record["train"], record["inference"]
    rows = [
        ("device", record["device"]),
        ("torch / CUDA", f"{record['torch']} / {record['cuda'] or 'none'}"),
        ("precision (training, default)", record["precision"]),
        ("precision (detector)", infer["precision"]),
        ("model", f"{record['model']} ({record['params']:,} parameters), {record['output_size']}² input"),
        ("training steps", f"{train['steps']} at batch {record['batch_size']}"),
        ("training images/s", rate(train["images_per_s"])),
        (f"inference images/s (detect_batch of {infer['batch']})", rate(infer["images_per_s"])),
        ("network ms per batch (median)", f"{infer['net_ms_per_batch']:.2f}"),
        ("val top-1 (training objects)", percent(record["val_top1"])),
        ("test top-1 (unseen objects)", percent(record["test_top1"])),
        ("detect: grasps of one frame", str(infer["detect_grasps"])),
        ("wall time", f"{record['seconds']:.0f} s"),
    ]
    lines = ["# effgrasp GPU check", "", f"`{record['command']}` — {record['date']}, commit {record['commit'][:12]}.",
             "", "| | |", "| --- | --- |", *(f"| {name} | {value} |" for name, value in rows)]
    return "\n".join(lines) + "\n"


def write_report(record: dict[str, Any], out: Path) -> dict[str, Path]:
    """``<out>/gpu_check.json`` and ``<out>/gpu_check.md`` of ``record``; returns both paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "gpu_check.json", "md": out / "gpu_check.md"}
    paths["json"].write_text(json.dumps(record, indent=2) + "\n")
    paths["md"].write_text(report_markdown(record))
    return paths


def gpu_check(args: argparse.Namespace, command: str) -> dict[str, Any]:
    """Generate, train, evaluate and detect (module doc); returns the report record."""
    from effgrasp.config import git_commit

    started = time.time()
    name = device_name(args.device)  # refuses before any work where no GPU is visible
    args.out.mkdir(parents=True, exist_ok=True)
    folders = make_scenes(args.out / "scenes", args.scenes, args.test_scenes, args.res)
    throughput_json = args.out / "train_throughput.json"
    metrics, precision = run_training(train_overrides(args, folders, throughput_json))
    throughput = json.loads(throughput_json.read_text())
    ckpt = metrics["checkpoint"] or str(args.out / "train" / "checkpoints" / "last.ckpt")
    inference = measure_inference(ckpt, folders["test"], args.device, args.infer_batch)
    last = torch.load(args.out / "train" / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)
    return {
        "device": name, "torch": torch.__version__, "cuda": torch.version.cuda, "precision": precision,
        "model": args.model, "params": metrics["params"], "output_size": args.output_size,
        "batch_size": args.batch_size, "train": {"steps": int(last.get("global_step", 0)), **throughput},
        "inference": inference, "val_top1": metrics["val"].get("acc"),
        "test_top1": metrics.get("test", {}).get("acc"), "n": metrics["n"], "checkpoint": ckpt,
        "seconds": round(time.time() - started, 1), "command": command,
        "date": time.strftime("%Y-%m-%d %H:%M"), "commit": git_commit(),
    }


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m experiments.gpu_check", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("outputs/gpu-check"))
    parser.add_argument("--device", choices=["cuda", "cpu"], default="cuda", help="cpu: a dry run for tests")
    parser.add_argument("--model", default="effgrasp", help="a conf/model choice")
    parser.add_argument("--steps", type=int, default=300, help="optimiser steps")
    parser.add_argument("--warmup-steps", type=int, default=20, help="steps left out of the training images/s")
    parser.add_argument("--scenes", type=int, default=160, help="training-family scenes (train + val)")
    parser.add_argument("--test-scenes", type=int, default=40, help="scenes of unseen objects (test)")
    parser.add_argument("--res", type=int, default=300, help="render size of the scenes (pixels)")
    parser.add_argument("--output-size", type=int, default=224, help="network input side (pixels)")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--num-workers", type=int, default=4, help="data-loading processes")
    parser.add_argument("--infer-batch", type=int, default=8, help="frames per detect_batch call")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the check; a missing GPU (or bad input) ends with one line ``gpu-check: error: ...``, exit 2."""
    from effgrasp.errors import USER_ERRORS

    args = parse_args(argv)
    command = "python -m experiments.gpu_check " + " ".join(sys.argv[1:] if argv is None else argv)
    try:
        record = gpu_check(args, command.strip())
    except (NoGPUError, *USER_ERRORS) as err:
        print(f"gpu-check: error: {err}", file=sys.stderr)
        return 2
    paths = write_report(record, args.out)
    print(paths["md"].read_text())
    print(f"gpu-check: wrote {paths['json']} and {paths['md']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
