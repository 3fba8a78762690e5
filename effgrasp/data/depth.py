"""Operations on depth maps: ``(H, W)`` float32 metres, holes as NaN, inf or values <= 0.

- :func:`resample_image` (the eval resampling of any image) and :func:`resample_depth` (the same for a
  depth map with holes: they get no weight);
- :func:`add_depth_noise` and :func:`punch_holes`: the train-time depth perturbation (seeded);
- :func:`inpaint_depth` (the ggcnn way, whole map) and :func:`fill_holes` (the same, hole by hole in small
  windows); :func:`hole_free`.

The readers (`effgrasp.data.cornell`, `effgrasp.data.jacquard`) inpaint sensor holes at the source scale;
`effgrasp.data.transforms.SampleTransform` resamples, perturbs and refills; the detector feeds raw
sensor frames through :func:`resample_depth`. (The depth *normalisation* is `effgrasp.data.depth_norm`.)
"""

from __future__ import annotations

import cv2
import numpy as np

MAX_WINDOWED_HOLES = 32  # fill_holes inpaints each hole in its own window up to this many, else the whole map


def inpaint_depth(depth: np.ndarray) -> np.ndarray:
    """Fill holes (NaN, inf, <= 0) of an ``(H, W)`` float32 depth map in metres, the ggcnn way.

    Pad by one pixel (reflect), scale by the largest absolute valid depth so values lie in [0, 1], run
    ``cv2.inpaint`` (Navier-Stokes, radius 1) on the hole mask, unpad and scale back.  A map without holes
    is returned unchanged (as float32); a map that is all holes becomes zeros.
    """
    depth = depth.astype(np.float32, copy=False)
    holes = ~np.isfinite(depth) | (depth <= 0)
    if not holes.any():
        return depth
    if holes.all():
        return np.zeros_like(depth)
    filled = np.where(holes, 0.0, depth).astype(np.float32)
    padded = cv2.copyMakeBorder(filled, 1, 1, 1, 1, cv2.BORDER_DEFAULT)
    mask = cv2.copyMakeBorder(holes.astype(np.uint8), 1, 1, 1, 1, cv2.BORDER_DEFAULT)
    scale = float(np.abs(filled).max())
    result = cv2.inpaint(padded / scale, mask, 1, cv2.INPAINT_NS)[1:-1, 1:-1] * scale
    return result.astype(np.float32)


