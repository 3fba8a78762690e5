"""Sample transforms: one affine map (2×3) applied to the images AND the grasp polygons together.

Coordinates are pixels with integer values at pixel centres (OpenCV's convention); ``x`` the column,
``y`` the row.  A transform is the composition, as 3×3 homogeneous matrices acting on column vectors
``(x, y, 1)`` of *source* pixels, of

1. the fixed, label-free eval crop/resize (:func:`crop_resize_matrix`): a square of side ``crop_size``
   centred on the image centre, resized to ``output_size``² (Cornell: 480 → 300; Jacquard: the whole
   square image → 300), and, when ``augment`` is on,
2. a random part in the output frame (:func:`random_output_matrix`): zoom in by ``1/z`` with
   ``z ~ U(0.5, 1.0)`` (the GG-CNN zoom), rotation by any angle ``φ ~ U(-π, π)``, a horizontal flip with
   probability ½ (with rotation by any angle this also covers vertical flips) and a translation of up
   to ``max_translation · output_size`` per axis, all about the output centre.

Images are warped by ``cv2.warpAffine``: rgb and depth bilinear with replicated borders, masks nearest
with a zero border.  Where the map shrinks the image by more than 2× (Jacquard: 1024 → 300), rgb and depth
are first reduced with ``cv2.resize(INTER_AREA)`` to twice the final scale and the matrix adjusted, so
that bilinear sampling does not alias (:func:`prescale_matrix`).  Polygon vertices go through the
same matrix; a grasp whose centre (the mean of its four vertices) falls outside the output image
(``[-½, S-½)`` per axis) is dropped.  Randomness comes from ``numpy.random.default_rng([seed, epoch,
index])``, so the same (seed, epoch, index) gives the same item in any process or worker.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

CROP_MODES = ("center", "gt_center")


def crop_resize_matrix(
    image_shape: tuple[int, int],
    output_size: int,
    crop_size: int | None = None,
    crop_center: tuple[float, float] | None = None,
) -> np.ndarray:
    """3×3 matrix mapping source pixels to a square crop resized to ``output_size``².

    Args:
        image_shape: ``(H, W)`` of the source image.
        output_size: side ``S`` of the output, pixels.
        crop_size: side of the square crop in source pixels; ``None`` → ``min(H, W)``.
        crop_center: ``(x, y)`` centre of the crop in source pixels; ``None`` → the image centre.  The
            crop is shifted to stay inside the image.
    Returns:
        ``(3, 3)`` float64 matrix ``A`` with ``[x_out, y_out, 1]ᵀ = A [x, y, 1]ᵀ``; pixel centres map to
        pixel centres (``x_out = (x - left + ½)·S/crop - ½``).
    """
    height, width = image_shape
    side = float(min(height, width) if crop_size is None else crop_size)
    if crop_center is None:
        centre_x, centre_y = (width - 1) / 2.0, (height - 1) / 2.0
    else:
        centre_x = float(np.clip(crop_center[0], (side - 1) / 2.0, width - 1 - (side - 1) / 2.0))
        centre_y = float(np.clip(crop_center[1], (side - 1) / 2.0, height - 1 - (side - 1) / 2.0))
    left, top = centre_x - (side - 1) / 2.0, centre_y - (side - 1) / 2.0
    scale = output_size / side
    return np.array(
        [
            [scale, 0.0, (0.5 - left) * scale - 0.5],
            [0.0, scale, (0.5 - top) * scale - 0.5],
            [0.0, 0.0, 1.0],
        ]
    )


def random_output_matrix(
    rng: np.random.Generator,
    output_size: int,
    zoom_range: tuple[float, float] = (0.5, 1.0),
    max_translation: float = 0.1,
    rotate: bool = True,
    flip: bool = True,
) -> np.ndarray:
    """3×3 random similarity of the output frame: zoom, rotation, flip and translation about its centre.

    Args:
        rng: the generator all draws come from (in a fixed order: zoom, angle, flip, tx, ty).
        output_size: side ``S``; the centre is ``((S-1)/2, (S-1)/2)``.
        zoom_range: ``z`` is drawn from ``U(*zoom_range)``; the image is magnified by ``1/z`` (the crop
            covers a fraction ``z`` of the eval crop, as in GG-CNN).
        max_translation: the shift of each axis is drawn from ``U(-t, t)·S``.
        rotate: rotate by ``φ ~ U(-π, π)``.
        flip: mirror left-right with probability ½.
    """
    zoom = rng.uniform(*zoom_range)
    angle = rng.uniform(-math.pi, math.pi)
    mirrored = rng.uniform() < 0.5
    shift = rng.uniform(-max_translation, max_translation, size=2) * output_size
    centre = (output_size - 1) / 2.0
    magnify = 1.0 / zoom
    cos_a, sin_a = (math.cos(angle), math.sin(angle)) if rotate else (1.0, 0.0)
    linear = magnify * np.array([[cos_a, sin_a], [-sin_a, cos_a]])  # counter-clockwise as seen
    if flip and mirrored:
        linear = linear @ np.diag([-1.0, 1.0])
    matrix = np.eye(3)
    matrix[:2, :2] = linear
    matrix[:2, 2] = np.array([centre, centre]) + shift - linear @ np.array([centre, centre])
    return matrix


def prescale_matrix(
    matrix: np.ndarray, image_shape: tuple[int, int]
) -> tuple[np.ndarray, tuple[int, int] | None]:
    """Split a strong reduction into an area resize and a milder warp.

    Args:
        matrix: ``(3, 3)`` source → output matrix.
        image_shape: ``(H, W)`` of the source.
    Returns:
        ``(matrix for the reduced image, (W', H') to resize the source to)``, or ``(matrix, None)`` when the
        map's scale (``sqrt |det|``, output pixels per source pixel) is at least ½.
    """
    scale = math.sqrt(abs(float(np.linalg.det(matrix[:2, :2]))))
    if scale >= 0.5:
        return matrix, None
    height, width = image_shape
    size = (max(1, round(width * 2 * scale)), max(1, round(height * 2 * scale)))
    rx, ry = size[0] / width, size[1] / height
    # cv2.resize maps pixel centres: x_small = (x + ½)·r - ½; invert it and compose.
    small_to_source = np.array(
        [[1 / rx, 0.0, 0.5 / rx - 0.5], [0.0, 1 / ry, 0.5 / ry - 0.5], [0.0, 0.0, 1.0]]
    )
    return matrix @ small_to_source, size


def polygon_centres(polygons: np.ndarray) -> np.ndarray:
    """Centres ``(N, 2)`` (mean of the four vertices) of polygons ``(N, 4, 2)``."""
    return polygons.mean(axis=1)


def apply_matrix(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Map points ``(..., 2)`` by a 2×3 or 3×3 affine matrix; float32 result of the same shape."""
    linear, offset = matrix[:2, :2], matrix[:2, 2]
    return (points.astype(np.float64) @ linear.T + offset).astype(np.float32)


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


