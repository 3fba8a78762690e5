"""The pixel maps of the sample transforms (`effgrasp.data.transforms`): ``(3, 3)`` homogeneous matrices
acting on column vectors ``(x, y, 1)`` of *source* pixels, integer values at pixel centres (OpenCV's
convention; ``x`` the column, ``y`` the row).

- `crop_resize_matrix`: the eval map, a square crop resized to ``S``² (pixel centres to pixel centres);
- `prescale_matrix`: a reduction by more than 2× split into an area resize and a milder warp;
- `canvas_window`, `translation`: the train path's canvas (the largest source window centred on the crop);
- `apply_matrix`: points ``(..., 2)`` mapped by a matrix; `polygon_centres`: a grasp polygon's centre.
"""

from __future__ import annotations

import math

import numpy as np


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


def translation(dx: float, dy: float) -> np.ndarray:
    """The ``(3, 3)`` matrix of a shift by ``(dx, dy)`` pixels."""
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def canvas_window(image_shape: tuple[int, int], centre: tuple[float, float]) -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)``: the largest window of the image whose centre is ``centre`` rounded to ½ px.

    For the image centre (the label-free crop) this is the whole image.
    """
    bounds = []
    for value, size in zip(centre, image_shape[::-1], strict=True):
        rounded = round(2.0 * float(value)) / 2.0
        half = min(rounded + 0.5, size - 0.5 - rounded)
        bounds.append((int(round(rounded + 0.5 - half)), int(round(rounded + 0.5 + half))))
    (x0, x1), (y0, y1) = bounds
    return x0, y0, x1, y1