def resample_image(image: np.ndarray, matrix: np.ndarray, reduced_size: tuple[int, int] | None,
                   size: tuple[int, int]) -> np.ndarray:
    """The eval resampling (`effgrasp.data.warp.prescale_matrix`'s area resize to ``reduced_size``, then a bilinear warp
    by ``matrix`` with a replicated border) of an ``(H, W, ...)`` image to ``size`` ``(W, H)``."""
    if reduced_size is not None:
        image = cv2.resize(image, reduced_size, interpolation=cv2.INTER_AREA)
    return cv2.warpAffine(image, matrix[:2], size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def resample_depth(depth: np.ndarray, matrix: np.ndarray, reduced_size: tuple[int, int] | None,
                   size: tuple[int, int]) -> np.ndarray:
    """:func:`resample_image` of an ``(H, W)`` float32 depth map in metres that may have holes.

    A map without holes (what the readers give: they inpaint at the source scale) is resampled as it is.
    Otherwise the holes get no weight: depth·valid and valid are resampled together and divided (each
    output pixel is the interpolation of its *valid* source neighbours), and the output pixels with no valid
    neighbour are inpainted at the output scale (:func:`fill_holes`).  That is what the detector feeds a raw
    sensor frame through: ~15× cheaper than inpainting the whole 640 × 480 frame first, and the same
    wherever the holes are isolated pixels (within the sensor's millimetres elsewhere).

    Returns:
        ``(H', W')`` float32 without holes (zeros when the map is all holes, as ``inpaint_depth``).
    """
    if hole_free(depth):
        return resample_image(depth, matrix, reduced_size, size)
    depth = depth.astype(np.float32, copy=False)
    valid = (depth > 0) & (depth < np.inf)  # NaN compares False
    weight = resample_image(valid.view(np.uint8).astype(np.float32), matrix, reduced_size, size)
    total = resample_image(np.where(valid, depth, np.float32(0)), matrix, reduced_size, size)
    resampled = np.divide(total, weight, out=np.zeros_like(weight), where=weight > 1e-3)
    return fill_holes(resampled)


def add_depth_noise(depth: np.ndarray, std: float, seed: int, all_valid: bool | None = None) -> np.ndarray:
    """``depth + N(0, std²)`` where the depth is valid (finite and > 0); holes are left as they are.

    Args:
        depth: ``(H, W)`` float32 metres.
        std: standard deviation, metres.
        seed: seed of OpenCV's generator (which is per thread, so the result depends on the seed only).
        all_valid: whether ``depth`` has no hole, when the caller knows (None: checked here).
    Returns:
        a new ``(H, W)`` float32 array.
    """
    noise = np.empty(depth.shape, np.float32)
    cv2.setRNGSeed(int(seed) % 2**31)
    cv2.randn(noise, 0.0, float(std))
    if hole_free(depth) if all_valid is None else all_valid:
        return depth + noise
    valid = np.isfinite(depth) & (depth > 0)
    return np.where(valid, depth + noise, depth)


def hole_free(depth: np.ndarray) -> bool:
    """Whether every pixel of ``depth`` is finite and > 0 (NaN propagates through ``min``)."""
    low = depth.min()
    return bool(np.isfinite(low) and low > 0)


def punch_holes(depth: np.ndarray, max_holes: int, max_size: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """With probability ½, set 1..``max_holes`` random rectangles of side 2..``max_size`` px to 0.

    The structured-light dropout of small patches (``CoarseDropout``'s job, drawn here with numpy so that
    the boxes are known and the filling needs no connected-component search).

    Args:
        depth: ``(H, W)`` float32 metres (not modified).
        max_holes: largest number of holes (0: none).
        max_size: largest hole side, pixels.
        seed: seed of the draw.
    Returns:
        ``(depth with the holes, boxes (K, 4) int64 of x0, y0, x1, y1 (exclusive))``.
    """
    rng = np.random.default_rng(seed)
    if max_holes <= 0 or rng.random() >= 0.5:
        return depth, np.zeros((0, 4), np.int64)
    height, width = depth.shape
    count = int(rng.integers(1, max_holes + 1))
    sizes = rng.integers(2, max(2, max_size) + 1, size=(count, 2))  # (w, h)
    x0 = (rng.random(count) * np.maximum(width - sizes[:, 0] + 1, 0)).astype(np.int64)
    y0 = (rng.random(count) * np.maximum(height - sizes[:, 1] + 1, 0)).astype(np.int64)
    boxes = np.stack([x0, y0, np.minimum(x0 + sizes[:, 0], width), np.minimum(y0 + sizes[:, 1], height)], 1)
    depth = depth.copy()
    for bx0, by0, bx1, by1 in boxes:
        depth[by0:by1, bx0:bx1] = 0.0
    return depth, boxes


def fill_holes(depth: np.ndarray, margin: int = 4, boxes: np.ndarray | None = None) -> np.ndarray:
    """:func:`inpaint_depth` of each hole (NaN, inf, <= 0) in a window around it.

    Same result as inpainting the whole map where the holes are small and apart (Navier-Stokes of radius
    1 looks only at the hole's rim), at a fraction of the cost: a 300² map with one 8 px hole takes ~0.2 ms
    instead of ~5 ms.

    Args:
        depth: ``(H, W)`` float32 metres.
        margin: valid pixels kept around each hole's bounding box, pixels.
        boxes: ``(K, 4)`` ``x0, y0, x1, y1`` (exclusive) known to hold every hole (from :func:`punch_holes`
            on a map without holes): skips the connected-component search; ``None`` finds them.
    Returns:
        ``(H, W)`` float32 without holes (a map that is all holes becomes zeros, as ``inpaint_depth``).
    """
    if boxes is not None:
        if not len(boxes):
            return depth
        sizes = np.stack([boxes[:, 0], boxes[:, 1], boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]], 1)
    else:
        holes = ~np.isfinite(depth) | (depth <= 0)
        if not holes.any():
            return depth
        if holes.all():
            return np.zeros_like(depth)
        count, _, stats, _ = cv2.connectedComponentsWithStats(holes.astype(np.uint8), connectivity=8)
        if count - 1 > MAX_WINDOWED_HOLES:  # many holes: one inpainting of the whole map is cheaper
            return inpaint_depth(depth)
        sizes = stats[1:count, :4]
    filled = depth.copy()
    height, width = depth.shape
    for x, y, w, h in sizes:
        y0, y1 = max(0, y - margin), min(height, y + h + margin)
        x0, x1 = max(0, x - margin), min(width, x + w + margin)
        filled[y0:y1, x0:x1] = inpaint_depth(filled[y0:y1, x0:x1])
    return filled
