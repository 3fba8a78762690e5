"""The depth channel's normalisation (``data.depth_norm``), one function for training, eval, predict and the
detector; every checkpoint records its choice (``data.depth_norm``; old checkpoints without it read ``mean``).

``mean`` (GG-CNN's, the paper's configs): ``clip(d - mean(d), -1, 1)``.  A tilted view saturates it: on an
oblique camera the bare table alone spans a metre of depth (Cornell: 0.76 → 2.0 m), far more than any object.

``table`` (view-robust): depth relative to the supporting surface, in metres, ``clip(d - surface, -1, 1)``:

1. a plane fitted to the *inverse* depth by trimmed least squares — exact for a flat table seen at any tilt
   through a pinhole camera (``1/z`` of a plane is affine in the pixel coordinates), robust to objects and a
   background as long as the table is the largest surface (each of ``PLANE_ITERATIONS`` refits keeps the
   ``PLANE_KEEP`` fraction of grid points nearest the previous fit);
2. a grey-level closing (dilation then erosion, a ``window`` × ``window`` square, ``window = TABLE_WINDOW ·
   side``) of what the plane leaves: it keeps steps (a table edge, the floor beyond), planes and plateaus
   larger than the window, and fills every closer structure narrower than the window — the objects.  So the
   bare table, the floor and a far wall read ≈ 0, an object reads ``-(its height along the view ray)``, and the
   curvature a plane cannot follow (depth written as Euclidean range, lens effects) is removed up to the
   closing's bias on a convex surface (``a · (window / 2)²`` for a bowl ``a · r²``; a flat table written as range
   through a 55° view tilted 30° at 0.8 m keeps at most 3.1 cm of its 30 cm span, ``tests/test_depth_norm.py``).

Objects narrower than the window in at least one direction are kept whole; a larger one keeps its outline.

``table_bg``: ``table``, with the surfaces that do not rest on the table read as background (0, the table's
level) before the closing — a wall or shelf behind a finite table, boxes stacked beyond its edge.  After the
plane fit these read as an object 30-70 cm tall across the top of a Cornell crop (issue 32), where a net puts
wrong grasps.  The rule (:func:`background_mask`): split the pixels raised more than ``BACKGROUND_RISE`` above
the plane into surfaces at every depth step over ``BACKGROUND_STEP`` (an object's outline against what lies
behind it), and drop each surface that touches the image border *and* reaches more than ``BACKGROUND_HEIGHT``
above the plane — higher than a graspable tabletop object stands.  What lies farther than the table plane
(a floor beyond the edge, the foot of a wall below the table's level) reads 0 too, before the closing: under
``table`` such a lower surround lifts the closing, and an object standing at the table's edge reads taller than
it is (9 cm too tall for a 9 cm box in the ray-cast test).  An object on the table, at its edge or in front of a
wall with a gap behind it, is kept; one that leans on the wall (no depth step between them) or rises more than
30 cm at the border goes with it (``tests/test_depth_norm.py``, a ray-cast scene).

Holes (NaN, inf, values <= 0: a sensor's missing pixels) are filled first along the table (:func:`without_holes`:
the plane of step 1 plus the residual from it inpainted from each hole's rim), so a hole reads what surrounds
it — ≈ 0 on the table, the object's height on an object — under both normalisations; a map that is all holes
reads 0.  Inpainting the raw depth instead (the readers' way) misses by centimetres inside a wide hole on an
oblique view, where depth changes fast; the residual is nearly flat.  (The readers and the detector hand over
maps without holes; this keeps a direct caller right too.)
"""

from __future__ import annotations

import cv2
import numpy as np

DEPTH_NORMS = ("mean", "table", "table_bg")
PLANE_GRID = 32  # grid points per side used by the plane fit
PLANE_ITERATIONS = 6
PLANE_KEEP = 0.5
TABLE_WINDOW = 0.35  # closing window as a fraction of the image side
BACKGROUND_RISE = 0.015  # metres above the table plane from which a pixel is part of a raised surface
BACKGROUND_STEP = 0.02  # metres of depth between neighbours that separate two surfaces
BACKGROUND_HEIGHT = 0.30  # metres: a raised surface at the image border reaching higher is background


def check_depth_norm(depth_norm: str) -> str:
    """``depth_norm`` itself; ``ValueError`` naming the choices when it is not one of :data:`DEPTH_NORMS`."""
    if depth_norm not in DEPTH_NORMS:
        raise ValueError(f"depth_norm must be one of {DEPTH_NORMS}, got {depth_norm!r}")
    return depth_norm


