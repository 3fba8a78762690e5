"""Milliseconds per augmented RGB-D Cornell sample at 300², ours (cold / cached) vs a GG-CNN-style loader.

The reference loader is written the way GG-CNN / GR-ConvNet load Cornell: every sample decodes its PNG
and TIFF again (imageio / tifffile), rotates and zooms the images with ``skimage.transform`` (rotate
about the crop centre, crop, zoom by cropping and resizing, resize to the output), moves the rectangles
point by point, and rasterises the central third of each rectangle with ``skimage.draw.polygon`` in a
per-rectangle Python loop (the GG-CNN target).  Ours: the train transform of
:mod:`effgrasp.data.transforms` (albumentations flip / affine / crop and the photometric part: rgb
jitter, depth noise and holes), the polygon corners as keypoints, the project's encoder, optionally the
decoded-array cache.  All on one thread, on the real sample files, in the same run.

Usage: ``python benchmarks/bench_data.py [--root ../shared/data/cornell] [--passes 3]``
"""

from __future__ import annotations

import os

for _name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_name] = "1"

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import imageio.v3 as iio  # noqa: E402
import numpy as np  # noqa: E402
import tifffile  # noqa: E402
import torch  # noqa: E402
from skimage.draw import polygon as draw_polygon  # noqa: E402
from skimage.transform import resize, rotate  # noqa: E402

from effgrasp.data.cornell import CornellDataset  # noqa: E402
from effgrasp.data.sample import network_input  # noqa: E402
from effgrasp.representation import GaussianEncoder, RectangleEncoder  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


class ReferenceCornell:
    """GG-CNN-style Cornell loader (``utils/dataset_processing`` of ggcnn), RGB-D, rectangle targets."""

    def __init__(self, root: Path, output_size: int = 300, crop_size: int = 480, seed: int = 0) -> None:
        self.grasp_files = sorted(root.glob("*/pcd*cpos.txt"))
        self.grasp_files = [
            p for p in self.grasp_files if p.with_name(p.name.replace("cpos.txt", "d.tiff")).exists()
        ]
        self.output_size = output_size
        self.crop_size = crop_size
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return len(self.grasp_files)

    @staticmethod
    def load_rectangles(path: Path) -> list[np.ndarray]:
        rectangles = []
        with open(path) as handle:
            while True:
                lines = [handle.readline() for _ in range(4)]
                if not lines[3]:
                    break
                try:
                    points = np.array([[float(v) for v in line.split()] for line in lines])
                except ValueError:
                    continue
                if np.isfinite(points).all():
                    rectangles.append(points[:, ::-1])  # ggcnn keeps (row, col)
        return rectangles

    def __getitem__(self, index: int) -> dict:
        grasp_path = self.grasp_files[index]
        rgb = iio.imread(str(grasp_path).replace("cpos.txt", "r.png"))
        depth = tifffile.imread(str(grasp_path).replace("cpos.txt", "d.tiff"))
        rectangles = self.load_rectangles(grasp_path)
        angle = self.rng.uniform(-math.pi, math.pi)
        zoom = self.rng.uniform(0.5, 1.0)
        centre = np.array([239.5, 319.5])  # (row, col)
        top, left = int(centre[0] - self.crop_size // 2), int(centre[1] - self.crop_size // 2)

        def image_path(img: np.ndarray) -> np.ndarray:
            img = rotate(
                img, angle / np.pi * 180, center=(centre[1], centre[0]), mode="symmetric", preserve_range=True
            )
            img = img[top : top + self.crop_size, left : left + self.crop_size]
            sr = int(img.shape[0] * (1 - zoom)) // 2
            sc = int(img.shape[1] * (1 - zoom)) // 2
            img = img[sr : img.shape[0] - sr, sc : img.shape[1] - sc]
            img = resize(img, img.shape, preserve_range=True)
            return resize(img, (self.output_size, self.output_size), preserve_range=True).astype(np.float32)

        depth_out = image_path(depth)
        depth_out = np.clip(depth_out - depth_out.mean(), -1, 1)
        rgb_out = image_path(rgb) / 255.0
        rgb_out = (rgb_out - rgb_out.mean()).transpose(2, 0, 1)
        scale = self.output_size / self.crop_size / zoom
        rotation = np.array([[np.cos(-angle), np.sin(-angle)], [-np.sin(-angle), np.cos(-angle)]])
        shape = (self.output_size, self.output_size)
        q, ang, width = np.zeros(shape), np.zeros(shape), np.zeros(shape)
        for points in rectangles:
            moved = (rotation @ (points - centre).T).T + centre - [top, left]  # rotate, crop
            moved = (moved - self.crop_size / 2) * scale + self.output_size / 2  # zoom + resize
            dy, dx = moved[1] - moved[0]
            grasp_angle = (np.arctan2(-dy, dx) + np.pi / 2) % np.pi - np.pi / 2
            length = np.hypot(dx, dy)
            compact = np.array(moved)
            direction = (moved[1] - moved[0]) / max(length, 1e-9)
            for k, sign in ((0, 1), (1, -1), (2, -1), (3, 1)):
                compact[k] = moved[k] + sign * direction * length / 3.0
            rr, cc = draw_polygon(compact[:, 0], compact[:, 1], shape)
            q[rr, cc] = 1.0
            ang[rr, cc] = grasp_angle
            width[rr, cc] = length
        return {
            "image": torch.from_numpy(np.concatenate([depth_out[None], rgb_out]).astype(np.float32)),
            "q": torch.from_numpy(q.astype(np.float32))[None],
            "cos": torch.from_numpy(np.cos(2 * ang).astype(np.float32))[None],
            "sin": torch.from_numpy(np.sin(2 * ang).astype(np.float32))[None],
            "width": torch.from_numpy(np.clip(width / 150.0, 0, 1).astype(np.float32))[None],
        }


def ms_per_pass(dataset, passes: int, epoch_keys: bool) -> list[float]:
    """Mean ms per item of each of ``passes`` passes over the dataset."""
    times = []
    for epoch in range(passes):
        start = time.perf_counter()
        for index in range(len(dataset)):
            dataset[(epoch, index)] if epoch_keys else dataset[index]
        times.append((time.perf_counter() - start) * 1000 / len(dataset))
    return times


def ms_per_sample(dataset, passes: int, epoch_keys: bool) -> float:
    """Median over passes of the mean ms per item of one pass over the dataset."""
    return float(np.median(ms_per_pass(dataset, passes, epoch_keys)))


def _iqr(values: list[float]) -> float:
    q1, q3 = np.percentile(values, [25, 75])
    return float(q3 - q1)


def measure(root: Path | None = None, passes: int = 3) -> dict[str, dict]:
    """The run_all figures: ms/sample of the default loader (memory cache, Gaussian targets) and of the
    uncached one, each against the GG-CNN-style reference timed in the same run (speed-up goal >= 5x)."""
    root = root or Path(os.environ.get("EFFGRASP_DATA", REPO.parent / "shared" / "data")) / "cornell"
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    reference = ms_per_pass(ReferenceCornell(root), passes, epoch_keys=False)
    cold = ms_per_pass(CornellDataset(root, modality="rgbd", augment=True, cache=None), passes, True)
    warm_set = CornellDataset(root, modality="rgbd", augment=True, cache="memory")
    ms_per_pass(warm_set, 1, True)  # fill the cache
    warm = ms_per_pass(warm_set, passes, True)
    stages = stage_breakdown(CornellDataset(root, augment=True, cache="memory"), 1)
    ref_ms = float(np.median(reference))
    figures = {}
    for name, values, note in (
        ("data loading (memory cache)", warm, "the default data.cache=memory after the first epoch; by stage: "
         + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()) + " ms"),
        ("data loading (no cache)", cold, "data.cache=null: PNG + TIFF decoded for every sample"),
    ):
        value = float(np.median(values))
        figures[name] = {"value": value, "unit": "ms/sample", "spread": _iqr(values), "reference_value": ref_ms,
                         "reference_spread": _iqr(reference), "ratio": ref_ms / value, "runs": len(values),
                         "goal": ">= 5x faster", "met": ref_ms / value >= 5.0,
                         "note": f"Cornell RGB-D, augmented, Gaussian targets, 300², 1 thread; {note}"}
    return figures


