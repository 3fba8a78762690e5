"""What the page of `effgrasp.app` shows of one detection: the grasps drawn on the colour and depth images, the
q / angle / width maps, and the grasp records, as one plain-JSON record the page renders.

- Grasps: ``records`` are `effgrasp.geometry.Grasp.to_record`'s dicts, the very list `effgrasp-predict` writes
  (pixels of the input, ``angle_deg`` counter-clockwise as seen; with intrinsics and depth ``position_m``,
  ``yaw_deg``, ``opening_m``, ``jaw_m``, ``approach`` and the gripper ``command`` with ``tip_position_m``);
  the page prints them, it computes nothing.
- Pictures (`frame_pictures`): `effgrasp.viz.draw_grasps` on the RGB image and on the depth image shown as
  `effgrasp-predict` shows a depth-only frame (`effgrasp.viz.depth_picture`: viridis over the valid range, holes at the
  median), as JPEG data URIs.
- Maps (`map_pictures`): the three panels of `effgrasp.viz.save_maps` (`effgrasp.viz.map_panels`: q, angle in
  degrees, opening in pixels, in network pixels of the crop) with its colour maps and ranges
  (`effgrasp.viz.PANEL_CMAPS`, `effgrasp.viz.panel_limits`), coloured by lookup instead of a matplotlib
  figure (2 ms instead of ~300 ms a frame); each with its range and a CSS gradient for the legend.
"""

from __future__ import annotations

import base64
from collections.abc import Mapping, Sequence
from typing import Any

import cv2
import numpy as np
from matplotlib import colormaps

from effgrasp.viz import PANEL_CMAPS, PANEL_TITLES, depth_picture, draw_grasps, map_panels, panel_limits

MAP_NAMES = ("q", "angle", "width")  # the keys of `map_pictures`, in `effgrasp.viz.PANEL_TITLES`' order
# The page's pictures are JPEGs: 640 x 480 in under 1 ms where a PNG takes 6-15 ms (opencv, any zlib level, on a
# loaded 2-core EPYC), and five a frame; at quality 92 the drawn lines stay sharp enough to read.
JPEG_QUALITY = 92
LEGEND_STOPS = 11  # colours sampled from a colour map for its CSS legend


def jpeg_data_uri(bgr: np.ndarray) -> str:
    """``(H, W, 3)`` uint8 BGR (or ``(H, W)`` grey) as a ``data:image/jpeg;base64,...`` URI."""
    ok, encoded = cv2.imencode(".jpg", np.ascontiguousarray(bgr), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:  # pragma: no cover - cv2 encodes any uint8 image
        raise RuntimeError("JPEG encoding failed")
    return "data:image/jpeg;base64," + base64.b64encode(encoded.tobytes()).decode("ascii")


def frame_pictures(rgb: np.ndarray | None, depth: np.ndarray | None, records: Sequence[Mapping[str, Any]]
                   ) -> dict[str, str | None]:
    """``{"rgb", "depth"}``: the grasps (best first, the first drawn thicker; opening edges green, jaws red)
    drawn on each image given (``rgb`` ``(H, W, 3)`` uint8 RGB, ``depth`` ``(H, W)`` metres), as JPEG data URIs;
    None for an image not given."""
    return {"rgb": None if rgb is None else jpeg_data_uri(draw_grasps(np.ascontiguousarray(rgb), records)),
            "depth": None if depth is None else jpeg_data_uri(draw_grasps(np.ascontiguousarray(depth_picture(depth)),
                                                                        records))}


def legend_gradient(cmap: str) -> str:
    """A CSS ``linear-gradient`` (left = low) of the matplotlib colour map ``cmap``."""
    colours = colormaps[cmap](np.linspace(0.0, 1.0, LEGEND_STOPS))[:, :3]
    stops = ", ".join(f"rgb({r:.0f}, {g:.0f}, {b:.0f})" for r, g, b in np.round(colours * 255.0))
    return f"linear-gradient(to right, {stops})"


def map_pictures(maps: Mapping[str, Any], max_width_px: float) -> dict[str, dict[str, Any]]:
    """The q, angle and width maps of one frame (``maps``: a `effgrasp.detector.Detection`'s, each
    ``(1, 1, S, S)``; width holds ``length / max_width_px``) as ``{name: {"src", "title", "low", "high",
    "legend", "peak"}}``: ``(S, S)`` pictures in network pixels coloured over ``[low, high]`` with
    `effgrasp.viz`'s colour maps, the panel's title, its CSS legend and the map's largest value."""
    pictures = {}
    for name, title, data, cmap, (low, high) in zip(MAP_NAMES, PANEL_TITLES, map_panels(maps, max_width_px),
                                                    PANEL_CMAPS, panel_limits(max_width_px), strict=True):
        scaled = np.clip((data - low) / (high - low), 0.0, 1.0)
        rgba = colormaps[cmap](scaled, bytes=True)
        pictures[name] = {"src": jpeg_data_uri(cv2.cvtColor(rgba[..., :3], cv2.COLOR_RGB2BGR)), "title": title,
                          "low": low, "high": high, "legend": legend_gradient(cmap), "peak": float(data.max())}
    return pictures


def page_record(label: str, modality: str, records: list[dict[str, Any]], maps: Mapping[str, Any],
                max_width_px: float, rgb: np.ndarray | None, depth: np.ndarray | None) -> dict[str, Any]:
    """The page's record of one checkpoint's detection on one frame: ``{"ok": True, "checkpoint", "modality",
    "grasps": records, "metric": whether the grasps have camera-frame fields, "size": [W, H], "pictures":
    frame_pictures, "maps": map_pictures}``."""
    reference = rgb if rgb is not None else depth
    return {"ok": True, "checkpoint": label, "modality": modality, "grasps": records,
            "metric": any("position_m" in record for record in records),
            "size": [int(reference.shape[1]), int(reference.shape[0])],
            "pictures": frame_pictures(rgb, depth, records), "maps": map_pictures(maps, max_width_px)}
