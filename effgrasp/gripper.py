"""The gripper and the command it is given: one description (``gripper=``) that `effgrasp.detector`,
``effgrasp-predict``, ``effgrasp-eval sgt=true`` and the simulated trials (`effgrasp.synth.trials`) read.

Two things are kept apart (DESIGN.md, "Grasp execution"): the **grasp rectangle** (what the net predicts and the
rectangle metric scores: centre, angle, length = the object's width across the fingers, jaw) and the **gripper
command** (`GripperCommand`: where the fingers' midpoint goes, how far they open before they close, how deep the
fingertips go). The command is planned from the rectangle, the depth map and the `Gripper` (`plan_command`),
top-down along the camera's +z, in the depth image's pixels (``fx``, ``fy`` its focal lengths):

1. ``depth_m``: the median of the valid depths in a ``(2 r + 1)²`` window at the centre (r = 3 px,
   `effgrasp.camera.window_depth`); no valid depth there: no command.
2. The closing line's profile (`closing_profile`): at offsets ``s`` along the opening direction over
   ``± (max_opening / 2 + finger_thickness)``, 1 px apart, the nearest surface (least depth) across the finger's
   width (``finger_width``, the jaw band). Holes and pixels off the image are unknown and read as free.
3. The fingertips' depth: ``tip = min(depth_m + finger_depth, far - min_height)``, ``far`` the farthest surface
   on the profile (the support beside the object).
4. The object run: the connected offsets around the centre whose surface rises above the fingertips
   (``depth < tip - tolerance``). The fingers are centred on it (``shift_m`` along the opening direction) and
   opened to ``max(length · opening_scale + opening_margin, run + 2 clearance)``, at most ``max_opening``; the
   predicted length enters in metres at ``depth_m`` (``length · depth_m · |(cos a / fx, sin a / fy)|``).
5. Clearance: each finger's footprint (``finger_thickness`` beside the opening, ``finger_width`` across) must be
   free down to ``tip`` (nothing nearer than ``tip - tolerance``); else the opening widens 2 mm at a time up to
   ``max_opening``. ``reached`` is False when no opening is free: the command then keeps the opening whose
   fingers stop deepest, with ``tip_depth_m`` where they stop (at most ``depth_m``: no insertion).

`plan_grasps` plans each of a frame's top-k grasps and puts the first one whose fingers reach their depth first
(the others keep the decoder's order); when none does, the order is the decoder's. ``plan=False`` keeps the
decoder's order and commands ``length · opening_scale + opening_margin`` at the rectangle's centre, fingertips
``finger_depth`` below the centre's surface (no profile read).

Why these rules and defaults: docs/results/grasp-execution.md (the trial study, paired per scene).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from effgrasp.camera import window_depth
from effgrasp.errors import ConfigError

DEPTH_WINDOW_PX = 3  # radius of the centre's depth window (the detector's depth_window default)
OPENING_STEP_M = 0.002  # how far the opening widens per clearance test


@dataclass(frozen=True)
class Gripper:
    """A parallel-jaw gripper and how its pre-grasp opening is chosen; metres.

    Geometry: ``max_opening`` (largest distance between the fingers' inner faces), ``finger_width`` (finger
    size along the jaw, across the closing line), ``finger_thickness`` (along the closing line),
    ``finger_length`` (fingertip to palm), ``finger_depth`` (how far below the surface seen at the centre the
    fingertips go), ``min_height`` (how far above the support beside the object they stop).
    Command: ``opening_scale`` and ``opening_margin`` (the predicted opening × scale + margin, the least
    pre-grasp opening), ``clearance`` (space left each side of the object run), ``tolerance`` (how much nearer
    than the fingertips a surface may be and still count as free, for depth noise), ``recentre`` (centre the
    fingers on the object run and open them to at least run + 2 clearance; False: the rectangle's centre and the
    scaled opening, still widened for clearance), ``plan`` (read the depth map: recentre, clearance, the
    executable candidate first; False: the rectangle's centre and scaled opening, the decoder's order).

    The defaults are the simulated gripper of ``effgrasp-synth`` (the scenes' ``scene.json`` ``gripper``) with
    the command settings the trial study chose. A description that cannot work raises `ConfigError`.
    """

    max_opening: float = 0.085
    finger_width: float = 0.02
    finger_thickness: float = 0.01
    finger_length: float = 0.05
    finger_depth: float = 0.02
    min_height: float = 0.004
    opening_scale: float = 1.5
    opening_margin: float = 0.005
    clearance: float = 0.005
    tolerance: float = 0.002
    recentre: bool = True
    plan: bool = True

    def __post_init__(self) -> None:
        positive = ("max_opening", "finger_width", "finger_thickness", "finger_length", "finger_depth",
                    "opening_scale")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"gripper.{name}={value!r}: expected a number > 0 (metres; opening_scale a factor)")
        for name in ("min_height", "opening_margin", "clearance", "tolerance"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"gripper.{name}={value!r}: expected a number >= 0 (metres)")
        for name in ("finger_width", "finger_thickness"):
            if getattr(self, name) > self.max_opening:
                raise ConfigError(f"gripper.{name}={getattr(self, name)} is larger than gripper.max_opening="
                                  f"{self.max_opening}: no object fits such fingers (sizes in metres)")
        if self.min_height >= self.finger_length:
            raise ConfigError(f"gripper.min_height={self.min_height} must be below gripper.finger_length="
                              f"{self.finger_length} (metres)")

    @classmethod
    def from_dict(cls, record: Any) -> Gripper:
        """From a config node or dict (unknown keys: `ConfigError` naming them); None: the default gripper."""
        if record is None:
            return cls()
        if isinstance(record, Gripper):
            return record
        values = dict(record)
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ConfigError(f"gripper: unknown keys {unknown}; expected some of {sorted(names)}")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class GripperCommand:
    """What the gripper is told for one grasp, in the depth image's pixels and the camera's metres.

    Attributes:
        cx, cy: the fingers' midpoint in pixels (the rectangle's centre moved ``shift_m`` along the opening).
        angle: the opening direction, radians (the rectangle's, effgrasp convention).
        opening_m: the pre-grasp opening, metres (≤ ``max_opening``).
        depth_m: the surface depth at the rectangle's centre (camera z), metres.
        tip_depth_m: the camera z the fingertips descend to, metres (``tip_depth_m - depth_m``: the insertion).
        shift_m: how far the fingers' midpoint moved from the rectangle's centre along the opening, metres.
        reached: both finger footprints are free down to ``tip_depth_m``.
        rank: the grasp's place in the decoder's order (0: its top-1).
    """

    cx: float
    cy: float
    angle: float
    opening_m: float
    depth_m: float
    tip_depth_m: float
    shift_m: float
    reached: bool
    rank: int = 0

    def to_record(self) -> dict[str, Any]:
        """The JSON record (``effgrasp-predict``'s ``command``): pixels, degrees and metres."""
        return {"cx": self.cx, "cy": self.cy, "angle_deg": math.degrees(self.angle), "opening_m": self.opening_m,
                "depth_m": self.depth_m, "tip_depth_m": self.tip_depth_m, "shift_m": self.shift_m,
                "reached": self.reached, "rank": self.rank}


def metres_per_pixel(angle: float, depth: float, fx: float, fy: float) -> tuple[float, float]:
    """Metres per pixel at camera depth ``depth`` along the opening direction ``(cos a, -sin a)`` of image
    angle ``angle`` and along the jaw direction ``(sin a, cos a)``: ``depth · |(cos a / fx, sin a / fy)|`` and
    ``depth · |(sin a / fx, cos a / fy)|``."""
    c, s = math.cos(angle), math.sin(angle)
    return depth * math.hypot(c / fx, s / fy), depth * math.hypot(s / fx, c / fy)


def closing_profile(depth: np.ndarray, cx: float, cy: float, angle: float, half_span_m: float, band_m: float,
                    z: float, fx: float, fy: float) -> tuple[np.ndarray, np.ndarray]:
    """The nearest surface across a band along the closing line.

    Args:
        depth: ``(H, W)`` camera z, metres; holes 0 / NaN / inf.
        cx, cy, angle: the line's centre (pixels) and its direction ``(cos a, -sin a)`` in the image.
        half_span_m: the profile runs over offsets ``[-half_span_m, half_span_m]`` along the line, metres.
        band_m: the band's width across the line (the finger width), metres.
        z, fx, fy: the depth at which metres become pixels, and the focal lengths (pixels).
    Returns:
        ``(offsets (N,) metres, nearest (N,) metres)``: samples 1 px apart (at least 3 across the band); the
        least valid depth across the band at each offset, ``inf`` where the band holds none (holes, off the image).
    """
    c, s = math.cos(angle), math.sin(angle)
    along = z * math.hypot(c / fx, s / fy)  # metres per pixel along the line
    across = z * math.hypot(s / fx, c / fy)
    n_along = max(int(math.ceil(half_span_m / along)), 1)
    n_across = max(int(math.ceil(band_m / across)), 3)
    offsets = np.arange(-n_along, n_along + 1, dtype=np.float64) * along
    widths = np.linspace(-band_m / 2.0, band_m / 2.0, n_across)
    # image displacement of one metre along (c, -s) and across (s, c), at depth z
    x = cx + (offsets[:, None] * c * fx + widths[None, :] * s * fx) / z
    y = cy + (-offsets[:, None] * s * fy + widths[None, :] * c * fy) / z
    height, width = depth.shape
    cols, rows = np.rint(x).astype(np.int64), np.rint(y).astype(np.int64)
    inside = (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
    values = np.full(x.shape, np.inf)
    values[inside] = depth[rows[inside], cols[inside]]
    values[~(np.isfinite(values) & (values > 0))] = np.inf
    return offsets, values.min(axis=1)


def _footprints_nearest(offsets: np.ndarray, nearest: np.ndarray, shift: float, opening: float,
                        thickness: float) -> float:
    """The nearest surface under both fingers of ``opening`` centred at ``shift`` (``inf``: free)."""
    left = (offsets >= shift - opening / 2.0 - thickness) & (offsets <= shift - opening / 2.0)
    right = (offsets >= shift + opening / 2.0) & (offsets <= shift + opening / 2.0 + thickness)
    under = nearest[left | right]
    return float(under.min()) if under.size else math.inf


def _object_run(offsets: np.ndarray, blocked: np.ndarray) -> tuple[float, float] | None:
    """``(left, right)`` metres of the connected blocked offsets around 0 (each sample ± half a step), or
    None when the centre's sample is not blocked."""
    centre = int(np.argmin(np.abs(offsets)))
    if not blocked[centre]:
        return None
    free = np.flatnonzero(~blocked)
    left_free, right_free = free[free < centre], free[free > centre]
    left = int(left_free[-1]) + 1 if left_free.size else 0
    right = int(right_free[0]) - 1 if right_free.size else len(offsets) - 1
    half_step = (offsets[1] - offsets[0]) / 2.0 if len(offsets) > 1 else 0.0
    return float(offsets[left] - half_step), float(offsets[right] + half_step)


def plan_command(grasp: Sequence[float], depth: np.ndarray, fx: float, fy: float, gripper: Gripper,
                 rank: int = 0) -> GripperCommand | None:
    """The command for one grasp ``(cx, cy, angle, length[, ...])`` (pixels, radians) of a frame whose
    ``depth`` is ``(H, W)`` camera z in metres (holes 0 / NaN) and whose focal lengths are ``fx``, ``fy``
    (pixels); the rules are the module doc's. None when the centre has no valid depth."""
    cx, cy, angle, length = (float(v) for v in grasp[:4])
    z = window_depth(depth, cx, cy, DEPTH_WINDOW_PX)
    if z is None:
        return None
    along, _ = metres_per_pixel(angle, z, fx, fy)
    least = min(length * along * gripper.opening_scale + gripper.opening_margin, gripper.max_opening)
    if not gripper.plan:
        return GripperCommand(cx, cy, angle, least, z, z + gripper.finger_depth, 0.0, True, rank)
    thickness = gripper.finger_thickness
    offsets, nearest = closing_profile(depth, cx, cy, angle, gripper.max_opening / 2.0 + thickness + along,
                                       gripper.finger_width, z, fx, fy)
    seen = nearest[np.isfinite(nearest)]
    far = float(seen.max()) if seen.size else z
    tip = min(z + gripper.finger_depth, far - gripper.min_height)
    run = _object_run(offsets, nearest < tip - gripper.tolerance) if gripper.recentre else None
    shift, opening = 0.0, least
    if run is not None:
        shift = (run[0] + run[1]) / 2.0
        opening = min(max(least, run[1] - run[0] + 2.0 * gripper.clearance), gripper.max_opening)
    deepest = (opening, -math.inf)
    while True:
        under = _footprints_nearest(offsets, nearest, shift, opening, thickness)
        if under >= tip - gripper.tolerance:
            reached, tip_depth = True, tip
            break
        if under > deepest[1]:
            deepest = (opening, under)
        if opening >= gripper.max_opening:
            opening, reached = deepest[0], False
            tip_depth = max(min(tip, deepest[1] - gripper.min_height), z)
            break
        opening = min(opening + OPENING_STEP_M, gripper.max_opening)
    c, s = math.cos(angle), math.sin(angle)
    return GripperCommand(cx + shift * c * fx / z, cy - shift * s * fy / z, angle, opening, z, tip_depth, shift,
                          reached, rank)


def plan_grasps(grasps: np.ndarray, depth: np.ndarray, fx: float, fy: float, gripper: Gripper
                ) -> tuple[list[int], list[GripperCommand | None]]:
    """Plan every grasp of one frame and choose the one to execute.

    Args:
        grasps: ``(k, >= 4)`` rows ``(cx, cy, angle, length, ...)`` in the decoder's order (pixels, radians);
            rows with a score column ``<= 0`` (index 5, the decoder's padding) are not planned.
        depth, fx, fy, gripper: as `plan_command`.
    Returns:
        ``(order, commands)``: ``order`` the grasps' indices with the first planned grasp whose fingers reach
        their depth moved to the front (the rest in the decoder's order; the decoder's order when none does),
        ``commands[i]`` grasp i's command (None: padding, or no depth at its centre).
    """
    rows = np.asarray(grasps, dtype=np.float64).reshape(len(grasps), -1)
    commands: list[GripperCommand | None] = []
    for rank, row in enumerate(rows):
        padding = rows.shape[1] > 5 and row[5] <= 0
        commands.append(None if padding else plan_command(row, depth, fx, fy, gripper, rank))
    order = list(range(len(rows)))
    if gripper.plan:
        first = next((i for i, command in enumerate(commands) if command is not None and command.reached), None)
        if first is not None:
            order = [first] + [i for i in order if i != first]
    return order, commands