def _plane_terms(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.stack([np.ones_like(u), u, v], axis=-1)


def table_plane(depth: np.ndarray) -> np.ndarray:
    """The depth ``(H, W)`` (metres) of the plane fitted to the inverse of ``depth`` (see the module doc).

    Pixels ``<= 0`` (holes) are ignored; with fewer than 3 valid grid points the surface is the median depth.
    """
    height, width = depth.shape
    rows = np.linspace(0, height - 1, min(PLANE_GRID, height)).round().astype(int)
    cols = np.linspace(0, width - 1, min(PLANE_GRID, width)).round().astype(int)
    grid_v, grid_u = np.meshgrid(rows, cols, indexing="ij")
    values = depth[grid_v, grid_u].astype(np.float64)
    valid = np.isfinite(values) & (values > 0)
    if valid.sum() < 3:
        positive = depth[depth > 0]
        return np.full(depth.shape, float(np.median(positive)) if positive.size else 1.0, np.float32)
    terms = _plane_terms(grid_u[valid] / max(width - 1, 1), grid_v[valid] / max(height - 1, 1))
    target = 1.0 / values[valid]
    keep = np.ones(target.shape, bool)
    for _ in range(PLANE_ITERATIONS):
        coef = np.linalg.lstsq(terms[keep], target[keep], rcond=None)[0]
        residual = np.abs(terms @ coef - target)
        keep = residual <= np.quantile(residual, PLANE_KEEP)
    u = np.arange(width, dtype=np.float64) / max(width - 1, 1)
    v = np.arange(height, dtype=np.float64) / max(height - 1, 1)
    inverse = coef[0] + coef[1] * u[None, :] + coef[2] * v[:, None]
    floor = 1.0 / max(float(np.nanmax(values[valid])) * 10.0, 1e-3)  # a plane running to infinity in view
    return (1.0 / np.maximum(inverse, floor)).astype(np.float32)


def without_holes(depth: np.ndarray) -> np.ndarray | None:
    """``depth`` ``(H, W)`` float32 metres with its holes (NaN, inf, <= 0) filled along the table: the plane of
    :func:`table_plane` (fitted to the valid pixels) plus the residual from it, inpainted into each hole from
    its rim (``cv2.inpaint``, Navier-Stokes, radius 1, on a one-pixel reflected border).  The map itself when
    it has no hole; None when it is all holes."""
    depth = depth.astype(np.float32, copy=False)
    holes = ~np.isfinite(depth) | (depth <= 0)
    if not holes.any():
        return depth
    if holes.all():
        return None
    plane = table_plane(depth)
    residual = np.where(holes, np.float32(0.0), depth - plane).astype(np.float32)
    padded = cv2.copyMakeBorder(residual, 1, 1, 1, 1, cv2.BORDER_REFLECT)
    mask = cv2.copyMakeBorder(holes.astype(np.uint8), 1, 1, 1, 1, cv2.BORDER_REFLECT)
    filled = cv2.inpaint(padded, mask, 1, cv2.INPAINT_NS)[1:-1, 1:-1]
    return np.where(holes, plane + filled, depth).astype(np.float32)


def background_mask(depth: np.ndarray, surface: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool: the raised surfaces of ``depth`` that do not rest on the table (module doc, ``table_bg``).

    Args:
        depth: ``(H, W)`` float32 metres without holes.
        surface: ``(H, W)`` float32 metres, the fitted table plane (:func:`table_plane`).
    """
    height = surface - depth  # metres nearer the camera than the table plane
    raised = height > BACKGROUND_RISE
    none = np.zeros(depth.shape, bool)
    if not raised.any():
        return none
    steps = none.copy()
    rows = np.abs(np.diff(depth, axis=0)) > BACKGROUND_STEP
    steps[1:] |= rows
    steps[:-1] |= rows
    cols = np.abs(np.diff(depth, axis=1)) > BACKGROUND_STEP
    steps[:, 1:] |= cols
    steps[:, :-1] |= cols
    cells = raised & ~steps
    count, labels = cv2.connectedComponents(cells.astype(np.uint8), connectivity=4)
    if count <= 1:
        return none
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    border = border[border > 0]
    if not border.size:
        return none
    tallest = np.full(count, -np.inf)
    np.maximum.at(tallest, labels[cells], height[cells])
    chosen = border[tallest[border] > BACKGROUND_HEIGHT]
    if not chosen.size:
        return none
    mask = np.isin(labels, chosen)
    # the outline pixels (a step) between a background surface and its raised neighbours go with it
    grown = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return mask | (grown & raised & steps)


def table_relative(depth: np.ndarray, window: int | None = None, background: bool = False) -> np.ndarray:
    """``depth - surface`` ``(H, W)`` float32 metres: ≈ 0 on the table and the background, negative on objects;
    holes read what surrounds them (:func:`without_holes`), a map of holes only reads 0.

    ``window``: side of the closing's square in pixels (default ``TABLE_WINDOW`` of the shorter side, odd).
    ``background``: the surfaces of :func:`background_mask` read 0 (``depth_norm="table_bg"``).
    """
    filled = without_holes(depth)
    if filled is None:
        return np.zeros(depth.shape, np.float32)
    depth = filled
    surface = table_plane(depth)
    residual = depth - surface
    if background:
        residual[background_mask(depth, surface)] = 0.0
        np.minimum(residual, 0.0, out=residual)  # nothing rests below the table: beyond its edge is background
    if window is None:
        window = int(round(TABLE_WINDOW * min(depth.shape))) | 1
    if window > 1:
        kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (window, window))
        residual = residual - cv2.morphologyEx(residual, cv2.MORPH_CLOSE, kernel, borderType=cv2.BORDER_REFLECT)
    return residual


def normalise_depth(depth: np.ndarray, out: np.ndarray | None = None, depth_norm: str = "mean") -> np.ndarray:
    """The network's depth channel ``(S, S)`` float32 of a depth map in metres (module doc; holes read what
    surrounds them), clipped to ±1.

    ``out``: an ``(S, S)`` float32 array to write into (default: a new one).
    """
    depth = depth.astype(np.float32, copy=False)
    if depth_norm == "mean":
        filled = without_holes(depth)
        if filled is None:
            filled = np.zeros(depth.shape, np.float32)
        out = np.subtract(filled, filled.mean(), out=out)
    elif depth_norm in ("table", "table_bg"):
        relative = table_relative(depth, background=depth_norm == "table_bg")
        if out is None:
            out = relative
        else:
            out[...] = relative
    else:
        check_depth_norm(depth_norm)
    return np.clip(out, -1.0, 1.0, out=out)
