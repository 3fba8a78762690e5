"""Grasp representations: polygons -> target maps (the encoders; the decoder, maps -> grasps, is
`effgrasp.decoding`).

Pixel convention: pixel (row ``r``, column ``c``) has its centre at image coordinates ``(x=c, y=r)``;
a grasp centred at integer ``(cx, cy)`` therefore sits exactly on the centre of pixel ``(cy, cx)``.

Maps (all ``(H, W)`` float32 from the encoders, ``(B, 1, H, W)`` into the decoder):

- ``q``: grasp quality in [0, 1];
- ``cos``, ``sin``: cos 2θ and sin 2θ of the grasp angle θ (so that θ and θ + π map alike);
- ``width``: ``length / max_width_px`` clipped to [0, 1].

Pixels outside every grasp are 0 in all four maps. Where grasps overlap, q takes the maximum and the
angle and width maps take the values of the grasp that owns that maximum (the smallest Gaussian exponent; on
equal exponents, the grasp that comes last in the input wins, as in GG-CNN). q is rounded to a multiple of
2^-24 (float32 resolution at 1).
"""

from __future__ import annotations

import sys
from typing import Literal, NamedTuple

import numpy as np
import torch

from effgrasp.geometry import wrap_angle

MAP_KEYS = ("q", "cos", "sin", "width")  # the four maps, in this order everywhere (targets, net, loss, viz)
_INSIDE_TOL_PX = 1e-4  # pixels on the rectangle border (within rounding) count as inside
Q_SCALE = float(2**24)  # q is stored on a 2^-24 grid (float32 resolution near 1)


def empty_maps(shape: tuple[int, int]) -> dict[str, torch.Tensor]:
    """The four maps (`MAP_KEYS`) of an image without grasps: ``(H, W)`` float32 zeros each."""
    h, w = shape
    return {key: torch.zeros(h, w, dtype=torch.float32) for key in MAP_KEYS}


_ARANGE_CACHE_MAX = 1 << 21  # longest cached arange (elements); longer ones are built per call
_arange_cache: dict[str, np.ndarray] = {}


def cached_arange(n: int, dtype: type = np.int64) -> np.ndarray:
    """``np.arange(n, dtype=dtype)``, served from a per-process cache (read-only slices) for n <= 2^21."""
    if n > _ARANGE_CACHE_MAX:
        return np.arange(n, dtype=dtype)
    name = np.dtype(dtype).name
    cached = _arange_cache.get(name)
    if cached is None or cached.size < n:
        cached = np.arange(
            min(max(n, 2 * (0 if cached is None else cached.size), 4096), _ARANGE_CACHE_MAX), dtype=dtype
        )
        cached.flags.writeable = False
        _arange_cache[name] = cached
    return cached[:n]


def _grasps_from_polygons(p: np.ndarray) -> np.ndarray:
    """``polygons_to_grasps`` for a small float64 numpy batch ``(N, 4, 2) -> (N, 5)`` (same formulas),
    without torch's per-call cost."""
    p0, p1, p2, p3 = p[:, 0], p[:, 1], p[:, 2], p[:, 3]
    centre = (p0 + p1 + p2 + p3) / 4.0
    d01 = p1 - p0
    angle = wrap_angle(np.arctan2(-d01[:, 1], d01[:, 0]))

    def norm(d: np.ndarray) -> np.ndarray:
        return np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)

    length = 0.5 * (norm(d01) + norm(p2 - p3))
    jaw = 0.5 * (norm(p2 - p1) + norm(p3 - p0))
    return np.stack([centre[:, 0], centre[:, 1], angle, length, jaw], axis=1)


