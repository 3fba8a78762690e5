"""Grasp representations: polygons -> target maps (encoders) and maps -> grasps (decoder).

Pixel convention: pixel (row ``r``, column ``c``) has its centre at image coordinates ``(x=c, y=r)``;
a grasp centred at integer ``(cx, cy)`` therefore sits exactly on the centre of pixel ``(cy, cx)``.

Maps (all ``(H, W)`` float32 from the encoders, ``(B, 1, H, W)`` into the decoder):

- ``q``: grasp quality in [0, 1];
- ``cos``, ``sin``: cos 2θ and sin 2θ of the grasp angle θ (so that θ and θ + π map alike);
- ``width``: ``length / max_width_px`` clipped to [0, 1].

Pixels outside every grasp are 0 in all four maps. Where grasps overlap, q takes the maximum and the
angle and width maps take the values of the grasp that owns that maximum (on ties, the grasp that comes
last in the input wins, as in GG-CNN). q is rounded to a multiple of 2^-24 (float32 resolution at 1).
"""

from __future__ import annotations

import functools
import math
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F

from effgrasp.geometry import polygons_to_grasps, wrap_angle

MAP_KEYS = ("q", "cos", "sin", "width")
_INSIDE_TOL_PX = 1e-4  # pixels on the rectangle border (within rounding) count as inside
_Q_SCALE = float(2**24)  # q is stored on a 2^-24 grid (float32 resolution near 1)


def _empty_maps(shape: tuple[int, int]) -> dict[str, torch.Tensor]:
    h, w = shape
    return {key: torch.zeros(h, w, dtype=torch.float32) for key in MAP_KEYS}


