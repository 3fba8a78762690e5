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

`plan_grasps` plans each of a frame's top-k grasps; with ``reorder`` (an option, off by default) it puts the
first one whose fingers reach their depth first (the others keep the decoder's order; when none does, the order
is the decoder's). ``plan=False`` keeps the decoder's order and commands ``length · opening_scale +
opening_margin`` at the rectangle's centre, fingertips ``finger_depth`` below the centre's surface (no profile
read).

Why these rules and defaults: docs/results/grasp-execution.md (the trial study, paired per scene).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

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
    scaled opening, still widened for clearance), ``reorder`` (the first candidate whose fingers reach their
    depth comes first: more simulated lifts, but on real images with an assumed camera it lowered the rectangle
    top-1, so it is off by default), ``plan`` (read the depth map at all; False: the rectangle's centre and the
    scaled opening).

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
    reorder: bool = False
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
        cx, cy, angle: the line's centre (pixels) and its image direction ``(cos a, -sin a)``; the band runs
            across it along ``(sin a, cos a)``.
        half_span_m: the profile runs over offsets ``[-half_span_m, half_span_m]`` along the line, metres.
        band_m: the band's width across the line (the finger width), metres.
        z, fx, fy: the depth at which pixels become metres (`metres_per_pixel`), and the focal lengths.
    Returns:
        ``(offsets (N,) metres, nearest (N,) metres)``: samples 1 px apart (at least 3 across the band); the
        least valid depth across the band at each offset, ``inf`` where the band holds none (holes, off the image).
    """
    offsets, nearest, count = closing_profiles(depth, np.array([[cx, cy, angle]]), np.array([z]), half_span_m,
                                               band_m, fx, fy)
    middle = (offsets.shape[1] - 1) // 2
    return offsets[0, middle - count[0]:middle + count[0] + 1], nearest[0, middle - count[0]:middle + count[0] + 1]


def closing_profiles(depth: np.ndarray, lines: np.ndarray, z: np.ndarray, half_span_m: float, band_m: float,
                     fx: float, fy: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`closing_profile` of several lines at once: ``lines`` ``(k, 3)`` rows ``(cx, cy, angle)``, ``z``
    ``(k,)`` metres. Returns ``(offsets (k, 2N + 1), nearest (k, 2N + 1), counts (k,))``: line i's profile is
    the middle ``2 counts[i] + 1`` samples (the others, beyond its span, read ``inf``)."""
    cx, cy, angle = (lines[:, i].astype(np.float64) for i in range(3))
    c, s = np.cos(angle), np.sin(angle)
    along = z * np.hypot(c / fx, s / fy)  # metres per pixel along each line and across it
    across = z * np.hypot(s / fx, c / fy)
    counts = np.maximum(np.ceil(half_span_m / along - 1e-12), 1).astype(np.int64)
    widths_count = np.maximum(np.ceil(band_m / across - 1e-12), 3).astype(np.int64)
    big_n, big_w = int(counts.max()), int(widths_count.max())
    steps = np.arange(-big_n, big_n + 1, dtype=np.float64)  # pixels along the line
    j = np.minimum(np.arange(big_w)[None, :], widths_count[:, None] - 1)  # extra columns repeat the last
    widths = (-band_m / 2.0 + band_m * j / (widths_count[:, None] - 1)) / across[:, None]  # (k, W) pixels
    x = cx[:, None, None] + steps[None, :, None] * c[:, None, None] + widths[:, None, :] * s[:, None, None]
    y = cy[:, None, None] - steps[None, :, None] * s[:, None, None] + widths[:, None, :] * c[:, None, None]
    height, width = depth.shape
    cols, rows = np.rint(x).astype(np.int64), np.rint(y).astype(np.int64)
    inside_cols, inside_rows = np.clip(cols, 0, width - 1), np.clip(rows, 0, height - 1)
    values = np.ascontiguousarray(depth).ravel().take(inside_rows * width + inside_cols)
    valid = (inside_cols == cols) & (inside_rows == rows) & (values > 0) & (values < np.inf)  # not NaN, inf, 0
    nearest = np.where(valid, values, np.inf).min(axis=2)
    nearest[np.abs(steps)[None, :] > counts[:, None]] = np.inf
    return steps[None, :] * along[:, None], nearest, counts


