"""Sample transforms: the fixed eval crop/resize, and the albumentations train-time augmentation.

Coordinates are pixels with integer values at pixel centres (OpenCV's convention); ``x`` the column,
``y`` the row.  Matrices are 3×3 homogeneous maps acting on column vectors ``(x, y, 1)`` of *source* pixels
(`effgrasp.data.warp`).

**Eval** (``augment=False``): one ``cv2.warpAffine`` by :func:`effgrasp.data.warp.crop_resize_matrix`, a
square of side ``crop_size`` centred on the image centre (label-free), resized to ``output_size``² (Cornell:
480 → 300; Jacquard: the whole square image → 300); rgb and depth bilinear with replicated borders, masks
nearest with a zero border.  Where the map shrinks the image by more than 2× (Jacquard: 1024 → 300), rgb and
depth are first reduced with ``cv2.resize(INTER_AREA)`` to twice the final scale
(:func:`effgrasp.data.warp.prescale_matrix`), so that bilinear sampling does not alias.

**Train** (``augment=True``): one ``albumentations.Compose`` on a *canvas* — the source image (for the
legacy ``gt_center`` crop, the largest window of it centred on the crop centre), first resized with
``cv2.resize`` to ``resolution`` canvas pixels per output pixel (bilinear; area below ½, as the eval path)
— with the polygon corners as keypoints (``KeypointParams("xy", remove_invisible=False)``).  The canvas
(:meth:`SampleTransform.canvas`) has no random part, so the readers' cache keeps it in place of the decoded
arrays (`effgrasp.data.base.GraspDataset`; a 300 × 400 canvas instead of Cornell's 480 × 640 source, and no
resize per item); the random part is :meth:`SampleTransform.augment_canvas`:

1. ``HorizontalFlip`` with probability ½ (with rotation by any angle this also covers vertical flips);
2. ``Affine`` about the canvas centre (= the crop centre): magnification ``m ~ U(1/z_max, 1/z_min)`` with
   ``zoom_range = (z_min, z_max) = (0.5, 1)`` (the crop covers a fraction ``1/m`` of the eval crop, as in
   GG-CNN), rotation ``φ ~ U(-180°, 180°)``, integer translation up to ``max_translation`` of the crop side
   per axis; bilinear with a replicated border for rgb, depth and mask (depth outside the image repeats the
   nearest edge value: no fake near/far values, as before);
3. ``CenterCrop`` to the eval crop and, when the canvas is not at the output scale, ``Resize`` to
   ``output_size``² (albumentations scales keypoints as ``x·r``, pixel edges, while ``cv2.resize`` maps
   pixel centres, so ``½(r - 1)`` is added to the keypoints afterwards);
4. with ``photometric``: rgb ``RandomBrightnessContrast`` and ``HueSaturationValue``.

Depth and the object mask are mask-type targets (the colour jitter leaves them alone), both bilinear; the
mask is resampled as a 0..1 fraction and thresholded at ½.  The source → output matrix of the item is
recovered from three reference keypoints that go through the same pipeline.  Then, with ``photometric``,
depth gets Gaussian noise of ``depth_noise`` metres where it is valid (finite and > 0; albumentations'
``GaussNoise`` clips float images to [0, 1], so `effgrasp.data.depth.add_depth_noise` draws it with OpenCV)
and small rectangular holes set to 0 (`effgrasp.data.depth.punch_holes`), which `effgrasp.data.depth`
fills as the readers fill sensor holes — no NaN or 0 reaches the network.

In both paths a grasp whose centre (the mean of its four vertices) falls outside the output image
(``[-½, S-½)`` per axis) is dropped.  Randomness: ``numpy.random.SeedSequence([seed, epoch, index])`` seeds
one random stream for the whole pipeline (:func:`reseed`), the depth noise and the holes, so the same
(seed, epoch, index) gives the same item, byte for byte, in any process or worker.

Differences from the hand-written warp this replaces (same ranges): the magnification is uniform in
``[1/z_max, 1/z_min]`` (it was ``1/U(z_min, z_max)``), translations are whole canvas pixels, the images are
resampled twice (the resize to the canvas, then the affine; at the default ``resolution=1`` the largest zoom
magnifies the output-scale canvas 2×, slightly softer than one warp from the source), and the mask is
bilinear-thresholded with a replicated border (it was nearest with a zero border).
"""

from __future__ import annotations

import random
from dataclasses import dataclass

import albumentations as A
import cv2
import numpy as np