def _rasterise(
    polygons: torch.Tensor | np.ndarray,
    shape: tuple[int, int],
    kind: Literal["gaussian", "rectangle"],
    T: float = 16.0,
    sigma: Literal["pixels", "relative"] = "pixels",
    max_width_px: float = 150.0,
) -> dict[str, torch.Tensor]:
    """Shared encoder, vectorised over all grasps and with no per-pixel inside test.

    For every (grasp, image row) of the grasp's bounding box the span of pixel centres inside the
    support rectangle (``|u| <= half_u``, ``|v| <= jaw / 2``) is solved in closed form; the spans are then
    expanded to pixels (a ragged ``np.repeat``), so the work is proportional to the pixels the grasps
    cover. Along a span the Gaussian exponent is a quadratic in the column offset ``t`` from the span's
    reference column ``round(cx)``, with coefficients computed in float64 per span (exactly 0 at the
    centre pixel when the centre is on a pixel centre). The set-up runs in numpy (small arrays, low
    per-call cost); one int64 ``scatter_reduce`` (amax) in torch resolves maxima and owners together.
    The maps are CPU tensors (datasets build them in their workers).
    """
    h, w = int(shape[0]), int(shape[1])
    maps = _empty_maps((h, w))
    p = torch.as_tensor(np.asarray(polygons) if not torch.is_tensor(polygons) else polygons)
    p = p.detach().cpu().to(torch.float64).reshape(-1, 4, 2)
    if p.shape[0] == 0 or h == 0 or w == 0:
        return maps
    if kind == "gaussian" and sigma not in ("pixels", "relative"):
        raise ValueError(f"sigma must be 'pixels' or 'relative', got {sigma!r}")
    # The per-span set-up works on small arrays, where numpy's per-call cost is far below torch's.
    g = polygons_to_grasps(p).numpy()
    g = g[np.isfinite(g).all(axis=1) & (g[:, 3] > 0) & (g[:, 4] > 0)]
    if g.shape[0] == 0:
        return maps
    n = g.shape[0]
    cx, cy, ang, length, jaw = g.T
    half_u = (length / 2 if kind == "gaussian" else length / 6) + _INSIDE_TOL_PX  # rectangle: central third
    half_v = jaw / 2 + _INSIDE_TOL_PX
    ca, sa = np.cos(ang), np.sin(ang)
    ext_y = half_u * np.abs(sa) + half_v * np.abs(ca)  # vertical half-extent of the rotated rectangle
    y0 = np.clip(np.ceil(cy - ext_y), 0, h).astype(np.int64)
    y1 = np.clip(np.floor(cy + ext_y), -1, h - 1).astype(np.int64)
    rows_per = int(max((y1 - y0 + 1).max(), 0))
    if rows_per == 0:
        return maps
    ys = y0[:, None] + np.arange(rows_per)  # (N, R)
    dy = ys - cy[:, None]
    c, s = ca[:, None], sa[:, None]
    hu, hv = half_u[:, None], half_v[:, None]
    tiny = 1e-12
    # |dx cos - dy sin| <= hu  and  |dx sin + dy cos| <= hv, solved for dx on each row.
    use_c, use_s = np.abs(c) > tiny, np.abs(s) > tiny
    safe_c, safe_s = np.where(use_c, c, 1.0), np.where(use_s, s, 1.0)
    bu1, bu2 = (dy * s - hu) / safe_c, (dy * s + hu) / safe_c
    bv1, bv2 = (-dy * c - hv) / safe_s, (-dy * c + hv) / safe_s
    ok_u = np.abs(dy * s) <= hu  # used only when cos ~ 0
    ok_v = np.abs(dy * c) <= hv  # used only when sin ~ 0
    lo_u = np.where(use_c, np.minimum(bu1, bu2), np.where(ok_u, -np.inf, np.inf))
    hi_u = np.where(use_c, np.maximum(bu1, bu2), np.where(ok_u, np.inf, -np.inf))
    lo_v = np.where(use_s, np.minimum(bv1, bv2), np.where(ok_v, -np.inf, np.inf))
    hi_v = np.where(use_s, np.maximum(bv1, bv2), np.where(ok_v, np.inf, -np.inf))
    x_lo = np.maximum(np.ceil(np.clip(cx[:, None] + np.maximum(lo_u, lo_v), -1, w)), 0).astype(np.int64)
    x_hi = np.minimum(np.floor(np.clip(cx[:, None] + np.minimum(hi_u, hi_v), -1, w)), w - 1).astype(np.int64)
    counts = np.where(ys <= y1[:, None], np.maximum(x_hi - x_lo + 1, 0), 0).reshape(-1)  # (N R,)
    total = int(counts.sum())
    if total == 0:
        return maps
    seg = np.repeat(np.arange(counts.size), counts)  # (P,) span of each pixel
    x_ref = np.broadcast_to(np.rint(cx).astype(np.int64)[:, None], (n, rows_per))
    # t: column offset of each pixel from its span's reference column round(cx) (small exact integers)
    first = np.cumsum(counts) - counts - (x_lo - x_ref).reshape(-1)
    t = np.arange(total) - first[seg]
    flat = (ys * w + x_ref).reshape(-1)[seg] + t
    if kind == "gaussian":
        if sigma == "pixels":
            sx = np.full_like(length, float(T))
            sy = sx
        else:
            sx, sy = length / T, jaw / T
        ix, iy = (0.5 / sx**2)[:, None], (0.5 / sy**2)[:, None]
        dxr = x_ref - cx[:, None]
        u0 = dxr * c - dy * s  # (u, v) at the reference column; e_u = (cos, -sin), e_v = (sin, cos)
        v0 = dxr * s + dy * c
        # exponent u^2 ix + v^2 iy along a span = qa t^2 + qb t + qc, one coefficient row per span
        coef = np.stack(
            [
                np.broadcast_to(ix * c**2 + iy * s**2, (n, rows_per)),
                2 * (ix * u0 * c + iy * v0 * s),
                ix * u0**2 + iy * v0**2,
            ],
            axis=-1,
        ).reshape(-1, 3)
        qa, qb, qc = (np.ascontiguousarray(col, dtype=np.float32)[seg] for col in coef.T)
        tf = t.astype(np.float32)
        qv = np.minimum(np.exp(-((qa * tf + qb) * tf + qc)), np.float32(1.0))
    else:
        qv = np.ones(total, dtype=np.float32)
    # One scatter does both the maximum and the ownership: key = (q quantised to 2^-24) << 32 | grasp.
    # The largest key holds the largest q and, on ties (within 2^-24), the grasp that comes last.
    grasp_of_span = np.repeat(np.arange(n, dtype=np.int64), rows_per)
    key = (np.rint(qv * np.float32(_Q_SCALE)).astype(np.int64) << 32) + grasp_of_span[seg]
    best = torch.full((h * w,), -1, dtype=torch.long)
    best.scatter_reduce_(0, torch.from_numpy(flat), torch.from_numpy(key), reduce="amax")
    best = best.numpy()
    written = best >= 0
    who = np.where(written, best & 0xFFFFFFFF, 0)
    values = {
        "q": (best >> 32).astype(np.float32) / np.float32(_Q_SCALE),
        "cos": np.cos(2 * ang).astype(np.float32)[who],
        "sin": np.sin(2 * ang).astype(np.float32)[who],
        "width": np.clip(length / max_width_px, 0.0, 1.0).astype(np.float32)[who],
    }
    return {
        key: torch.from_numpy(np.where(written, val, np.float32(0.0)).reshape(h, w))
        for key, val in values.items()
    }


