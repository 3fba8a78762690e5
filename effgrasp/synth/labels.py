"""Exact grasp labels of a synthetic scene: the orthographic height map of the table (in the table's frame,
from back-projected pixels), the analytic parallel-jaw check on it, and the projection of accepted grasps back
to image pixels (:func:`ortho_to_image`) and its inverse; see the package doc for the gripper model."""

from __future__ import annotations

import math

import cv2
import numpy as np

from effgrasp.geometry import wrap_angle
from effgrasp.synth.arithmetic import atan2, cos_sin, matmul
from effgrasp.synth.scene_gripper import SceneGripper
from effgrasp.synth.world import Camera, Table

# Randomised close-ups are labelled on a grid of at most this many cells per metre (1.25 mm cells, 8 across a
# finger): the analytic check costs (opening × jaw) in cells², so a 1700 px/m view would cost 4.5x more for
# no better label (the written grasps are projected to image pixels at full precision).
LABEL_MAX_PX_PER_M = 800.0


def label_grid(camera: Camera, table: Table | None = None) -> tuple[np.ndarray, np.ndarray, float, float, float,
                                                                     tuple[int, int]]:
    """The grid of the height map: a virtual orthographic top view of the table.

    Returns:
        ``(origin (3,), axes (3, 3), px_per_m, gcx, gcy, (rows, cols))``: grid cell (column j, row i) is the table point
        ``origin + axes[:, 0] (j - gcx) / px_per_m - axes[:, 1] (i - gcy) / px_per_m`` (world metres), heights
        are measured along ``axes[:, 2]`` (the table normal).  ``origin`` is where the optical axis meets the
        table, ``px_per_m`` the camera's scale there (``fx`` / distance along the axis), ``(gcx, gcy)`` the
        principal point, the grid the image size — except that a tilted or decentred camera whose scale exceeds
        ``LABEL_MAX_PX_PER_M`` gets a coarser grid of that scale (all sizes shrunk by the same factor).  For
        the top-down camera over the flat table: (eye x, eye y, 0), the world axes, ``camera.plane_px_per_m``,
        the principal point and the image size, the grid :func:`orthographic_height_map` always used.
    """
    table = table or Table()
    axes = table.rotation
    forward = camera.rotation[2]
    normal = axes[:, 2]
    eye = np.asarray(camera.eye, dtype=np.float64)
    distance = float(matmul(table.origin - eye, normal)) / float(matmul(forward, normal))
    scale = camera.fx / distance
    shrink = 1.0 if _exact_top_down(camera, table) else min(1.0, LABEL_MAX_PX_PER_M / scale)
    shape = (math.ceil(camera.height * shrink), math.ceil(camera.width * shrink))
    return eye + distance * forward, axes, scale * shrink, camera.cx * shrink, camera.cy * shrink, shape


def grid_to_world(points: np.ndarray, heights: np.ndarray, camera: Camera, table: Table | None) -> np.ndarray:
    """Grid points ``(N, 2)`` (column, row) at ``heights (N,)`` metres above the table → world ``(N, 3)``."""
    origin, axes, scale, gcx, gcy, _ = label_grid(camera, table)
    local = np.stack([(points[:, 0] - gcx) / scale, -(points[:, 1] - gcy) / scale, heights], axis=1)
    return origin + matmul(local, axes.T)


def _exact_top_down(camera: Camera, table: Table | None) -> bool:
    return camera.top_down and (table is None or table.flat)