def window_depths(depth: np.ndarray, us: np.ndarray, vs: np.ndarray, radius: int = DEPTH_WINDOW_PX) -> np.ndarray:
    """`effgrasp.camera.window_depth` at many pixels ``(k,)``: ``(k,)`` metres, NaN where it gives None (the
    median of the valid depths of each clipped window, from one sort)."""
    us, vs = np.asarray(us, np.float64), np.asarray(vs, np.float64)
    ok = np.isfinite(us) & np.isfinite(vs)
    height, width = depth.shape
    span = np.arange(-radius, radius + 1)
    rows = np.rint(np.where(ok, vs, 0.0)).astype(np.int64)[:, None, None] + span[None, :, None]
    cols = np.rint(np.where(ok, us, 0.0)).astype(np.int64)[:, None, None] + span[None, None, :]
    inside = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
    patch = np.where(inside, depth[np.clip(rows, 0, height - 1), np.clip(cols, 0, width - 1)], np.nan)
    patch = np.where(np.isfinite(patch) & (patch > 0), patch, np.nan).reshape(len(us), -1)
    ordered = np.sort(patch, axis=1)  # NaN last
    valid = np.isfinite(patch).sum(axis=1)
    low, high = np.maximum(valid - 1, 0) // 2, np.minimum(valid // 2, patch.shape[1] - 1)
    index = np.arange(len(us))
    median = (ordered[index, low] + ordered[index, high]) / 2.0
    return np.where(ok & (valid > 0), median, np.nan)


def _footprints_nearest(offsets: np.ndarray, nearest: np.ndarray, along: np.ndarray, shift: np.ndarray,
                        openings: np.ndarray, thickness: float) -> np.ndarray:
    """``(k, J)``: the nearest surface under either finger for each of ``openings`` ``(k, J)`` (metres) of line
    i, fingers centred at ``shift[i]``: the least of ``nearest[i]`` over the offsets in ``[shift - o/2 -
    thickness, shift - o/2]`` and ``[shift + o/2, shift + o/2 + thickness]`` (``inf``: free). Line i's
    ``offsets (k, M)`` are ``(j - M // 2) · along[i]`` (`closing_profiles`)."""
    k, m = nearest.shape
    middle = m // 2
    padded = np.concatenate([nearest, np.full((k, 1), np.inf)], axis=1)  # column m: outside the profile
    width = int(np.ceil(thickness / along.min())) + 2
    under = np.full(openings.shape, np.inf)
    step = along[:, None]
    for low, high in ((shift[:, None] - openings / 2.0 - thickness, shift[:, None] - openings / 2.0),
                      (shift[:, None] + openings / 2.0, shift[:, None] + openings / 2.0 + thickness)):
        start = np.ceil(low / step - 1e-9).astype(np.int64) + middle
        stop = np.floor(high / step + 1e-9).astype(np.int64) + middle
        index = start[..., None] + np.arange(width)
        index = np.where((index <= stop[..., None]) & (index >= 0) & (index < m), index, m)
        values = np.take_along_axis(padded, index.reshape(k, -1), axis=1).reshape(index.shape)
        under = np.minimum(under, values.min(axis=-1))
    return under