class SpanTable(NamedTuple):
    """The rows ("spans") that the grasps' support rectangles cover, and the pixel runs on them.

    ``S`` spans, grasp-major (span ``k`` is 1-based id ``k + 1``), ``P`` pixels in all: span ``k`` covers columns
    ``x_lo[k] .. x_lo[k] + counts[k] - 1`` of image row ``ys[k]``; its pixels are entries ``start[k] ..`` of the
    pixel list.  ``grasp``: ``(S,)`` the grasp of each span; ``a``, ``tau``, ``kappa``: ``(S,)`` float64, the
    Gaussian exponent on the span in vertex form ``a (dx - tau)^2 + kappa`` (``dx`` the column offset from the
    grasp centre), ``cx`` the grasp centre's column; ``angle``, ``length``: ``(G,)`` of the kept grasps.
    """

    grasp: np.ndarray
    ys: np.ndarray
    x_lo: np.ndarray
    counts: np.ndarray
    start: np.ndarray
    a: np.ndarray
    tau: np.ndarray
    kappa: np.ndarray
    cx: np.ndarray
    angle: np.ndarray
    length: np.ndarray
    total: int


def span_table(
    polygons: torch.Tensor | np.ndarray,
    shape: tuple[int, int],
    kind: Literal["gaussian", "rectangle"],
    T: float = 16.0,
    sigma: Literal["pixels", "relative"] = "pixels",
) -> SpanTable | None:
    """The :class:`SpanTable` of ``polygons`` ``(N, 4, 2)`` on an ``(H, W)`` map (None when no pixel is covered).

    For every (grasp, image row) that the grasp's bounding box covers, the run of pixel centres inside the
    support rectangle (``|u| <= half_u``, ``|v| <= jaw / 2``; half_u = length / 2 for the Gaussian, length / 6 for
    the rectangle's central third) is solved in closed form.  Along a span (fixed row offset ``dy``) the
    Gaussian exponent ``ix u^2 + iy v^2`` is a quadratic in the column offset ``dx``, written in vertex form
    ``a (dx - tau)^2 + kappa`` with ``a > 0`` and ``kappa = dy^2 ix iy / a >= 0`` (float64); the rectangle has
    ``a = kappa = 0``.
    """
    h, w = int(shape[0]), int(shape[1])
    if kind == "gaussian" and sigma not in ("pixels", "relative"):
        raise ValueError(f"sigma must be 'pixels' or 'relative', got {sigma!r}")
    if torch.is_tensor(polygons):
        polygons = polygons.detach().cpu().numpy()
    p = np.asarray(polygons, dtype=np.float64).reshape(-1, 4, 2)
    if p.shape[0] == 0 or h == 0 or w == 0:
        return None
    g = _grasps_from_polygons(p)
    g = g[np.isfinite(g).all(axis=1) & (g[:, 3] > 0) & (g[:, 4] > 0)]
    cx, cy, ang, length, jaw = g.T
    half_u = (length / 2 if kind == "gaussian" else length / 6) + _INSIDE_TOL_PX  # rectangle: central third
    half_v = jaw / 2 + _INSIDE_TOL_PX
    ca, sa = np.cos(ang), np.sin(ang)
    ext_y = half_u * np.abs(sa) + half_v * np.abs(ca)  # vertical half-extent of the rotated rectangle
    y0 = np.clip(np.ceil(cy - ext_y), 0, h).astype(np.int64)
    n_rows = np.maximum(np.clip(np.floor(cy + ext_y), -1, h - 1).astype(np.int64) - y0 + 1, 0)
    n_span = int(n_rows.sum())
    if n_span == 0:
        return None
    # Spans, grasp-major: grasp index gi and image row ys of each.
    gi = np.repeat(np.arange(g.shape[0]), n_rows)
    ys = cached_arange(n_span) - np.repeat(np.cumsum(n_rows) - n_rows - y0, n_rows)
    dy = ys - cy[gi]
    c, s, hu, hv, cxs = ca[gi], sa[gi], half_u[gi], half_v[gi], cx[gi]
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
    x_lo = np.maximum(np.ceil(np.clip(cxs + np.maximum(lo_u, lo_v), -1, w)), 0).astype(np.int64)
    x_hi = np.minimum(np.floor(np.clip(cxs + np.minimum(hi_u, hi_v), -1, w)), w - 1).astype(np.int64)
    counts = np.maximum(x_hi - x_lo + 1, 0)  # (S,) pixels of each span
    total = int(counts.sum())
    if total == 0:
        return None
    if kind == "gaussian":
        if sigma == "pixels":
            ix = np.full_like(length, 0.5 / float(T) ** 2)
            iy = ix
        else:  # sx = length / T, sy = jaw / T
            ix, iy = 0.5 * (T / length) ** 2, 0.5 * (T / jaw) ** 2
        ixs, iys = ix[gi], iy[gi]
        # exponent ix u^2 + iy v^2 with u = dx c - dy s, v = dx s + dy c  (e_u = (cos, -sin), e_v = (sin, cos))
        a = ixs * c * c + iys * s * s  # coefficient of dx^2 (> 0)
        tau = dy * c * s * (ixs - iys) / a  # dx of the row's minimum
        kappa = dy * dy * (ixs * iys / a)  # the row's minimum (>= 0)
    else:
        a = tau = kappa = np.zeros(n_span)
    return SpanTable(gi, ys, x_lo, counts, np.cumsum(counts) - counts, a, tau, kappa, cxs, ang, length, total)