def orthographic_height_map(depth: np.ndarray, camera: Camera, table: Table | None = None,
                            ignore: np.ndarray | None = None) -> np.ndarray:
    """Heights above the table seen from straight above it, on the image-sized grid of :func:`label_grid`.

    Args:
        depth: ``(H, W)`` float32 z-distance from the camera (metres), perfect (no holes).
        table: the support plane (default: the ground plane z = 0).
        ignore: optional ``(H, W)`` bool of image pixels to read as height 0 (the floor and background boxes
            around a finite table: surfaces below the table read 0 anyway).
    Returns:
        float32 metres on the grid of :func:`label_grid` (``(H, W)``, or smaller for a randomised close-up):
        cell (row i, column j) holds the height above the table of the highest
        surface point that lies over grid cell (j, i) (scale ``label_grid(...)[2]`` px/m; for the top-down
        camera over the ground, ground pixel (j, i) at ``camera.plane_px_per_m``).  Cells that no image pixel
        reaches (hidden behind an object) take the lowest valid neighbour within two cells, else 0.  A tilted
        camera or table is handled exactly: every pixel is back-projected to 3-D and expressed in the table
        frame.
    """
    height, width = depth.shape
    rows, cols = np.mgrid[0:height, 0:width]
    if _exact_top_down(camera, table):
        ez = camera.eye[2]
        factor = depth / ez
        u = np.rint((cols - camera.cx) * factor + camera.cx).astype(np.int64)
        v = np.rint((rows - camera.cy) * factor + camera.cy).astype(np.int64)
        z = np.maximum(ez - depth, 0.0).astype(np.float32)
    else:
        origin, axes, scale, gcx, gcy, (height, width) = label_grid(camera, table)
        # camera frame → table frame in one affine map, float32: p_table = p_cam @ (R @ axes) + (eye - origin) @ axes
        linear = matmul(camera.rotation, axes).astype(np.float32)
        offset = matmul(np.asarray(camera.eye) - origin, axes).astype(np.float32)
        d = depth.astype(np.float32)
        x = (cols.astype(np.float32) - np.float32(camera.cx)) * d / np.float32(camera.fx)
        y = (rows.astype(np.float32) - np.float32(camera.cy)) * d / np.float32(camera.fy)
        local = [x * linear[0, k] + y * linear[1, k] + d * linear[2, k] + offset[k] for k in range(3)]
        u = np.rint(gcx + local[0] * scale).astype(np.int64)
        v = np.rint(gcy - local[1] * scale).astype(np.int64)
        z = np.maximum(local[2], 0.0).astype(np.float32)
    if ignore is not None and ignore.any():
        z = np.where(ignore.reshape(z.shape), np.float32(0.0), z)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    flat = np.full(height * width, -1.0, dtype=np.float32)
    np.maximum.at(flat, (v[inside] * width + u[inside]), z[inside])
    grid = flat.reshape(height, width)
    for _ in range(2):
        holes = grid < 0
        if not holes.any():
            break
        lowest = cv2.erode(np.where(holes, np.float32(np.inf), grid), np.ones((3, 3), np.uint8))
        # (cv2's default border is FLT_MAX: a hole cell at the grid edge without valid neighbours stays a hole)
        grid = np.where(holes & (lowest < np.float32(1e30)), lowest, grid)
    return np.where(grid < 0, np.float32(0.0), grid).astype(np.float32)


def _sample_band(height_map: np.ndarray, centres: np.ndarray, angles: np.ndarray, t: np.ndarray,
                 v: np.ndarray) -> np.ndarray:
    """Heights at ``centre + t·e_u + v·e_v`` (nearest cell, 0 outside the map) → ``(N, len(v), len(t))``."""
    cos, sin = (value.astype(np.float32)[:, None, None] for value in cos_sin(angles))
    tt, vv = t.astype(np.float32)[None, None, :], v.astype(np.float32)[None, :, None]
    x = centres[:, 0, None, None].astype(np.float32) + tt * cos + vv * sin
    y = centres[:, 1, None, None].astype(np.float32) - tt * sin + vv * cos
    col = np.rint(x, out=x).astype(np.int32)
    row = np.rint(y, out=y).astype(np.int32)
    height, width = height_map.shape
    inside = (col.view(np.uint32) < width) & (row.view(np.uint32) < height)
    flat = row * width + col
    values = np.take(height_map.reshape(-1), flat, mode="clip")
    values[~inside] = 0.0
    return values


def _edge_slope(edges: np.ndarray, has: np.ndarray, v: np.ndarray, row: np.ndarray, window: int) -> np.ndarray:
    """Least-squares slope dt/dv of the contact edge ``edges (N, R)`` over rows within ``window`` of
    ``row (N,)`` that have a contact; NaN where fewer than 3 such rows exist."""
    near = has & (np.abs(v[None, :] - v[row][:, None]) <= window)
    count = near.sum(axis=1)
    vv = np.where(near, v[None, :], 0.0)
    ee = np.where(near, edges, 0.0)
    v_mean = vv.sum(axis=1) / np.maximum(count, 1)
    e_mean = ee.sum(axis=1) / np.maximum(count, 1)
    dv = np.where(near, v[None, :] - v_mean[:, None], 0.0)
    de = np.where(near, edges - e_mean[:, None], 0.0)
    slope = (dv * de).sum(axis=1) / np.maximum((dv * dv).sum(axis=1), 1e-9)
    return np.where(count >= 3, slope, np.nan)