from effgrasp.data.depth import (
    add_depth_noise,
    fill_holes,
    hole_free,
    punch_holes,
    resample_depth,
    resample_image,
)
from effgrasp.data.warp import (
    apply_matrix,
    canvas_window,
    crop_resize_matrix,
    polygon_centres,
    prescale_matrix,
    translation,
)

CROP_MODES = ("center", "gt_center")


@dataclass
class WarpedSample:
    """A sample after the transform, in output pixels (``S = output_size``).

    Attributes:
        rgb: ``(S, S, 3)`` uint8 or None.
        depth: ``(S, S)`` float32 metres or None.
        mask: ``(S, S)`` uint8 or None.
        polygons: ``(N, 4, 2)`` float32 of the grasps whose centre lies inside the output.
        matrix: the ``(3, 3)`` source → output matrix used.
    """

    rgb: np.ndarray | None
    depth: np.ndarray | None
    mask: np.ndarray | None
    polygons: np.ndarray
    matrix: np.ndarray


def _seeds(seed: int, epoch: int, index: int) -> tuple[int, int, int]:
    """Three independent 32-bit seeds (the pipeline, depth noise, depth holes) of ``(seed, epoch, index)``."""
    state = np.random.SeedSequence([int(seed), int(epoch), int(index)]).generate_state(3)
    return int(state[0]), int(state[1]), int(state[2])


def reseed(pipeline: A.Compose, seed: int) -> None:
    """Make ``pipeline`` draw from ONE stream seeded by ``seed``, shared by all its transforms in order.

    (``Compose.set_random_seed`` gives every transform its own generator with the *same* seed, so that,
    e.g., the flip's coin and the affine's first draw would be the same number.)
    """
    pipeline.set_random_state(np.random.default_rng(seed), random.Random(seed))