def _object_runs(offsets: np.ndarray, blocked: np.ndarray, along: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(found (k,), left (k,), right (k,))``: for each line whose centre sample (the middle one) is blocked,
    the metres of its connected blocked run around the centre (each end sample ± half a step)."""
    k, m = blocked.shape
    middle = m // 2
    free_left = ~blocked[:, :middle][:, ::-1]  # nearest to the centre first
    free_right = ~blocked[:, middle + 1:]
    left = np.where(free_left.any(axis=1), middle - 1 - free_left.argmax(axis=1), -1) + 1
    right = np.where(free_right.any(axis=1), middle + 1 + free_right.argmax(axis=1), m) - 1
    index = np.arange(k)
    return blocked[:, middle], offsets[index, left] - along / 2.0, offsets[index, right] + along / 2.0


def plan_command(grasp: Sequence[float], depth: np.ndarray, fx: float, fy: float, gripper: Gripper,
                 rank: int = 0) -> GripperCommand | None:
    """The command for one grasp ``(cx, cy, angle, length[, ...])`` (pixels, radians) of a frame whose
    ``depth`` is ``(H, W)`` camera z in metres (holes 0 / NaN) and whose focal lengths are ``fx``, ``fy``
    (pixels); the rules are the module doc's. None when the centre has no valid depth."""
    command = _plan_rows(np.asarray(grasp, dtype=np.float64)[None, :4], depth, fx, fy, gripper)[0]
    return None if command is None else dataclasses.replace(command, rank=rank)


def _plan_rows(rows: np.ndarray, depth: np.ndarray, fx: float, fy: float, gripper: Gripper
               ) -> list[GripperCommand | None]:
    """The commands of ``rows`` ``(k, >= 4)`` (see `plan_command`; rank = the row's index), all rows at once:
    the depths at the centres, the closing-line profiles, the runs, and the clearance of every opening tried
    (steps 1-5 of the module doc)."""
    z_all = window_depths(depth, rows[:, 0], rows[:, 1])
    commands: list[GripperCommand | None] = [None] * len(rows)
    live = np.flatnonzero(np.isfinite(z_all))
    if not live.size:
        return commands
    cx, cy, angle, length = (rows[live, i].astype(np.float64) for i in range(4))
    z = z_all[live]
    c, s = np.cos(angle), np.sin(angle)
    along = z * np.hypot(c / fx, s / fy)  # metres per pixel along each closing line
    least = np.minimum(length * along * gripper.opening_scale + gripper.opening_margin, gripper.max_opening)
    if not gripper.plan:
        for j, i in enumerate(live):
            commands[i] = GripperCommand(float(cx[j]), float(cy[j]), float(angle[j]), float(least[j]), float(z[j]),
                                         float(z[j]) + gripper.finger_depth, 0.0, True, int(i))
        return commands
    thickness, tolerance = gripper.finger_thickness, gripper.tolerance
    span = gripper.max_opening / 2.0 + thickness + float(along.max())
    offsets, nearest, _ = closing_profiles(depth, np.stack([cx, cy, angle], 1), z, span, gripper.finger_width,
                                           fx, fy)
    far = np.where(np.isfinite(nearest), nearest, -np.inf).max(axis=1)
    tip = np.minimum(z + gripper.finger_depth, np.where(np.isfinite(far), far, z) - gripper.min_height)
    shift, opening = np.zeros(len(live)), least.copy()
    if gripper.recentre:
        found, left, right = _object_runs(offsets, nearest < tip[:, None] - tolerance, along)
        shift = np.where(found, (left + right) / 2.0, 0.0)
        opening = np.where(found, np.minimum(np.maximum(least, right - left + 2.0 * gripper.clearance),
                                             gripper.max_opening), least)
    # the openings tried, 2 mm apart from each line's first up to max_opening (always tried)
    count = int(np.floor(max(gripper.max_opening - float(opening.min()), 0.0) / OPENING_STEP_M + 1e-9)) + 2
    openings = np.minimum(opening[:, None] + OPENING_STEP_M * np.arange(count)[None, :], gripper.max_opening)
    under = _footprints_nearest(offsets, nearest, along, shift, openings, thickness)
    free = under >= tip[:, None] - tolerance
    reached = free.any(axis=1)
    pick = np.where(reached, free.argmax(axis=1), under.argmax(axis=1))  # first free, else first deepest
    index = np.arange(len(live))
    chosen, stop = openings[index, pick], under[index, pick]
    tip_depth = np.where(reached, tip, np.maximum(np.minimum(tip, stop - gripper.min_height), z))
    for j, i in enumerate(live):
        commands[i] = GripperCommand(float(cx[j] + shift[j] / along[j] * c[j]),
                                     float(cy[j] - shift[j] / along[j] * s[j]), float(angle[j]), float(chosen[j]),
                                     float(z[j]), float(tip_depth[j]), float(shift[j]), bool(reached[j]), int(i))
    return commands


def plan_grasps(grasps: np.ndarray, depth: np.ndarray, fx: float, fy: float, gripper: Gripper
                ) -> tuple[list[int], list[GripperCommand | None]]:
    """Plan every grasp of one frame and choose the one to execute.

    Args:
        grasps: ``(k, >= 4)`` rows ``(cx, cy, angle, length, ...)`` in the decoder's order (pixels, radians);
            rows with a score column ``<= 0`` (index 5, the decoder's padding) are not planned.
        depth, fx, fy, gripper: as `plan_command`.
    Returns:
        ``(order, commands)``: ``order`` the grasps' indices, the decoder's order or, with ``gripper.reorder``,
        the first planned grasp whose fingers reach their depth moved to the front (the rest in the decoder's
        order; the decoder's order when none does), ``commands[i]`` grasp i's command (None: padding, or no
        depth at its centre).
    """
    rows = np.asarray(grasps, dtype=np.float64).reshape(len(grasps), -1)
    planned = np.flatnonzero(rows[:, 5] > 0) if rows.shape[1] > 5 else np.arange(len(rows))
    commands: list[GripperCommand | None] = [None] * len(rows)
    for i, command in zip(planned, _plan_rows(rows[planned], depth, fx, fy, gripper), strict=True):
        commands[i] = None if command is None else dataclasses.replace(command, rank=int(i))
    order = list(range(len(rows)))
    if gripper.plan and gripper.reorder:
        first = next((i for i, command in enumerate(commands) if command is not None and command.reached), None)
        if first is not None:
            order = [first] + [i for i in order if i != first]
    return order, commands