def encode_gaussian(
    polygons: torch.Tensor | np.ndarray,
    shape: tuple[int, int],
    T: float = 16.0,
    sigma: Literal["pixels", "relative"] = "pixels",
    max_width_px: float = 150.0,
) -> dict[str, torch.Tensor]:
    """Gaussian-based grasp representation (GGR) target maps.

    Each grasp (from ``polygons_to_grasps``, so Cornell quads become their fitted rectangles) writes
    ``q = exp(-u^2 / (2 sx^2) - v^2 / (2 sy^2))`` on the pixels inside its rectangle (``|u| <= L/2``,
    ``|v| <= J/2``), where ``(u, v)`` are the pixel-centre offsets from the grasp centre along the
    opening ``e_u`` and the jaw ``e_v``. The paper writes ``sx = T_x, sy = T_y`` without units, so:

    - ``sigma="pixels"``: ``sx = sy = T`` pixels;
    - ``sigma="relative"``: ``sx = length / T``, ``sy = jaw / T``.

    q peaks at exactly 1 on the centre pixel when the centre lies on a pixel centre. Overlaps combine by
    maximum; cos 2θ, sin 2θ and width come from the grasp owning that maximum.

    Args:
        polygons: ``(N, 4, 2)`` corners (x, y) in pixels of the output map (numpy or torch; N may be 0;
            polygons with a NaN vertex or zero size are ignored).
        shape: ``(H, W)`` of the maps.
        T: Gaussian scale (see above).
        sigma: ``"pixels"`` or ``"relative"``.
        max_width_px: the width map holds ``length / max_width_px`` clipped to [0, 1].

    Returns:
        ``dict(q, cos, sin, width)`` of ``(H, W)`` float32 tensors.
    """
    return _rasterise(polygons, shape, "gaussian", T=T, sigma=sigma, max_width_px=max_width_px)


def encode_rectangle(
    polygons: torch.Tensor | np.ndarray, shape: tuple[int, int], max_width_px: float = 150.0
) -> dict[str, torch.Tensor]:
    """GG-CNN rectangle representation (the GGR-off ablation).

    q = 1 on the central third of each rectangle along the opening (``|u| <= L/6``) over the full jaw
    extent (``|v| <= J/2``), 0 elsewhere. Where rectangles overlap, the grasp that comes last in
    ``polygons`` owns the pixel (as GG-CNN, which draws them in order). Arguments and return value as in
    ``encode_gaussian``.
    """
    return _rasterise(polygons, shape, "rectangle", max_width_px=max_width_px)


class GaussianEncoder:
    """Callable ``(polygons (N,4,2), shape (H,W)) -> dict(q, cos, sin, width)`` for datasets; see
    ``encode_gaussian`` for the meaning of the arguments."""

    def __init__(
        self, T: float = 16.0, sigma: Literal["pixels", "relative"] = "pixels", max_width_px: float = 150.0
    ) -> None:
        if sigma not in ("pixels", "relative"):
            raise ValueError(f"sigma must be 'pixels' or 'relative', got {sigma!r}")
        self.T = float(T)
        self.sigma = sigma
        self.max_width_px = float(max_width_px)

    def __call__(
        self, polygons: torch.Tensor | np.ndarray, shape: tuple[int, int]
    ) -> dict[str, torch.Tensor]:
        return encode_gaussian(polygons, shape, T=self.T, sigma=self.sigma, max_width_px=self.max_width_px)

    def __repr__(self) -> str:
        return f"GaussianEncoder(T={self.T}, sigma={self.sigma!r}, max_width_px={self.max_width_px})"