def stage_breakdown(dataset: CornellDataset, passes: int) -> dict[str, float]:
    """ms/sample of the stages of ``dataset[i]`` with a warm cache: read (the cached train canvas), augment
    (the random geometry and photometric part), normalise, encode."""
    for index in range(len(dataset)):
        dataset[index]
    totals = dict.fromkeys(("read (cache)", "augment", "normalise", "encode"), 0.0)
    for epoch in range(passes):
        for index in range(len(dataset)):
            t0 = time.perf_counter()
            canvas = dataset.canvas(index)
            t1 = time.perf_counter()
            warped = dataset.transform.augment_canvas(canvas, dataset.records[index].polygons, index, epoch)
            t2 = time.perf_counter()
            network_input(warped.rgb, warped.depth, dataset.modality)
            t3 = time.perf_counter()
            dataset.representation(torch.from_numpy(warped.polygons), (dataset.output_size,) * 2)
            t4 = time.perf_counter()
            for key, value in zip(totals, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
                totals[key] += value
    return {key: value * 1000 / (passes * len(dataset)) for key, value in totals.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--root",
        type=Path,
        default=Path(os.environ.get("EFFGRASP_DATA", REPO.parent / "shared" / "data")) / "cornell",
    )
    parser.add_argument("--passes", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)

    reference = ms_per_sample(ReferenceCornell(args.root), args.passes, epoch_keys=False)
    rows = [("reference (GG-CNN style, decode every time, skimage, rectangle)", reference)]
    for label, encoder in (("gaussian", GaussianEncoder()), ("rectangle", RectangleEncoder())):
        cold = CornellDataset(args.root, modality="rgbd", augment=True, cache=None, representation=encoder)
        rows.append(
            (
                f"effgrasp, {label} targets, no cache (decode every time)",
                ms_per_sample(cold, args.passes, True),
            )
        )
        warm = CornellDataset(
            args.root, modality="rgbd", augment=True, cache="memory", representation=encoder
        )
        ms_per_sample(warm, 1, True)  # fill the cache
        rows.append((f"effgrasp, {label} targets, memory cache", ms_per_sample(warm, args.passes, True)))

    stages = stage_breakdown(CornellDataset(args.root, augment=True, cache="memory"), args.passes)
    print(
        f"Cornell RGB-D, augmented, 300x300, {len(ReferenceCornell(args.root))} samples "
        f"x {args.passes} passes, 1 thread"
    )
    print(f"{'loader':<66} {'ms/sample':>10} {'speed-up':>9}")
    for label, ms in rows:
        print(f"{label:<66} {ms:>10.2f} {reference / ms:>8.1f}x")
    print(
        "cached gaussian path by stage (ms/sample): " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items())
    )


if __name__ == "__main__":
    main()