_E_BITS = np.int64(0x7F800000)  # float32 +inf's bit pattern: keys hold this minus the exponent's bits


def _span_keys(exponent: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``(P,)`` int64 keys ``(bits(+inf) - bits(exponent)) << 32 | span id`` of the pixels (``exponent`` ``(P,)``
    float32 >= 0, spans of ``counts`` pixels each, ids from 1): written as the two int32 halves of each key in
    place (little-endian), which costs two passes instead of four."""
    total = exponent.shape[0]
    span_ids = np.repeat(cached_arange(len(counts) + 1, np.int32)[1:], counts)
    if sys.byteorder != "little":
        key = (_E_BITS - exponent.view(np.int32)).astype(np.int64)
        key <<= 32
        key += span_ids
        return key
    key = np.empty(total, np.int64)
    halves = key.view(np.int32).reshape(total, 2)  # [:, 0] the low word, [:, 1] the high word
    halves[:, 0] = span_ids
    np.subtract(np.int32(_E_BITS), exponent.view(np.int32), out=halves[:, 1])
    return key


def _rasterise(
    polygons: torch.Tensor | np.ndarray,
    shape: tuple[int, int],
    kind: Literal["gaussian", "rectangle"],
    T: float = 16.0,
    sigma: Literal["pixels", "relative"] = "pixels",
    max_width_px: float = 150.0,
) -> dict[str, torch.Tensor]:
    """Shared encoder, vectorised over all grasps and with no per-pixel inside test.

    The spans of :func:`span_table` are expanded to pixels (ragged ``np.repeat`` of per-span values), so the
    work is proportional to the pixels the grasps cover.  Per pixel only the exponent ``e = a (dx - tau)^2 +
    kappa >= 0`` is computed, in float32 from the exact integer column offset within the span and the
    fraction of the span's shift (a handful of in-place operations); no exponential is taken there.  One int64 ``scatter_reduce`` (amax) resolves maxima
    and owners together: key = (bits(+inf) - bits(e)) << 32 | span id — the bit pattern of a non-negative
    float32 orders as its value, so the largest key holds the smallest exponent (the largest q) and, on equal
    exponents, the grasp that comes last (spans are grasp-major).  ``q = exp(-e)`` is then taken on the covered
    pixels only and rounded to a multiple of 2^-24.  Against the encoder this replaced (``benchmarks/
    reference_encoder.py``, which exponentiated and rounded every pixel of every grasp before the scatter): the
    same q within 2^-24, and the same owner wherever the two grasps' q differ by more than the 2^-24 rounding
    (it took the last of the grasps whose *rounded* q tie; this takes the one whose exponent is smallest,
    `tests/test_representation.py`); 1.6x faster on 1024² synthetic scenes at 300² (``make bench``, data rows).
    The maps are CPU tensors (datasets build them in their workers); the only torch operation is the scatter,
    so the encoder does not contend for torch's thread pool.
    """
    h, w = int(shape[0]), int(shape[1])
    table = span_table(polygons, shape, kind, T, sigma)
    if table is None:
        return empty_maps((h, w))
    counts, total = table.counts, table.total
    # dx - tau = (column offset within the span) + psi, psi = x_lo - cx - tau: its whole part is added as an
    # integer (exactly) and its fraction in float32, so dx - tau carries float32's full relative precision
    psi = table.x_lo - table.cx - table.tau
    whole = np.rint(psi)
    shifted = np.repeat((table.start - whole).astype(np.int32), counts)
    np.subtract(cached_arange(total, np.int32), shifted, out=shifted)  # offset within the span + whole(psi), exact
    exponent = shifted.astype(np.float32)
    exponent += np.repeat((psi - whole).astype(np.float32), counts)  # dx - tau
    exponent *= exponent
    exponent *= np.repeat(table.a.astype(np.float32), counts)
    exponent += np.repeat(table.kappa.astype(np.float32), counts)
    key = _span_keys(exponent, counts)
    flat = np.repeat(table.ys * w + table.x_lo - whole.astype(np.int64), counts)
    flat += shifted
    best = np.zeros(h * w, dtype=np.int64)  # 0 = no grasp (span 0)
    torch.from_numpy(best).scatter_reduce_(0, torch.from_numpy(flat), torch.from_numpy(key), reduce="amax")
    covered = np.flatnonzero(best)  # the maps are written only where a grasp owns the pixel
    winner = best[covered]
    owner_grasp = table.grasp[(winner & 0xFFFFFFFF) - 1]
    q = (_E_BITS - (winner >> 32)).astype(np.int32).view(np.float32)
    np.negative(q, out=q)
    np.exp(q, out=q)
    q *= np.float32(Q_SCALE)
    np.rint(q, out=q)
    q *= np.float32(1.0 / Q_SCALE)
    angle, length = table.angle, table.length
    per_pixel = {
        "q": q,
        "cos": np.cos(2 * angle).astype(np.float32)[owner_grasp],
        "sin": np.sin(2 * angle).astype(np.float32)[owner_grasp],
        "width": np.clip(length / max_width_px, 0.0, 1.0).astype(np.float32)[owner_grasp],
    }
    maps = {}
    for key_name, values in per_pixel.items():
        flat_map = np.zeros(h * w, dtype=np.float32)
        flat_map[covered] = values
        maps[key_name] = torch.from_numpy(flat_map.reshape(h, w))
    return maps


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

    Default ``sigma="pixels", T=16``, decided by ``make reproduce-mini`` (docs/results/reproduce-mini.md;
    effgrasp_lite at 96², 2 seeds per cell, test top-1 %):

    ====  ==================  ==================  ==================  ==================
    T     synthetic, T px     synthetic, size/T   Cornell OW, T px    Cornell OW, size/T
    ====  ==================  ==================  ==================  ==================
    4     95.0 ± 7.1          88.7 ± 1.8          47.2 ± 3.9          53.5 ± 12.8
    8     97.5 ± 0.0          95.0 ± 3.5          58.3 ± 11.8         11.8 ± 1.0
    16    93.8 ± 1.8          91.2 ± 1.8          52.1 ± 20.6         0.0 ± 0.0
    32    85.0 ± 3.5          76.2 ± 1.8          58.3 ± 11.8         0.0 ± 0.0
    64    88.7 ± 8.8          0.0 ± 0.0           53.5 ± 12.8         0.0 ± 0.0
    ====  ==================  ==================  ==================  ==================

    The rule (best mean over both sources not beaten on either by more than one std) picks T = 8 px at
    96²; the relative reading collapses once ``size / T`` is under about a pixel, so ``pixels`` stays.  T
    stays 16 because pixel-mode σ scales with the input: 8 px at 96² is about 25 px at the default 300².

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