class SampleTransform:
    """The eval crop/resize, optionally followed by random augmentation, of a sample's arrays and polygons.

    Args:
        output_size: side ``S`` of the output image, pixels.
        crop_size: side of the eval square crop in source pixels (``None`` → ``min(H, W)``).
        crop: ``"center"`` (label-free, the default) or ``"gt_center"``.  ``"gt_center"`` centres the crop
            on the mean of the ground-truth grasp centres — the legacy GG-CNN/GR-ConvNet Cornell crop.  It
            LEAKS LABELS into the input (the object always sits in the middle of the test image); use it
            only to reproduce the anchors' numbers.
        augment: add the random part (:func:`random_output_matrix`).
        seed: base seed of the per-item generator ``default_rng([seed, epoch, index])``.
        zoom_range, max_translation, rotate, flip: see :func:`random_output_matrix`.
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

    def matrix(
        self, image_shape: tuple[int, int], polygons: np.ndarray, index: int, epoch: int = 0
    ) -> np.ndarray:
        """The ``(3, 3)`` source → output matrix for item ``index`` at ``epoch``."""
        centre = None
        if self.crop == "gt_center" and len(polygons):
            centre = tuple(polygon_centres(polygons).mean(axis=0))
        matrix = crop_resize_matrix(image_shape, self.output_size, self.crop_size, centre)
        if self.augment:
            rng = np.random.default_rng([self.seed, epoch, index])
            random_part = random_output_matrix(
                rng, self.output_size, self.zoom_range, self.max_translation, self.rotate, self.flip
            )
            matrix = random_part @ matrix
        return matrix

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
        reference = next(a for a in (rgb, depth, mask) if a is not None)
        matrix = self.matrix(reference.shape[:2], polygons, index, epoch)
        size = (self.output_size, self.output_size)
        affine = matrix[:2].astype(np.float64)
        reduced_matrix, reduced_size = prescale_matrix(matrix, reference.shape[:2])
        reduced_affine = reduced_matrix[:2].astype(np.float64)
        rgb_out = depth_out = mask_out = None
        for name, image in (("rgb", rgb), ("depth", depth)):
            if image is None:
                continue
            if reduced_size is not None:
                image = cv2.resize(image, reduced_size, interpolation=cv2.INTER_AREA)
            warped = cv2.warpAffine(
                image, reduced_affine, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
            )
            if name == "rgb":
                rgb_out = warped
            else:
                depth_out = warped
        if mask is not None:
            mask_out = cv2.warpAffine(
                mask, affine, size, flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0
            )
        moved = apply_matrix(polygons.reshape(-1, 2), matrix).reshape(-1, 4, 2)
        centres = polygon_centres(moved)
        inside = (centres >= -0.5).all(axis=1) & (centres < self.output_size - 0.5).all(axis=1)
        return WarpedSample(rgb_out, depth_out, mask_out, moved[inside], matrix)