class RectangleEncoder:
    """Callable ``(polygons (N,4,2), shape (H,W)) -> dict(q, cos, sin, width)`` with the GG-CNN
    central-third rectangle representation; see ``encode_rectangle``."""

    def __init__(self, max_width_px: float = 150.0) -> None:
        self.max_width_px = float(max_width_px)

    def __call__(
        self, polygons: torch.Tensor | np.ndarray, shape: tuple[int, int]
    ) -> dict[str, torch.Tensor]:
        return encode_rectangle(polygons, shape, max_width_px=self.max_width_px)

    def __repr__(self) -> str:
        return f"RectangleEncoder(max_width_px={self.max_width_px})"


@functools.lru_cache(maxsize=32)
def _blur_matrix(n: int, sigma: float) -> torch.Tensor:
    """``(n, n)`` matrix ``M`` with ``M @ x`` = 1-D Gaussian blur of ``x`` (length n) with reflect padding.

    The kernel is truncated at 4 sigma (scipy / skimage default) and normalised; reflect padding
    mirrors without repeating the edge sample (numpy / torch ``"reflect"``).
    """
    radius = min(int(4.0 * sigma + 0.5), n - 1)
    t = torch.arange(-radius, radius + 1, dtype=torch.float64)
    kernel = torch.exp(-(t**2) / (2 * sigma**2))
    kernel = kernel / kernel.sum()
    rows = torch.arange(n)[:, None].expand(n, t.numel())
    cols = rows + t.long()[None, :]
    cols = cols.abs()  # reflect at 0
    cols = torch.where(cols > n - 1, 2 * (n - 1) - cols, cols)  # reflect at n - 1
    mat = torch.zeros(n, n, dtype=torch.float64)
    mat.index_put_((rows.reshape(-1), cols.reshape(-1)), kernel.expand(n, -1).reshape(-1), accumulate=True)
    return mat.to(torch.float32)