def analytic_check(height_map: np.ndarray, centres: np.ndarray, angles: np.ndarray, openings: np.ndarray,
                   jaws: np.ndarray, gripper: SceneGripper, px_per_m: float,
                   parts: bool = False) -> np.ndarray | dict[str, np.ndarray]:
    """Whether each parallel-jaw grasp succeeds by geometry alone, on an orthographic height map.

    Args:
        height_map: ``(H, W)`` metres above the plane (:func:`orthographic_height_map`).
        centres: ``(N, 2)`` grasp centres (x, y) in height-map pixels.
        angles: ``(N,)`` radians, effgrasp convention (opening direction ``(cos a, -sin a)`` in the image).
        openings: ``(N,)`` distance between the fingers, height-map pixels.
        jaws: ``(N,)`` or ``(N, J)`` finger widths in height-map pixels (J widths checked per grasp at the
            cost of one).
        gripper: finger sizes, descent and friction cone; ``px_per_m`` converts its metres to pixels.
    Returns:
        bool, the shape of ``jaws``: the centre is on an object above ``min_height``; with the fingertips at
        ``z_g = max(h(centre) - finger_depth, min_height)``, both finger footprints (``finger_thickness`` ×
        jaw, just outside ``±opening/2``) hold nothing above ``z_g``; nothing between the fingers reaches the
        palm (``z_g + finger_length``); the opening is at most ``max_opening``; something lies between the
        fingers above ``z_g``; and on both sides the object's wall where the finger first touches it (the
        innermost-reaching cells above ``z_g`` in the jaw band; wall direction fitted over the band's rows)
        has its normal within the friction cone (``friction_deg``) of the closing direction.
        With ``parts``, a dict of the five criteria (``on_object, fits, fingers_free, palm_free,
        antipodal``), each of that shape, instead of their conjunction.
    """
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    n = len(centres)
    jaws = np.asarray(jaws, dtype=np.float64)
    single = jaws.ndim == 1
    jaw_half = jaws.reshape(n, -1) / 2.0  # (N, J)
    if n == 0:
        return np.zeros(jaws.shape, dtype=bool)
    angles = np.asarray(angles, dtype=np.float64).reshape(n)
    half = np.asarray(openings, dtype=np.float64).reshape(n) / 2.0
    thick = gripper.finger_thickness * px_per_m
    t_max = math.ceil(float(half.max()) + thick) + 1
    r_max = math.ceil(float(jaw_half.max()))
    t = np.arange(-t_max, t_max + 1, dtype=np.float64)
    v = np.arange(-r_max, r_max + 1, dtype=np.float64)
    band_heights = _sample_band(height_map, centres, angles, t, v)  # (N, R, T)
    centre_height = _sample_band(height_map, centres, angles, np.zeros(1), np.zeros(1))[:, 0, 0]
    grasp_z = np.maximum(centre_height - gripper.finger_depth, gripper.min_height).astype(np.float32)
    occupied = band_heights > grasp_z[:, None, None]
    abs_t = np.abs(t)[None, :]
    finger_zone = (abs_t >= half[:, None] - 1e-6) & (abs_t <= half[:, None] + thick + 1e-6)  # (N, T)
    between = abs_t < half[:, None] - 1e-6
    finger_hit = (occupied & finger_zone[:, None, :]).any(axis=2)  # (N, R)
    palm_z = (grasp_z + gripper.finger_length)[:, None, None]
    palm_hit = ((band_heights >= palm_z) & (between | finger_zone)[:, None, :]).any(axis=2)
    contact = occupied & between[:, None, :]
    has_row = contact.any(axis=2)  # (N, R)
    big = np.float64(1e9)
    left_edges = np.where(contact, t[None, None, :], big).min(axis=2)
    right_edges = np.where(contact, t[None, None, :], -big).max(axis=2)
    cos_cone = math.cos(math.radians(gripper.friction_deg))
    on_object = centre_height > gripper.min_height + 1e-3
    fits = 2.0 * half <= gripper.max_opening * px_per_m + 1e-6

    def within(direction: np.ndarray, normal: np.ndarray) -> np.ndarray:
        norm = np.linalg.norm(direction, axis=1) * np.linalg.norm(normal, axis=1)
        cosine = (direction * normal).sum(axis=1) / np.maximum(norm, 1e-12)
        return np.nan_to_num(cosine, nan=-1.0) >= cos_cone

    results: dict[str, list[np.ndarray]] = {k: [] for k in ("on_object", "fits", "fingers_free", "palm_free",
                                                            "antipodal")}
    for j in range(jaw_half.shape[1]):
        in_band = np.abs(v)[None, :] <= jaw_half[:, j, None] + 1e-6  # (N, R)
        has = has_row & in_band
        fingers_free = ~(finger_hit & in_band).any(axis=1)
        palm_free = ~(palm_hit & in_band).any(axis=1)
        left_row = np.where(has, left_edges, big).argmin(axis=1)
        right_row = np.where(has, right_edges, -big).argmax(axis=1)
        left_slope = _edge_slope(left_edges, has, v, left_row, 2 * r_max + 1)
        right_slope = _edge_slope(right_edges, has, v, right_row, 2 * r_max + 1)
        # Each finger pushes along ±e_u; the object's wall where it touches (left wall t = e(v) → inward
        # normal (1, -s); right wall → (-1, s), in the (t, v) grasp frame, s fitted over the band's rows)
        # must face the push within the friction cone.
        push = np.stack([np.ones(n), np.zeros(n)], axis=1)
        left_ok = within(push, np.stack([np.ones(n), -left_slope], axis=1))
        right_ok = within(-push, np.stack([-np.ones(n), right_slope], axis=1))
        antipodal = left_ok & right_ok & has.any(axis=1)
        for name, value in (("on_object", on_object), ("fits", fits), ("fingers_free", fingers_free),
                            ("palm_free", palm_free), ("antipodal", antipodal)):
            results[name].append(value)
    stacked = {name: np.stack(values, axis=1) for name, values in results.items()}
    if single:
        stacked = {name: value[:, 0] for name, value in stacked.items()}
    if parts:
        return stacked
    return np.logical_and.reduce(list(stacked.values()))


