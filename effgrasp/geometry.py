"""Grasp rectangle geometry: grasp <-> polygon conversion, exact convex-polygon IoU, angle arithmetic, `Grasp`.

Conventions (see ``docs/design.md``, "Grasps in pixels"):

- A grasp is ``(cx, cy, angle, length, jaw)`` in pixels; ``x`` is the image column, ``y`` the image row
  (pointing down). ``angle`` is in radians in [-pi/2, pi/2), measured from the image x-axis toward image
  *up* (counter-clockwise as a person sees the image), defined modulo pi.
- Opening direction ``e_u = (cos a, -sin a)``, jaw direction ``e_v = (sin a, cos a)`` (image coordinates).
- Corners in order ``p0 = c - L/2 e_u - J/2 e_v``, ``p1 = c + L/2 e_u - J/2 e_v``,
  ``p2 = c + L/2 e_u + J/2 e_v``, ``p3 = c - L/2 e_u + J/2 e_v``: p0->p1 runs along the opening
  (Cornell's edge convention), p1->p2 along the jaw.
- Polygons are float tensors ``(..., K, 2)`` with ``[..., 0] = x`` and ``[..., 1] = y``.

Everything is pure torch and batched; the IoU works in float64. `Grasp` is one grasp as the detector
reports it (pixel fields, and metric ones from `effgrasp.camera.metric_grasp`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

_AREA_EPS = 1e-10  # px^2; polygons with |area| below this count as degenerate (IoU 0).


def _as_float_tensor(x: torch.Tensor) -> torch.Tensor:
    """Return ``x`` as a floating torch tensor (numpy arrays and lists are accepted)."""
    t = torch.as_tensor(x)
    if not torch.is_floating_point(t):
        t = t.to(torch.float64)
    return t


def _wrap_with(angle, remainder, where):  # noqa: ANN001, ANN202 - torch or numpy operands alike
    """`wrap_angle` with the array library's ``remainder`` and ``where`` (torch's or numpy's)."""
    wrapped = remainder(angle + math.pi / 2, math.pi) - math.pi / 2
    # the remainder rounds up to exactly pi for inputs a few ulp below -pi/2 (and then gives +pi/2):
    # the guard keeps the interval half-open, so +pi/2 itself also maps to -pi/2.
    return where(wrapped >= math.pi / 2, wrapped - math.pi, wrapped)


def wrap_angle(angle: torch.Tensor | np.ndarray | float) -> torch.Tensor | np.ndarray | float:
    """Wrap grasp angles (radians) into [-pi/2, pi/2) modulo pi: the one angle wrap of the package.

    Args:
        angle: a torch tensor, a numpy array (any shape) or a Python / numpy scalar, radians.
    Returns:
        the same kind as the input: a tensor of the same shape and floating dtype (integers become
        float64), a numpy array likewise, or a Python float for a scalar. Exactly ``+pi/2`` maps to
        ``-pi/2``, and so does everything that rounds to it.
    """
    if isinstance(angle, torch.Tensor):
        return _wrap_with(_as_float_tensor(angle), torch.remainder, torch.where)
    array = np.asarray(angle)
    if not np.issubdtype(array.dtype, np.floating):
        array = array.astype(np.float64)
    wrapped = _wrap_with(array, np.remainder, np.where)
    return float(wrapped) if np.ndim(angle) == 0 and not isinstance(angle, np.ndarray) else wrapped