def _separable(x: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """``rows @ x @ cols^T`` for ``x (B, H, W)``, ``rows (H, H)``, ``cols (W, W)``, as two plain GEMMs.

    Returns a ``(B, H, W)`` tensor (a transposed view; use ``reshape``, not ``view``).
    """
    b, h, w = x.shape
    y = torch.matmul(x.reshape(b * h, w), cols.to(x.device).T)  # (B H, W)
    y = y.view(b, h, w).transpose(1, 2).reshape(b * w, h)
    return torch.matmul(y, rows.to(x.device).T).view(b, w, h).transpose(1, 2)


def _max_filter_1d(x: torch.Tensor, radius: int, dim: int) -> torch.Tensor:
    """Exact running max over ``[i - radius, i + radius]`` along ``dim`` (-inf outside), by doubling."""
    size = 2 * radius + 1
    n = x.shape[dim]
    pad = [0, 0] * (x.dim() - 1 - (dim % x.dim())) + [radius, radius]
    m = F.pad(x, pad, value=-math.inf)  # length n + 2 radius
    span = 1
    while 2 * span <= size:
        length = m.shape[dim]
        m = torch.maximum(m.narrow(dim, 0, length - span), m.narrow(dim, span, length - span))
        span *= 2
    # m[i] = max over [i, i + span); a window of `size` is covered by two such spans.
    return torch.maximum(m.narrow(dim, 0, n), m.narrow(dim, size - span, n))


def _max_filter(x: torch.Tensor, radius: int) -> torch.Tensor:
    """Max over the ``(2 radius + 1)^2`` window of ``(B, H, W)`` maps (-inf beyond the border)."""
    return _max_filter_1d(_max_filter_1d(x, radius, -1), radius, -2)


@torch.no_grad()
def decode(
    maps: dict[str, torch.Tensor],
    k: int = 1,
    min_distance: int = 10,
    threshold: float = 0.1,
    smooth_sigma: float = 2.0,
    max_width_px: float = 150.0,
    jaw_ratio: float = 0.5,
) -> torch.Tensor:
    """Top-k grasps per image from predicted (or target) maps, batched over images.

    Steps: optional Gaussian smoothing (``smooth_sigma`` pixels, truncated at 4 sigma, reflect padding;
    0 disables) of q, cos, sin and width — never of the angle; peaks = pixels that are the maximum of
    their ``(2 min_distance + 1)^2`` neighbourhood (the max-pool NMS) with ``q >= threshold``; the ``k``
    highest peaks per image. The blur is separable and done as two matrix products; cos, sin and width
    are smoothed only at the chosen peaks (the same numbers as smoothing the whole map).

    Plateaus (e.g. the flat central third of a rectangle target) give one peak near their middle: the
    NMS ranks pixels by ``q + 1e-3 * G(q)``, with ``G`` a Gaussian blur of sigma ``min_distance`` (strictly
    largest in the middle of a flat region); exact ties left after that keep only the lowest-index
    pixel within ``min_distance``.
    The reported score is the (smoothed) q itself.

    Args:
        maps: dict with keys q, cos, sin, width, each ``(B, 1, H, W)``; width holds length / max_width_px.
        k: grasps per image.
        min_distance: NMS radius in pixels (Chebyshev distance).
        threshold: minimum (smoothed) q of a peak.
        smooth_sigma: Gaussian sigma in pixels for smoothing the maps, 0 for none.
        max_width_px: length = width * max_width_px.
        jaw_ratio: jaw = length * jaw_ratio.

    Returns:
        ``(B, k, 6)`` float32 rows ``(cx, cy, angle, length, jaw, score)`` in pixels / radians, sorted by
        score; rows beyond the peaks found are all zero (score 0).
    """
    q = maps["q"].to(torch.float32)
    b, _, h, w = q.shape
    dev = q.device
    k = int(k)
    out = torch.zeros(b, k, 6, dtype=torch.float32, device=dev)
    if k <= 0 or h * w == 0 or b == 0:
        return out
    smooth = bool(smooth_sigma) and smooth_sigma > 0
    if smooth:
        blur_h, blur_w = _blur_matrix(h, float(smooth_sigma)), _blur_matrix(w, float(smooth_sigma))
        qs = _separable(q[:, 0], blur_h, blur_w)  # (B, H, W)
    else:
        qs = q[:, 0]
    radius = max(int(min_distance), 0)
    if radius > 0:
        # Tie-break for plateaus: a wide blur of q is strictly largest at a plateau's middle.
        wide = float(max(radius, 1))
        rank = qs + 1e-3 * _separable(qs, _blur_matrix(h, wide), _blur_matrix(w, wide))
        peaks = (rank == _max_filter(rank, radius)) & (qs >= threshold)
    else:
        rank = qs
        peaks = qs >= threshold
    flat_rank = torch.where(peaks, rank, torch.full_like(rank, -math.inf)).reshape(b, -1)
    n_cand = min(4 * k + 8, h * w) if radius > 0 else min(k, h * w)
    cand_rank, cand_idx = flat_rank.topk(n_cand, dim=1)  # (B, n_cand), sorted descending
    alive = torch.isfinite(cand_rank)
    if radius > 0:
        # Exact ties inside one window survive the max filter; keep the lowest flat index of each group.
        cy, cx = cand_idx // w, cand_idx % w
        near = ((cy[:, :, None] - cy[:, None, :]).abs() <= radius) & (
            (cx[:, :, None] - cx[:, None, :]).abs() <= radius
        )
        tied = (cand_rank[:, :, None] == cand_rank[:, None, :]) & near & alive[:, None, :]
        beaten = (tied & (cand_idx[:, None, :] < cand_idx[:, :, None])).any(dim=2)
        alive = alive & ~beaten
    order = torch.sort((~alive).to(torch.int8), dim=1, stable=True).indices[:, : min(k, n_cand)]
    top_idx = torch.gather(cand_idx, 1, order)
    found = torch.gather(alive, 1, order)
    kk = top_idx.shape[1]
    ty, tx = top_idx // w, top_idx % w
    values = []
    for key in MAP_KEYS:
        m = maps[key].to(torch.float32)[:, 0]  # (B, H, W)
        if smooth:
            row_w = blur_h.to(dev)[ty]  # (B, kk, H)
            col_w = blur_w.to(dev)[tx]  # (B, kk, W)
            values.append(torch.einsum("bkh,bhw,bkw->bk", row_w, m, col_w))
        else:
            values.append(m.reshape(b, -1).gather(1, top_idx))
    q_at, cos_at, sin_at, width_at = values
    angle = wrap_angle(0.5 * torch.atan2(sin_at, cos_at))
    length = width_at.clamp_min(0.0) * max_width_px
    rows = torch.stack([tx.float(), ty.float(), angle, length, length * jaw_ratio, q_at], dim=-1)
    out[:, :kk] = torch.where(found[..., None], rows, torch.zeros_like(rows))
    return out