def _centre_run(height_map: np.ndarray, centres: np.ndarray, angles: np.ndarray, gripper: SceneGripper,
                px_per_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Extent of the object along each candidate's opening line at its grasp height.

    Returns:
        ``(left, right)`` ``(N,)`` offsets (pixels along ``e_u``) of the outermost cells of the run of cells
        above ``z_g`` that contains the centre; NaN where the centre itself is not above ``z_g``.
    """
    reach = math.ceil(gripper.max_opening * px_per_m / 2.0) + 2
    t = np.arange(-reach, reach + 1, dtype=np.float64)
    line = _sample_band(height_map, centres, angles, t, np.zeros(1))[:, 0, :]  # (N, T)
    centre_height = line[:, reach]
    grasp_z = np.maximum(centre_height - gripper.finger_depth, gripper.min_height)
    above = line > grasp_z[:, None]
    right_count = np.cumprod(above[:, reach:], axis=1).sum(axis=1)  # includes the centre
    left_count = np.cumprod(above[:, reach::-1], axis=1).sum(axis=1)
    valid = above[:, reach]
    left = np.where(valid, -(left_count - 1), np.nan).astype(np.float64)
    right = np.where(valid, right_count - 1, np.nan).astype(np.float64)
    return left, right


def label_grasps(height_map: np.ndarray, camera: Camera, gripper: SceneGripper, rng: np.random.Generator,
                 n_centres: int = 64, n_angles: int = 12, max_grasps: int = 300,
                 table: Table | None = None) -> np.ndarray:
    """Positive grasps of a scene, in image pixels.

    ``n_centres`` random object cells (height above ``min_height`` + 1 mm) × ``n_angles`` angles in
    [-π/2, π/2) give candidates; each is re-centred on the middle of the object run along its opening line
    (:func:`_centre_run`), given the opening ``run + 2·clearance`` and checked with :func:`analytic_check`
    for every jaw width of the gripper.  Duplicates (same centre cell, angle and jaw) are dropped, at most
    ``max_grasps`` are kept (a random subset).

    Returns:
        ``(M, 5)`` float64 rows ``(cx, cy, angle, length, jaw)``: image pixels (the height-map point lifted
        to its surface height and projected through the camera), effgrasp angle in radians.
    """
    px_per_m = camera.plane_px_per_m if _exact_top_down(camera, table) else label_grid(camera, table)[2]
    cells = np.argwhere(height_map > gripper.min_height + 1e-3)
    if len(cells) == 0:
        return np.zeros((0, 5))
    picks = cells[rng.choice(len(cells), size=min(n_centres, len(cells)), replace=False)]
    grid_angles = -math.pi / 2 + math.pi * np.arange(n_angles) / n_angles
    centres = np.repeat(picks[:, ::-1].astype(np.float64), n_angles, axis=0)
    angles = np.tile(grid_angles, len(picks))
    left, right = _centre_run(height_map, centres, angles, gripper, px_per_m)
    keep = np.isfinite(left)
    centres, angles, left, right = centres[keep], angles[keep], left[keep], right[keep]
    middle = (left + right) / 2.0
    cos, sin = cos_sin(angles)
    centres = centres + middle[:, None] * np.stack([cos, -sin], axis=1)
    openings = (right - left + 1.0) + 2.0 * gripper.clearance * px_per_m
    fits = openings <= gripper.max_opening * px_per_m
    centres, angles, openings = centres[fits], angles[fits], openings[fits]
    jaw_px = np.asarray(gripper.jaw_widths, dtype=np.float64) * px_per_m
    # checked in chunks of similar openings: each chunk samples only as far as its widest opening
    order = np.argsort(openings, kind="stable")
    centres, angles, openings = centres[order], angles[order], openings[order]
    ok = np.zeros((len(centres), len(jaw_px)), dtype=bool)
    for start in range(0, len(centres), 128):
        chunk = slice(start, start + 128)
        ok[chunk] = analytic_check(height_map, centres[chunk], angles[chunk], openings[chunk],
                                   np.tile(jaw_px, (len(centres[chunk]), 1)), gripper, px_per_m)  # (n, J)
    which, jaw_index = np.nonzero(ok)
    grasps = np.column_stack([centres[which], angles[which], openings[which], jaw_px[jaw_index]])
    if len(grasps) == 0:
        return np.zeros((0, 5))
    keys = np.column_stack([np.rint(grasps[:, :2]), np.rint(grasps[:, 2] * 1e4), np.rint(grasps[:, 4] * 10)])
    _, first = np.unique(keys, axis=0, return_index=True)
    grasps = grasps[np.sort(first)]
    if len(grasps) > max_grasps:
        grasps = grasps[np.sort(rng.choice(len(grasps), size=max_grasps, replace=False))]
    return ortho_to_image(grasps, height_map, camera, table)


def _grasp_points(grasps: np.ndarray) -> list[np.ndarray]:
    """The centre, the two opening ends and the two jaw ends of ``(M, 5)`` grasps: five ``(M, 2)`` arrays in
    the grasps' own pixels (image-like axes: the angle counter-clockwise as seen, y down)."""
    angle, half_length, half_jaw = grasps[:, 2], grasps[:, 3] / 2, grasps[:, 4] / 2
    cos, sin = cos_sin(angle)
    along = np.stack([cos, -sin], axis=1)
    across = np.stack([sin, cos], axis=1)
    centre = grasps[:, :2]
    return [centre, centre - along * half_length[:, None], centre + along * half_length[:, None],
            centre - across * half_jaw[:, None], centre + across * half_jaw[:, None]]


def _grasps_from_points(grasps: np.ndarray, points: list[np.ndarray]) -> np.ndarray:
    """``grasps`` (M, 5) rebuilt from the five `_grasp_points` after they were moved to other pixels."""
    centre, p0, p1, q0, q1 = points
    out = grasps.copy()
    out[:, :2] = centre
    out[:, 2] = wrap_angle(atan2(-(p1[:, 1] - p0[:, 1]), p1[:, 0] - p0[:, 0]))
    out[:, 3] = np.linalg.norm(p1 - p0, axis=1)
    out[:, 4] = np.linalg.norm(q1 - q0, axis=1)
    return out


def ortho_to_image(grasps: np.ndarray, height_map: np.ndarray, camera: Camera,
                   table: Table | None = None) -> np.ndarray:
    """Map grasps ``(M, 5)`` from height-map pixels to image pixels.

    Top-down camera over the ground: the centre is lifted to the surface height under it and projected;
    length and jaw scale by ``eye_z / (eye_z - h)``; the angle is kept (the camera scales the image about the
    principal point).  Otherwise (tilt, principal point offset, tilted or raised table): the centre and the
    two ends of the opening and of the jaw, all at the centre's surface height, are projected through the
    camera; the image angle and opening are those of the projected opening segment (exact), the jaw the
    length of the projected jaw segment.  Under tilt the projected rectangle is slightly trapezoidal: its two
    jaw-side edges differ from the written jaw by a factor within ``1 ± L sin(θ) / 2D`` (opening L, camera
    distance D, total tilt θ ≤ 5° + 2° by default): under 1 % for L/D ≤ 0.15 (most views), at most 4 % for
    the closest close-up (8.5 cm seen from 13 cm), which the written rectangle ignores.
    """
    col = np.clip(np.rint(grasps[:, 0]).astype(int), 0, height_map.shape[1] - 1)
    row = np.clip(np.rint(grasps[:, 1]).astype(int), 0, height_map.shape[0] - 1)
    if not _exact_top_down(camera, table):
        heights = height_map[row, col].astype(np.float64)
        moved = [camera.project(grid_to_world(p, heights, camera, table))[:, :2] for p in _grasp_points(grasps)]
        return _grasps_from_points(grasps, moved)
    ez = camera.eye[2]
    zoom = ez / (ez - height_map[row, col].astype(np.float64))
    out = grasps.copy()
    out[:, 0] = camera.cx + (grasps[:, 0] - camera.cx) * zoom
    out[:, 1] = camera.cy + (grasps[:, 1] - camera.cy) * zoom
    out[:, 3] = grasps[:, 3] * zoom
    out[:, 4] = grasps[:, 4] * zoom
    return out


def image_to_ortho(grasps: np.ndarray, depth: np.ndarray, camera: Camera, table: Table | None = None) -> np.ndarray:
    """Inverse of :func:`ortho_to_image` using the depth image at each grasp centre: ``(M, 5)`` image-pixel
    grasps → height-map pixels (tilted case: the centre and the segment ends are back-projected at the
    centre's depth, so the inverse is exact only to first order in the tilt)."""
    grasps = np.asarray(grasps, dtype=np.float64).reshape(-1, 5)
    col = np.clip(np.rint(grasps[:, 0]).astype(int), 0, depth.shape[1] - 1)
    row = np.clip(np.rint(grasps[:, 1]).astype(int), 0, depth.shape[0] - 1)
    if not _exact_top_down(camera, table):
        origin, axes, scale, gcx, gcy, _ = label_grid(camera, table)
        d = depth[row, col].astype(np.float64)
        grid = []
        for point in _grasp_points(grasps):
            local = matmul(camera.back_project(point[:, 0], point[:, 1], d) - origin, axes)
            grid.append(np.stack([gcx + local[:, 0] * scale, gcy - local[:, 1] * scale], axis=1))
        return _grasps_from_points(grasps, grid)
    shrink = depth[row, col].astype(np.float64) / camera.eye[2]
    out = grasps.copy()
    out[:, 0] = camera.cx + (grasps[:, 0] - camera.cx) * shrink
    out[:, 1] = camera.cy + (grasps[:, 1] - camera.cy) * shrink
    out[:, 3] = grasps[:, 3] * shrink
    out[:, 4] = grasps[:, 4] * shrink
    return out


def check_image_grasps(depth: np.ndarray, grasps: np.ndarray, camera: Camera, gripper: SceneGripper,
                       table: Table | None = None) -> np.ndarray:
    """:func:`analytic_check` of image-pixel grasps ``(M, 5)`` (cx, cy, angle, length, jaw) of a scene with
    perfect depth ``depth (H, W)`` metres; returns ``(M,)`` bool."""
    grasps = np.asarray(grasps, dtype=np.float64).reshape(-1, 5)
    ortho = image_to_ortho(grasps, depth, camera, table)
    height_map = orthographic_height_map(depth, camera, table)
    px_per_m = camera.plane_px_per_m if _exact_top_down(camera, table) else label_grid(camera, table)[2]
    return analytic_check(height_map, ortho[:, :2], ortho[:, 2], ortho[:, 3], ortho[:, 4], gripper, px_per_m)
