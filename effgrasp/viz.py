"""Pictures of grasps and of the network's maps: grasps drawn on images, q / angle / width figures.

Everything here renders off-screen: figures are built as ``matplotlib.figure.Figure`` objects on an Agg
canvas (no pyplot state, no display, no backend switch), so the module is safe in scripts, tests, worker
processes and notebooks alike (a notebook shows a figure with ``IPython.display.Image(figure_png(fig))``).

Conventions (those of :mod:`effgrasp.geometry`): a grasp row is ``(cx, cy, angle, length, jaw[, score])``
in pixels / radians, angle counter-clockwise from the image x-axis as seen; a polygon is ``(4, 2)`` corners
``p0..p3`` with ``p0→p1`` along the opening and ``p1→p2`` along a jaw. Drawings colour the opening edges
(``p0p1``, ``p2p3``) green and the jaws (``p1p2``, ``p3p0``) red, so that a picture shows which way the
gripper closes. Maps are those of :mod:`effgrasp.representation`: q in [0, 1], cos 2θ, sin 2θ, and width =
``length / max_width_px``; the angle shown is ``½·atan2(sin, cos)`` in degrees, the width in pixels.
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from effgrasp.geometry import grasps_to_polygons
from effgrasp.representation import MAP_KEYS

# BGR colours of draw_grasps (it returns a BGR canvas for cv2.imwrite, as effgrasp.predict did).
OPENING_BGR = (0, 200, 0)
JAW_BGR = (0, 0, 255)
# Colours of the figure overlays (matplotlib names).
OPENING_COLOUR = "lime"
JAW_COLOUR = "red"
GT_COLOUR = "yellow"
# The three map panels: (title, colour map, value range given max_width_px).
PANEL_TITLES = ("quality q", "angle (deg)", "opening (px)")
PANEL_CMAPS = ("jet", "hsv", "jet")


# ----------------------------------------------------------------------------------------------- arrays


def to_numpy(array: Any) -> np.ndarray:
    """A torch tensor (any device, with or without grad) or array-like as a numpy array."""
    if isinstance(array, torch.Tensor):
        return array.detach().cpu().numpy()
    return np.asarray(array)


def maps_to_arrays(maps: Mapping[str, Any], index: int = 0) -> dict[str, np.ndarray]:
    """One image's maps as ``(H, W)`` float32 arrays.

    Args:
        maps: dict with keys q, cos, sin, width; each value a ``(B, 1, H, W)`` batch (image ``index`` is
            taken), a ``(1, H, W)`` single map or an ``(H, W)`` map; torch tensors or arrays.
        index: the image of a batch.
    Returns:
        ``{"q", "cos", "sin", "width"} → (H, W) float32``.
    """
    out = {}
    for key in MAP_KEYS:
        value = to_numpy(maps[key]).astype(np.float32, copy=False)
        if value.ndim == 4:
            value = value[index, 0]
        elif value.ndim == 3:
            value = value[0]
        if value.ndim != 2:
            raise ValueError(f"map {key!r} has shape {to_numpy(maps[key]).shape}; expected (B,1,H,W), (1,H,W) "
                             "or (H,W)")
        out[key] = value
    return out


def angle_map_deg(cos2: np.ndarray, sin2: np.ndarray) -> np.ndarray:
    """The grasp angle ``½·atan2(sin 2θ, cos 2θ)`` in degrees, in [-90, 90], of ``(H, W)`` maps."""
    return np.degrees(0.5 * np.arctan2(sin2, cos2))


def map_panels(maps: Mapping[str, Any], max_width_px: float) -> list[np.ndarray]:
    """The three displayed ``(H, W)`` arrays: q, angle (degrees), opening (pixels = width · max_width_px)."""
    arrays = maps_to_arrays(maps)
    return [arrays["q"], angle_map_deg(arrays["cos"], arrays["sin"]), arrays["width"] * float(max_width_px)]


def panel_limits(max_width_px: float) -> list[tuple[float, float]]:
    """Colour-scale ranges of the three panels: q (0, 1), angle (-90, 90) degrees, opening (0, max) px."""
    return [(0.0, 1.0), (-90.0, 90.0), (0.0, float(max_width_px))]


def display_image(image: Any) -> np.ndarray:
    """A network input ``(C, H, W)`` (C = 1 depth, 3 RGB, 4 ``[d, r, g, b]``) as something to show.

    Returns ``(H, W, 3)`` uint8 RGB (channels min-max scaled together, undoing the per-image mean
    subtraction up to a gain) when the input has colour, else the ``(H, W)`` float32 depth channel.
    """
    image = to_numpy(image).astype(np.float32, copy=False)
    if image.ndim != 3 or image.shape[0] not in (1, 3, 4):
        raise ValueError(f"expected a (C, H, W) network input with C in (1, 3, 4), got shape {image.shape}")
    if image.shape[0] == 1:
        return image[0]
    rgb = image[-3:].transpose(1, 2, 0)
    low, high = float(rgb.min()), float(rgb.max())
    scaled = (rgb - low) / (high - low) if high > low else np.zeros_like(rgb)
    return np.ascontiguousarray((scaled * 255.0).round().astype(np.uint8))


def grasp_polygons(grasps: Any) -> np.ndarray:
    """``(k, 5 or 6)`` grasp rows → ``(k', 4, 2)`` float64 corners, dropping rows with score ≤ 0 (6 columns)."""
    rows = to_numpy(grasps).astype(np.float64)
    if rows.size == 0:
        return np.zeros((0, 4, 2))
    rows = rows.reshape(-1, rows.shape[-1])
    if rows.shape[1] >= 6:
        rows = rows[rows[:, 5] > 0]
    if len(rows) == 0:
        return np.zeros((0, 4, 2))
    return grasps_to_polygons(torch.from_numpy(np.ascontiguousarray(rows[:, :5]))).numpy()


# ----------------------------------------------------------------------------------------------- cv2 drawings


def _points(corners: np.ndarray) -> list[tuple[int, int]]:
    return [tuple(int(round(v)) for v in c) for c in corners]


def draw_grasps(image: np.ndarray, records: Sequence[Mapping[str, float]]) -> np.ndarray:
    """The grasps drawn on an ``(H, W, 3)`` uint8 RGB image; returns a BGR copy (ready for ``cv2.imwrite``).

    ``records`` are dicts ``{cx, cy, angle_deg, length_px, jaw_px, ...}`` in the image's pixels (as
    `effgrasp.geometry.Grasp.to_record` makes them), best first. Opening edges green ``(0, 200, 0)``, jaws
    red ``(0, 0, 255)`` (BGR); lines ``max(1, round(max(H, W) / 300))`` pixels thick, doubled for the first.
    """
    canvas = cv2.cvtColor(image, cv2.COLOR_RGB2BGR).copy()
    thickness = max(1, round(max(image.shape[:2]) / 300))
    for rank, rec in enumerate(records):
        row = torch.tensor([[rec["cx"], rec["cy"], math.radians(rec["angle_deg"]), rec["length_px"], rec["jaw_px"]]])
        p = _points(grasps_to_polygons(row)[0].numpy())
        width = thickness * (2 if rank == 0 else 1)
        cv2.line(canvas, p[0], p[1], OPENING_BGR, width)
        cv2.line(canvas, p[2], p[3], OPENING_BGR, width)
        cv2.line(canvas, p[1], p[2], JAW_BGR, width)
        cv2.line(canvas, p[3], p[0], JAW_BGR, width)
    return canvas


def draw_polygons(image: np.ndarray, polygons: Any, color: Sequence[int] = (255, 255, 0),
                  thickness: int | None = None) -> np.ndarray:
    """Closed outlines of ``(N, 4, 2)`` polygons (x, y pixels) drawn on a copy of ``image``.

    Args:
        image: ``(H, W, 3)`` uint8 in any channel order, or ``(H, W)`` uint8 grey; not modified.
        polygons: ``(N, 4, 2)`` (or one ``(4, 2)``) corners; tensor or array; N may be 0.
        color: line colour in the image's own channel order (a grey level's first entry for 2-D images).
        thickness: pixels; default ``max(1, round(max(H, W) / 300))``.
    Returns:
        The drawn copy, same shape and dtype as ``image``.
    """
    canvas = np.ascontiguousarray(image).copy()
    if thickness is None:
        thickness = max(1, round(max(canvas.shape[:2]) / 300))
    corners = to_numpy(polygons).astype(np.float64).reshape(-1, 4, 2)
    corners = corners[np.isfinite(corners).all(axis=(1, 2))]
    colour = tuple(int(c) for c in color)
    if canvas.ndim == 2:
        colour = colour[:1]
    for quad in corners:
        points = np.array(_points(quad), np.int32).reshape(-1, 1, 2)
        cv2.polylines(canvas, [points], isClosed=True, color=colour, thickness=int(thickness))
    return canvas


# ----------------------------------------------------------------------------------------------- figures


def new_figure(width_in: float, height_in: float) -> Figure:
    """A pyplot-free figure on an Agg canvas (constrained layout)."""
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def figure_png(fig: Figure, dpi: int = 80) -> bytes:
    """The figure rendered as PNG bytes."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()


def save_maps(path: Path | str, maps: Mapping[str, Any], max_width_px: float) -> None:
    """A PNG at ``path`` with the q, angle (½·atan2(sin, cos), degrees) and width (pixels) maps.

    ``maps``: keys q, cos, sin, width, each ``(B, 1, H, W)`` (the first image is shown), ``(1, H, W)`` or
    ``(H, W)``; width holds ``length / max_width_px``. One row of three panels with colour bars, 80 dpi.
    """
    fig = new_figure(12, 4)
    axes = fig.subplots(1, 3)
    for ax, title, data, cmap, (low, high) in zip(axes, PANEL_TITLES, map_panels(maps, max_width_px), PANEL_CMAPS,
                                                  panel_limits(max_width_px), strict=True):
        shown = ax.imshow(data, cmap=cmap, vmin=low, vmax=high)
        ax.set_title(title)
        ax.axis("off")
        fig.colorbar(shown, ax=ax, fraction=0.046)
    fig.savefig(path, dpi=80)


def _plot_polygons(ax: Axes, corners: np.ndarray, linewidth: float, opening: str, jaw: str,
                   first_width: float | None = None) -> None:
    """Draw ``(N, 4, 2)`` corners on ``ax``: opening edges in ``opening``, jaws in ``jaw`` (data coords)."""
    for rank, quad in enumerate(corners):
        width = first_width if (rank == 0 and first_width is not None) else linewidth
        for start, end, colour in ((0, 1, opening), (2, 3, opening), (1, 2, jaw), (3, 0, jaw)):
            ax.plot(quad[[start, end], 0], quad[[start, end], 1], color=colour, linewidth=width,
                    solid_capstyle="round")


def _show_input(ax: Axes, image: np.ndarray, shape: tuple[int, int]) -> None:
    """``image`` (RGB or depth) stretched over the ``shape = (H, W)`` pixel grid of the maps."""
    h, w = shape
    extent = (-0.5, w - 0.5, h - 0.5, -0.5)
    if image.ndim == 2:
        ax.imshow(image, cmap="gray", extent=extent, interpolation="nearest")
    else:
        ax.imshow(image, extent=extent, interpolation="nearest")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.axis("off")


def figure_maps(
    image: Any,
    maps_pred: Mapping[str, Any],
    maps_gt: Mapping[str, Any] | None = None,
    grasps_pred: Any | None = None,
    polygons_gt: Any | None = None,
    max_width_px: float = 150.0,
    title: str | None = None,
) -> Figure:
    """Input with grasps, q, angle and width maps; the ground truth beside the prediction when given.

    Layout: one row per map set — ``ground truth`` first (when ``maps_gt`` is given), then ``prediction`` —
    of four panels: the input with grasps, q (its maximum in the title), angle (degrees), opening (pixels).
    Each of the three map columns has one colour bar shared by its rows (q 0..1, angle -90..90, opening
    0..``max_width_px``), so the figure has ``4 · rows + 3`` axes.

    Args:
        image: ``(H, W, 3)`` uint8 / float RGB or ``(H, W)`` depth; also a ``(C, H, W)`` network input
            (see :func:`display_image`). Stretched over the maps' pixel grid when its size differs.
        maps_pred: predicted maps, keys q, cos, sin, width, each ``(H, W)`` (``(1, H, W)``, ``(B, 1, H, W)``
            and torch tensors are accepted; the first image is used).
        maps_gt: target maps of the same shape, or None.
        grasps_pred: ``(k, 6)`` decoded rows ``(cx, cy, angle, length, jaw, score)`` in map pixels
            (rows with score ≤ 0 skipped; the first, the best, drawn thicker), or None.
        polygons_gt: ``(N, 4, 2)`` ground-truth polygons in map pixels, or None. Drawn in the ground-truth
            row (opening green, jaws red), or thin yellow under the predicted grasps when there is no
            ground-truth row.
        max_width_px: the width maps hold ``length / max_width_px``.
        title: optional figure title.
    Returns:
        The figure (Agg canvas; render with :func:`figure_png` or ``fig.savefig``).
    """
    pred = maps_to_arrays(maps_pred)
    shape = pred["q"].shape
    shown = to_numpy(image)
    if shown.ndim == 3 and shown.shape[0] in (1, 3, 4) and shown.shape[-1] != 3:  # a (C, H, W) network input
        shown = display_image(shown)
    rows: list[tuple[str, Mapping[str, Any]]] = []
    if maps_gt is not None:
        rows.append(("ground truth", maps_gt))
    rows.append(("prediction", maps_pred))
    gt_corners = None if polygons_gt is None else to_numpy(polygons_gt).astype(np.float64).reshape(-1, 4, 2)
    pred_corners = None if grasps_pred is None else grasp_polygons(grasps_pred)
    line = max(0.8, 1.2 * 300.0 / max(300.0, float(max(shape))))

    fig = new_figure(4 * 3.2, len(rows) * 3.2 + (0.4 if title else 0.0))
    axes = np.asarray(fig.subplots(len(rows), 4, squeeze=False))
    images: list[list] = [[], [], []]
    for row, (label, maps) in enumerate(rows):
        arrays = maps_to_arrays(maps)
        if arrays["q"].shape != shape:
            raise ValueError(f"{label} maps are {arrays['q'].shape}, prediction maps {shape}")
        ax = axes[row, 0]
        _show_input(ax, shown, shape)
        if label == "ground truth":
            if gt_corners is not None:
                _plot_polygons(ax, gt_corners, line, OPENING_COLOUR, JAW_COLOUR)
            ax.set_title(f"input + ground truth ({0 if gt_corners is None else len(gt_corners)})")
        else:
            if gt_corners is not None and maps_gt is None:
                _plot_polygons(ax, gt_corners, 0.6 * line, GT_COLOUR, GT_COLOUR)
            if pred_corners is not None:
                _plot_polygons(ax, pred_corners, line, OPENING_COLOUR, JAW_COLOUR, first_width=2.0 * line)
            ax.set_title(f"input + top-{0 if pred_corners is None else len(pred_corners)} grasps")
        for col, (name, data, cmap, (low, high)) in enumerate(zip(
                PANEL_TITLES, map_panels(arrays, max_width_px), PANEL_CMAPS, panel_limits(max_width_px),
                strict=True)):
            ax = axes[row, col + 1]
            images[col].append(ax.imshow(data, cmap=cmap, vmin=low, vmax=high, interpolation="nearest"))
            peak = f" (max {float(data.max()):.2f})" if col == 0 else ""  # q of an untrained net is tiny
            ax.set_title(f"{'GT' if label == 'ground truth' else 'pred'} {name}{peak}")
            ax.axis("off")
    for col in range(3):
        fig.colorbar(images[col][-1], ax=list(axes[:, col + 1]), fraction=0.046, shrink=0.9)
    if title:
        fig.suptitle(title)
    return fig


def figure_gallery(entries: Sequence[Mapping[str, Any]], per_row: int = 2) -> Figure:
    """The failure gallery: for each wrong top-1 grasp, the input with the ground truth and that grasp, and q.

    Args:
        entries: worst first (``test_gallery`` of `effgrasp.module.GraspModule`), each a dict with ``image`` (a
            ``(C, S, S)`` network input, see :func:`display_image`), ``q`` ``(S, S)``, ``polygons`` ``(N, 4, 2)``
            ground truth and ``grasps`` ``(k, 6)`` decoded rows (the first is the top-1) in map pixels, and
            ``path``, ``score``, ``best_iou``, ``angle_diff_deg`` for the title.
        per_row: entries side by side.
    Returns:
        A figure of ``ceil(len(entries) / per_row)`` rows of ``2 · per_row`` panels: ``input + GT + top-1`` (the
        ground truth thin yellow, the top-1 thick with its opening edges green and jaws red) and ``q`` (0..1, with
        the top-1 drawn the same way), titled ``rank. file · score · IoU · angle difference``; unused panels off.
    """
    rows = max(1, math.ceil(len(entries) / per_row))
    fig = new_figure(per_row * 2 * 3.0, rows * 3.3)
    axes = np.asarray(fig.subplots(rows, 2 * per_row, squeeze=False))
    for ax in axes.flat:
        ax.axis("off")
    for rank, entry in enumerate(entries):
        q = to_numpy(entry["q"]).astype(np.float32)
        shape = q.shape
        line = max(0.8, 1.2 * 300.0 / max(300.0, float(max(shape))))
        top1 = grasp_polygons(to_numpy(entry["grasps"])[:1])
        truth = to_numpy(entry["polygons"]).astype(np.float64).reshape(-1, 4, 2)
        left, right = axes[rank // per_row, 2 * (rank % per_row)], axes[rank // per_row, 2 * (rank % per_row) + 1]
        _show_input(left, display_image(entry["image"]), shape)
        _plot_polygons(left, truth, 0.6 * line, GT_COLOUR, GT_COLOUR)
        _plot_polygons(left, top1, 2.0 * line, OPENING_COLOUR, JAW_COLOUR)
        angle = float(entry.get("angle_diff_deg", float("nan")))
        left.set_title(f"{rank + 1}. {Path(str(entry['path'])).name}\nscore {float(entry['score']):.2f} · IoU "
                       f"{float(entry.get('best_iou', 0.0)):.2f} · Δθ {'—' if math.isnan(angle) else f'{angle:.0f}°'}",
                       fontsize=8)
        right.imshow(q, cmap=PANEL_CMAPS[0], vmin=0.0, vmax=1.0, interpolation="nearest")
        _plot_polygons(right, top1, 1.5 * line, OPENING_COLOUR, JAW_COLOUR)
        right.set_xlim(-0.5, shape[1] - 0.5)
        right.set_ylim(shape[0] - 0.5, -0.5)
        right.set_title(f"q (max {float(q.max()):.2f}), {len(truth)} GT", fontsize=8)
    return fig


def depth_picture(depth: np.ndarray) -> np.ndarray:
    """``(H, W)`` depth (metres, holes NaN) as ``(H, W, 3)`` uint8 RGB: viridis from the nearest to the farthest
    valid depth, holes at the median (what `effgrasp-predict` and `effgrasp-app` draw a depth-only frame's grasps on)."""
    filled = np.nan_to_num(depth, nan=float(np.nanmedian(depth)))
    scaled = cv2.normalize(filled, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return cv2.applyColorMap(scaled, cv2.COLORMAP_VIRIDIS)[..., ::-1]