class SampleTransform:
    """The eval crop/resize, or the random (albumentations) augmentation, of a sample's arrays and polygons.

    Args:
        output_size: side ``S`` of the output image, pixels.
        crop_size: side of the eval square crop in source pixels (``None`` → ``min(H, W)``).
        crop: ``"center"`` (label-free, the default) or ``"gt_center"``.  ``"gt_center"`` centres the crop
            on the mean of the ground-truth grasp centres — the legacy GG-CNN/GR-ConvNet Cornell crop.  It
            LEAKS LABELS into the input (the object always sits in the middle of the test image); use it
            only to reproduce the anchors' numbers.
        augment: random geometry (and, with ``photometric``, colour and depth noise) instead of the eval map.
        seed: base seed; item ``index`` at ``epoch`` draws from ``SeedSequence([seed, epoch, index])``.
        zoom_range: ``(z_min, z_max)``; the crop covers a fraction ``z`` of the eval crop (magnification
            ``1/z``, drawn uniform in ``[1/z_max, 1/z_min]``).
        max_translation: largest shift per axis, a fraction of the crop (= of the output) side.
        rotate: rotate by any angle ``U(-180°, 180°)``.
        flip: mirror left-right with probability ½.
        photometric: with ``augment``, jitter rgb and perturb depth (never without ``augment``).
        brightness, contrast: ``RandomBrightnessContrast`` limits (fractions of 255 and of the contrast).
        hue, saturation: ``HueSaturationValue`` shift limits (OpenCV uint8 hue units of 2°, and 0..255).
        depth_noise: standard deviation of the Gaussian depth noise, metres.
        depth_holes: largest number of rectangular depth holes per item (0: none).
        hole_size: largest hole side, output pixels.
        resolution: canvas pixels per output pixel of the image the random affine resamples (at most the
            source's own): 1 (default) warps at the output scale, the cheapest; 2 keeps the source's detail
            under the largest zoom, at up to 4× the pixels to warp (see the module docstring).
    """

    def __init__(
        self,
        output_size: int = 300,
        crop_size: int | None = None,
        crop: str = "center",
        augment: bool = False,
        seed: int = 0,
        zoom_range: tuple[float, float] = (0.5, 1.0),
        max_translation: float = 0.1,
        rotate: bool = True,
        flip: bool = True,
        photometric: bool = True,
        brightness: float = 0.2,
        contrast: float = 0.2,
        hue: float = 5.0,
        saturation: float = 15.0,
        depth_noise: float = 0.002,
        depth_holes: int = 4,
        hole_size: int = 8,
        resolution: float = 1.0,
    ) -> None:
        if crop not in CROP_MODES:
            raise ValueError(f"crop must be one of {CROP_MODES}, got {crop!r}")
        self.output_size = int(output_size)
        self.crop_size = crop_size
        self.crop = crop
        self.augment = augment
        self.seed = int(seed)
        self.zoom_range = tuple(zoom_range)
        self.max_translation = max_translation
        self.rotate = rotate
        self.flip = flip
        self.photometric = photometric
        self.resolution = float(resolution)
        self.depth_noise = float(depth_noise)
        self._jitter = dict(brightness=brightness, contrast=contrast, hue=hue, saturation=saturation)
        self._pipelines: dict[tuple[int, int, int, bool], A.Compose] = {}
        self.depth_holes = int(depth_holes)
        self.hole_size = int(hole_size)

    def matrix(self, image_shape: tuple[int, int], polygons: np.ndarray) -> np.ndarray:
        """The ``(3, 3)`` eval source → output matrix (the crop/resize; no random part)."""
        centre = None
        if self.crop == "gt_center" and len(polygons):
            centre = tuple(polygon_centres(polygons).mean(axis=0))
        return crop_resize_matrix(image_shape, self.output_size, self.crop_size, centre)

    def __call__(
        self,
        rgb: np.ndarray | None,
        depth: np.ndarray | None,
        mask: np.ndarray | None,
        polygons: np.ndarray,
        index: int,
        epoch: int = 0,
    ) -> WarpedSample:
        """Warp the arrays (each ``(H, W, ...)`` or None) and map the polygons ``(N, 4, 2)`` source px."""
        if self.augment:
            return self.augment_canvas(self.canvas(rgb, depth, mask, polygons), polygons, index, epoch)
        reference = next(a for a in (rgb, depth, mask) if a is not None)
        matrix = self.matrix(reference.shape[:2], polygons)
        size = (self.output_size, self.output_size)
        reduced_matrix, reduced_size = prescale_matrix(matrix, reference.shape[:2])
        warped: dict[str, np.ndarray | None] = {"rgb": None, "depth": None, "mask": None}
        if rgb is not None:
            warped["rgb"] = resample_image(rgb, reduced_matrix, reduced_size, size)
        if depth is not None:
            warped["depth"] = resample_depth(depth, reduced_matrix, reduced_size, size)
        if mask is not None:
            warped["mask"] = cv2.warpAffine(
                mask, matrix[:2], size, flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0
            )
        moved = apply_matrix(polygons.reshape(-1, 2), matrix).reshape(-1, 4, 2)
        return self._keep_inside(warped, moved, matrix)

    def _keep_inside(self, arrays: dict, moved: np.ndarray, matrix: np.ndarray) -> WarpedSample:
        """Drop the polygons ``(N, 4, 2)`` (output px) whose centre lies outside ``[-½, S-½)²``."""
        centres = polygon_centres(moved)
        inside = (centres >= -0.5).all(axis=1) & (centres < self.output_size - 0.5).all(axis=1)
        return WarpedSample(arrays["rgb"], arrays["depth"], arrays["mask"], moved[inside], matrix)

    def _pipeline(self, canvas: tuple[int, int], side: int, jitter: bool) -> A.Compose:
        """The ``Compose`` of a canvas ``(H, W)`` whose centred crop of ``side`` px is the output.

        Targets: ``image`` (rgb, or depth without rgb), ``depth`` and ``mask`` (both mask-like, so that the
        rgb jitter, when ``jitter``, leaves them alone; both bilinear, the mask as a float 0..1 fraction).
        """
        key = (*canvas, side, jitter)
        if key not in self._pipelines:
            low, high = self.zoom_range
            shift = int(round(self.max_translation * side))
            linear = {"interpolation": cv2.INTER_LINEAR, "mask_interpolation": cv2.INTER_LINEAR}
            steps = [
                A.HorizontalFlip(p=0.5 if self.flip else 0.0),
                A.Affine(
                    scale=(1.0 / high, 1.0 / low),
                    rotate=(-180.0, 180.0) if self.rotate else 0.0,
                    translate_px=(-shift, shift),
                    border_mode=cv2.BORDER_REPLICATE,
                    keep_ratio=True,
                    p=1.0,
                    **linear,
                ),
            ]
            if canvas != (side, side):
                steps.append(A.CenterCrop(side, side))
            if side != self.output_size:
                steps.append(A.Resize(self.output_size, self.output_size, **linear))
            if jitter:
                j = self._jitter
                steps += [
                    A.RandomBrightnessContrast(
                        brightness_limit=j["brightness"], contrast_limit=j["contrast"], p=1.0
                    ),
                    A.HueSaturationValue(
                        hue_shift_limit=j["hue"], sat_shift_limit=j["saturation"], val_shift_limit=0, p=0.5
                    ),
                ]
            self._pipelines[key] = A.Compose(
                steps,
                keypoint_params=A.KeypointParams(format="xy", remove_invisible=False),
                additional_targets={"depth": "mask"},
                is_check_shapes=False,  # the arrays come from one canvas (checked in read())
            )
        return self._pipelines[key]

    def canvas_tag(self, polygons: np.ndarray) -> str:
        """What :meth:`canvas` depends on besides the source files: a cache-key suffix (``ArrayCache.get``)."""
        tag = f"canvas S={self.output_size} crop={self.crop} crop_size={self.crop_size} res={self.resolution}"
        if self.crop == "gt_center" and len(polygons):
            tag += " centre=" + ",".join(f"{v:.4f}" for v in polygon_centres(polygons).mean(axis=0))
        return tag

    def canvas(
        self, rgb: np.ndarray | None, depth: np.ndarray | None, mask: np.ndarray | None, polygons: np.ndarray
    ) -> dict[str, np.ndarray | None]:
        """The deterministic first step of the train path, which a cache can keep (see the module docstring).

        The window of the source centred on the crop centre, reduced to ``resolution`` canvas pixels per
        output pixel, the mask as a float32 0..1 fraction.

        Returns:
            ``{"rgb", "depth", "mask"}`` canvas arrays (None where absent), ``"to_canvas"``: the ``(3, 3)``
            source → canvas matrix, ``"side"``: ``()`` float64, the eval crop's side in canvas pixels,
            ``"source_shape"``: ``(2,)`` int64, the source's ``(H, W)``.
        """
        source_shape = next(a for a in (rgb, depth, mask) if a is not None).shape[:2]
        eval_matrix = self.matrix(source_shape, polygons)
        centre = np.linalg.solve(eval_matrix[:2, :2], [(self.output_size - 1) / 2.0] * 2 - eval_matrix[:2, 2])
        x0, y0, x1, y1 = canvas_window(source_shape, tuple(centre))
        to_canvas = translation(-x0, -y0)  # source → canvas
        arrays = {"rgb": rgb, "depth": depth, "mask": mask}
        arrays = {k: (None if a is None else a[y0:y1, x0:x1]) for k, a in arrays.items()}
        if mask is not None:  # resampled bilinear as a 0..1 fraction, thresholded at ½ afterwards
            arrays["mask"] = arrays["mask"].astype(np.float32)
        ratio = min(1.0, self.resolution * eval_matrix[0, 0])  # canvas px per source px
        side = self.output_size / eval_matrix[0, 0]  # the crop's side in source px
        if ratio < 1.0:  # reduce the canvas first, mapping pixel centres as cv2 does
            size = (max(1, round((x1 - x0) * ratio)), max(1, round((y1 - y0) * ratio)))
            rx, ry = size[0] / (x1 - x0), size[1] / (y1 - y0)
            to_canvas = (
                np.array([[rx, 0.0, 0.5 * rx - 0.5], [0.0, ry, 0.5 * ry - 0.5], [0, 0, 1.0]]) @ to_canvas
            )
            for name, image in arrays.items():
                if image is not None:
                    flags = cv2.INTER_AREA if ratio < 0.5 else cv2.INTER_LINEAR  # as the eval path
                    arrays[name] = cv2.resize(image, size, interpolation=flags)
            side *= rx
        return {**arrays, "to_canvas": to_canvas, "side": np.float64(side),
                "source_shape": np.asarray(source_shape, np.int64)}

    def eval_from_canvas(self, canvas: dict[str, np.ndarray | None], polygons: np.ndarray) -> WarpedSample:
        """The eval crop / resize of a sample from its :meth:`canvas` (what the shards store) instead of its source.

        The source → output matrix is the eval one (:meth:`matrix`, from the canvas's ``source_shape``); the
        canvas → output map ``matrix · to_canvas⁻¹`` is a pure shift when the canvas is at the output scale (the
        default ``resolution=1``: Cornell's 400 × 300 canvas, Jacquard's 300²), so the arrays are then copied,
        not resampled.  Against :meth:`__call__` on the source, the difference is the canvas's own resize
        (``cv2.resize``, area below ½) instead of the eval warp (area to twice the scale, then bilinear):
        ``tests/test_shards.py`` states the largest difference of the network input.
        """
        source_shape = tuple(int(v) for v in canvas["source_shape"])
        matrix = self.matrix(source_shape, polygons)
        to_output = matrix @ np.linalg.inv(canvas["to_canvas"])
        size = (self.output_size, self.output_size)
        shift = np.allclose(to_output[:2, :2], np.eye(2), atol=1e-9) and np.allclose(
            to_output[:2, 2], np.round(to_output[:2, 2]), atol=1e-6)
        warped: dict[str, np.ndarray | None] = {}
        for name in ("rgb", "depth", "mask"):
            image = canvas.get(name)
            if image is None:
                warped[name] = None
            elif shift and name != "mask":
                x0, y0 = (int(round(-v)) for v in to_output[:2, 2])
                height, width = image.shape[:2]
                if 0 <= x0 and 0 <= y0 and x0 + size[0] <= width and y0 + size[1] <= height:
                    warped[name] = np.ascontiguousarray(image[y0:y0 + size[1], x0:x0 + size[0]])
                else:
                    warped[name] = cv2.warpAffine(image, to_output[:2], size, flags=cv2.INTER_LINEAR,
                                                  borderMode=cv2.BORDER_REPLICATE)
            elif name == "mask":
                moved = cv2.warpAffine(image, to_output[:2], size, flags=cv2.INTER_LINEAR,
                                       borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                warped[name] = (moved >= 0.5).astype(np.uint8)
            else:
                warped[name] = cv2.warpAffine(image, to_output[:2], size, flags=cv2.INTER_LINEAR,
                                              borderMode=cv2.BORDER_REPLICATE)
        moved_polygons = apply_matrix(polygons.reshape(-1, 2), matrix).reshape(-1, 4, 2)
        return self._keep_inside(warped, moved_polygons, matrix)

    def augment_canvas(
        self, canvas: dict[str, np.ndarray | None], polygons: np.ndarray, index: int, epoch: int = 0
    ) -> WarpedSample:
        """The random part of the train path on a :meth:`canvas` (not modified); polygons in source px."""
        return self._augmented(canvas, polygons, _seeds(self.seed, epoch, index))

    def _augmented(
        self, canvas_arrays: dict[str, np.ndarray | None], polygons: np.ndarray, seeds: tuple[int, int, int]
    ) -> WarpedSample:
        """The albumentations path (module docstring) on a :meth:`canvas`."""
        arrays = {k: canvas_arrays[k] for k in ("rgb", "depth", "mask")}
        rgb, depth, mask = arrays["rgb"], arrays["depth"], arrays["mask"]
        to_canvas, side = canvas_arrays["to_canvas"], float(canvas_arrays["side"])
        canvas = next(a for a in arrays.values() if a is not None).shape[:2]
        # three reference points (canvas corners) ride along to recover the matrix
        anchors = np.array([[0.0, 0.0], [canvas[1], 0.0], [0.0, canvas[0]]])
        points = np.concatenate([apply_matrix(polygons.reshape(-1, 2), to_canvas), anchors])
        data = {name: a for name, a in arrays.items() if a is not None}
        data["image"] = (
            data.pop("rgb") if rgb is not None else data.pop("depth") if depth is not None else data["mask"]
        )
        pipeline = self._pipeline(canvas, int(round(side)), self.photometric and rgb is not None)
        reseed(pipeline, seeds[0])
        out = pipeline(**data, keypoints=points)
        moved = np.asarray(out["keypoints"], np.float64)[:, :2]
        if int(round(side)) != self.output_size:  # A.Resize scales keypoints as x·r (pixel edges)
            moved += 0.5 * (self.output_size / round(side) - 1.0)
        canvas_to_output = np.eye(3)
        canvas_to_output[:2] = cv2.getAffineTransform(
            anchors.astype(np.float32), moved[-3:].astype(np.float32)
        )
        warped = {
            "rgb": out["image"] if rgb is not None else None,
            "depth": (out["image"] if rgb is None else out["depth"]) if depth is not None else None,
            "mask": (out["mask"] >= 0.5).astype(np.uint8) if mask is not None else None,
        }
        if self.photometric:
            self._perturb(warped, seeds)
        moved = moved[:-3].astype(np.float32).reshape(-1, 4, 2)
        return self._keep_inside(warped, moved, canvas_to_output @ to_canvas)

    def _perturb(self, warped: dict, seeds: tuple[int, int, int]) -> None:
        """Depth part of the photometric step, in place on the ``(S, S)`` output: noise, holes, inpainting."""
        if warped["depth"] is not None:
            all_valid = hole_free(warped["depth"])
            depth = add_depth_noise(warped["depth"], self.depth_noise, seeds[1], all_valid)
            depth, boxes = punch_holes(depth, self.depth_holes, self.hole_size, seeds[2])
            warped["depth"] = fill_holes(depth, boxes=boxes if all_valid else None)