def angle_difference(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Unsigned difference of two grasp angles modulo pi, in [0, pi/2] (radians, broadcast)."""
    d = torch.remainder(_as_float_tensor(a) - _as_float_tensor(b), math.pi)
    return torch.minimum(d, math.pi - d).clamp_min(0.0)


def grasps_to_polygons(grasps: torch.Tensor) -> torch.Tensor:
    """Corners of grasp rectangles.

    Args:
        grasps: ``(..., 5)`` rows ``(cx, cy, angle, length, jaw)``; pixels and radians. Extra trailing
            columns are not allowed (slice ``[..., :5]`` first).

    Returns:
        ``(..., 4, 2)`` corners ``p0, p1, p2, p3`` (x, y), same dtype as ``grasps``.
    """
    g = _as_float_tensor(grasps)
    if g.shape[-1] != 5:
        raise ValueError(
            f"grasps must have 5 columns (cx, cy, angle, length, jaw), got shape {tuple(g.shape)}"
        )
    cx, cy, a, length, jaw = g.to(torch.float64).unbind(-1)
    cos, sin = torch.cos(a), torch.sin(a)
    eu = torch.stack([cos, -sin], dim=-1)  # (..., 2) opening direction
    ev = torch.stack([sin, cos], dim=-1)  # (..., 2) jaw direction
    c = torch.stack([cx, cy], dim=-1)
    hu = (length / 2)[..., None] * eu
    hv = (jaw / 2)[..., None] * ev
    corners = torch.stack([c - hu - hv, c + hu - hv, c + hu + hv, c - hu + hv], dim=-2)
    return corners.to(g.dtype)


def polygons_to_grasps(polygons: torch.Tensor) -> torch.Tensor:
    """Grasps from 4-corner polygons under Cornell's edge convention (p0->p1 along the opening).

    Args:
        polygons: ``(..., 4, 2)`` corners (x, y) in pixels, in either winding order.

    Returns:
        ``(..., 5)`` rows ``(cx, cy, angle, length, jaw)``: centre = mean of the corners, angle = direction
        of p0->p1 (toward image up is positive) wrapped to [-pi/2, pi/2), length = mean of |p0p1| and
        |p3p2|, jaw = mean of |p1p2| and |p0p3|. Same dtype as ``polygons``.
    """
    p = _as_float_tensor(polygons)
    if p.shape[-2:] != (4, 2):
        raise ValueError(f"polygons must have shape (..., 4, 2), got {tuple(p.shape)}")
    q = p.to(torch.float64)
    p0, p1, p2, p3 = q.unbind(-2)
    centre = q.mean(dim=-2)
    d01 = p1 - p0
    angle = wrap_angle(torch.atan2(-d01[..., 1], d01[..., 0]))
    length = 0.5 * (torch.linalg.vector_norm(d01, dim=-1) + torch.linalg.vector_norm(p2 - p3, dim=-1))
    jaw = 0.5 * (torch.linalg.vector_norm(p2 - p1, dim=-1) + torch.linalg.vector_norm(p3 - p0, dim=-1))
    out = torch.stack([centre[..., 0], centre[..., 1], angle, length, jaw], dim=-1)
    return out.to(p.dtype)


def _signed_area(vertices: torch.Tensor, count: torch.Tensor | None = None) -> torch.Tensor:
    """Shoelace signed area of polygons ``(B, P, 2)``; only the first ``count[b]`` vertices are used.

    Positive for counter-clockwise order in a y-up frame (clockwise as seen on an image).
    """
    b, p = vertices.shape[:2]
    idx = torch.arange(p, device=vertices.device).expand(b, p)
    if count is None:
        nxt = (idx + 1) % p
        valid = torch.ones(b, p, dtype=torch.bool, device=vertices.device)
    else:
        n = count[:, None]
        nxt = torch.where(idx + 1 < n, idx + 1, torch.zeros_like(idx))
        valid = idx < n
    v_next = torch.gather(vertices, 1, nxt[..., None].expand(b, p, 2))
    cross = vertices[..., 0] * v_next[..., 1] - vertices[..., 1] * v_next[..., 0]
    return 0.5 * torch.where(valid, cross, torch.zeros_like(cross)).sum(dim=1)


def _clip_convex(subject: torch.Tensor, clip: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Batched Sutherland-Hodgman clipping of ``subject`` by the convex polygon ``clip``.

    Args:
        subject: ``(B, K, 2)`` float64 polygons.
        clip: ``(B, M, 2)`` float64 convex polygons with positive signed area (see ``_signed_area``).

    Returns:
        ``(vertices (B, K+M, 2), count (B,))``: the clipped polygons, vertices beyond ``count`` unused.
    """
    b, k, _ = subject.shape
    m = clip.shape[1]
    p = k + m  # a convex polygon gains at most one vertex per half-plane clip
    dev = subject.device
    verts = torch.zeros(b, p, 2, dtype=subject.dtype, device=dev)
    verts[:, :k] = subject
    count = torch.full((b,), k, dtype=torch.long, device=dev)
    idx = torch.arange(p, device=dev).expand(b, p)
    for e in range(m):
        e0 = clip[:, e]  # (B, 2)
        e1 = clip[:, (e + 1) % m]
        edge = e1 - e0
        n = count[:, None]
        valid = idx < n
        nxt = torch.where(idx + 1 < n, idx + 1, torch.zeros_like(idx))
        v_next = torch.gather(verts, 1, nxt[..., None].expand(b, p, 2))
        rel = verts - e0[:, None]
        rel_next = v_next - e0[:, None]
        # cross(edge, v - e0) >= 0: v is on the inner (left, for positive area) side of the edge line.
        d = edge[:, None, 0] * rel[..., 1] - edge[:, None, 1] * rel[..., 0]
        d_next = edge[:, None, 0] * rel_next[..., 1] - edge[:, None, 1] * rel_next[..., 0]
        inside = d >= 0
        inside_next = d_next >= 0
        crossing = (inside != inside_next) & valid
        denom = torch.where(crossing, d - d_next, torch.ones_like(d))
        t = torch.where(crossing, d / denom, torch.zeros_like(d))
        inter = verts + t[..., None] * (v_next - verts)
        # Each input vertex i emits [v_i if inside] then [intersection of edge i->i+1 if crossing].
        out = torch.stack([verts, inter], dim=2).reshape(b, 2 * p, 2)
        keep = torch.stack([inside & valid, crossing], dim=2).reshape(b, 2 * p)
        dest = torch.cumsum(keep.long(), dim=1) - 1
        dest = torch.where(keep & (dest < p), dest, torch.full_like(dest, p))  # p = dump slot
        new_verts = torch.zeros(b, p + 1, 2, dtype=verts.dtype, device=dev)
        new_verts.scatter_(1, dest[..., None].expand(b, 2 * p, 2), out)
        verts = new_verts[:, :p]
        count = keep.sum(dim=1).clamp_max(p)
    return verts, count


def _orient_positive(poly: torch.Tensor, area: torch.Tensor) -> torch.Tensor:
    """Reverse the vertex order of polygons ``(B, K, 2)`` whose signed ``area`` (B,) is negative."""
    return torch.where((area < 0)[:, None, None], poly.flip(1), poly)


def polygon_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Exact intersection-over-union of convex polygons, broadcast over the leading dimensions.

    Args:
        a: ``(..., K, 2)`` convex polygons (x, y) in pixels, any winding order, may extend past the image
            border (negative coordinates are fine).
        b: ``(..., M, 2)`` convex polygons; leading dimensions broadcast with ``a``'s.

    Returns:
        ``(...)`` IoU in [0, 1], computed in float64 by Sutherland-Hodgman clipping of ``a`` against each
        edge of ``b`` plus shoelace areas; returned as float64 if either input is float64, else in the
        input's floating dtype. Zero-area, degenerate or non-finite polygons give 0, never NaN.
    """
    ta, tb = _as_float_tensor(a), _as_float_tensor(b)
    out_dtype = torch.promote_types(ta.dtype, tb.dtype)
    batch = torch.broadcast_shapes(ta.shape[:-2], tb.shape[:-2])
    k, m = ta.shape[-2], tb.shape[-2]
    pa = ta.to(torch.float64).expand(*batch, k, 2).reshape(-1, k, 2)
    pb = tb.to(torch.float64).expand(*batch, m, 2).reshape(-1, m, 2)
    if pa.shape[0] == 0:
        return torch.zeros(batch, dtype=out_dtype, device=ta.device)
    finite = torch.isfinite(pa).all(dim=(1, 2)) & torch.isfinite(pb).all(dim=(1, 2))
    pa = torch.where(finite[:, None, None], pa, torch.zeros_like(pa))
    pb = torch.where(finite[:, None, None], pb, torch.zeros_like(pb))
    area_a = _signed_area(pa)
    area_b = _signed_area(pb)
    pb = _orient_positive(pb, area_b)
    area_a, area_b = area_a.abs(), area_b.abs()
    clipped, count = _clip_convex(pa, pb)
    inter = _signed_area(clipped, count).abs()
    inter = torch.minimum(inter, torch.minimum(area_a, area_b))
    union = area_a + area_b - inter
    ok = finite & (area_a > _AREA_EPS) & (area_b > _AREA_EPS) & (union > _AREA_EPS)
    iou = torch.where(ok, inter / torch.where(ok, union, torch.ones_like(union)), torch.zeros_like(union))
    return iou.clamp(0.0, 1.0).reshape(batch).to(out_dtype)


def pairwise_polygon_iou(a: torch.Tensor, b: torch.Tensor, chunk_pairs: int = 1 << 18) -> torch.Tensor:
    """IoU of every polygon in ``a`` with every polygon in ``b``.

    Args:
        a: ``(N, K, 2)`` convex polygons.
        b: ``(M, K', 2)`` convex polygons.
        chunk_pairs: at most this many pairs are clipped at once (bounds memory).

    Returns:
        ``(N, M)`` IoU matrix (dtype as in ``polygon_iou``).
    """
    ta, tb = _as_float_tensor(a), _as_float_tensor(b)
    n, m = ta.shape[0], tb.shape[0]
    if n == 0 or m == 0:
        return torch.zeros(n, m, dtype=torch.promote_types(ta.dtype, tb.dtype), device=ta.device)
    rows = max(1, chunk_pairs // m)
    parts = [polygon_iou(ta[i : i + rows, None], tb[None]) for i in range(0, n, rows)]
    return torch.cat(parts, dim=0)


@dataclass(frozen=True)
class Grasp:
    """One grasp; pixel fields always, metric fields when depth and intrinsics were given (else None).

    Attributes:
        cx, cy: centre in pixels of the input image.
        angle: radians in [-π/2, π/2), from the image x-axis toward image up (counter-clockwise as seen).
        length_px: the opening (distance between the fingers), pixels.
        jaw_px: the finger width, pixels.
        score: the network's (smoothed) quality q at the centre.
        position_m: ``(x, y, z)`` of the centre in the camera frame (OpenCV: x right, y down, z forward), m.
        yaw: rotation about the camera's +z of the opening direction from the camera x-axis, radians in
            [-π/2, π/2); ``yaw = -angle`` (mod π).
        opening_m, jaw_m: ``length_px`` / ``jaw_px`` back-projected at the centre's depth, metres (the
            rectangle's; the gripper opens wider before it closes: ``command``).
        approach: unit vector (camera frame) along which the gripper moves in: ``(0, 0, 1)``.
        command: what the gripper is told (`effgrasp.gripper.GripperCommand`: the fingers' midpoint, the
            pre-grasp opening, the fingertips' depth), planned from the depth map when intrinsics were given.
        tip_position_m: the fingertips' midpoint target in the camera frame, metres: the command's midpoint
            back-projected at its fingertip depth.
    """

    cx: float
    cy: float
    angle: float
    length_px: float
    jaw_px: float
    score: float
    position_m: tuple[float, float, float] | None = None
    yaw: float | None = None
    opening_m: float | None = None
    jaw_m: float | None = None
    approach: tuple[float, float, float] | None = None
    command: Any = None
    tip_position_m: tuple[float, float, float] | None = None

    def to_record(self) -> dict[str, Any]:
        """The JSON record `effgrasp-predict` writes: ``cx, cy, angle_deg, length_px, jaw_px, score`` and,
        when known, ``position_m, yaw_deg, opening_m, jaw_m, approach`` and ``command`` (its record, with
        ``tip_position_m``)."""
        record: dict[str, Any] = {"cx": self.cx, "cy": self.cy, "angle_deg": math.degrees(self.angle),
                                  "length_px": self.length_px, "jaw_px": self.jaw_px, "score": self.score}
        if self.position_m is not None:
            record.update(position_m=list(self.position_m), yaw_deg=math.degrees(self.yaw),
                          opening_m=self.opening_m, jaw_m=self.jaw_m, approach=list(self.approach))
        if self.command is not None:
            record["command"] = {**self.command.to_record(), "tip_position_m": list(self.tip_position_m)}
        return record
