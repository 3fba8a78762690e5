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

from effgrasp.geometry import wrap_angle

MAP_KEYS = ("q", "cos", "sin", "width")
_INSIDE_TOL_PX = 1e-4  # pixels on the rectangle border (within rounding) count as inside
_Q_SCALE = float(2**24)  # q is stored on a 2^-24 grid (float32 resolution near 1)


def _empty_maps(shape: tuple[int, int]) -> dict[str, torch.Tensor]:
    h, w = shape
    return {key: torch.zeros(h, w, dtype=torch.float32) for key in MAP_KEYS}


_ARANGE_CACHE_MAX = 1 << 21  # longest cached arange (elements); longer ones are built per call
_arange_cache: dict[str, np.ndarray] = {}


def _arange(n: int, dtype: type = np.int64) -> np.ndarray:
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
    angle = np.remainder(np.arctan2(-d01[:, 1], d01[:, 0]) + math.pi / 2, math.pi) - math.pi / 2
    angle = np.where(angle >= math.pi / 2, angle - math.pi, angle)

    def norm(d: np.ndarray) -> np.ndarray:
        return np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)

    length = 0.5 * (norm(d01) + norm(p2 - p3))
    jaw = 0.5 * (norm(p2 - p1) + norm(p3 - p0))
    return np.stack([centre[:, 0], centre[:, 1], angle, length, jaw], axis=1)


def _rasterise(
    polygons: torch.Tensor | np.ndarray,
    shape: tuple[int, int],
    kind: Literal["gaussian", "rectangle"],
    T: float = 16.0,
    sigma: Literal["pixels", "relative"] = "pixels",
    max_width_px: float = 150.0,
) -> dict[str, torch.Tensor]:
    """Shared encoder, vectorised over all grasps and with no per-pixel inside test.

    For every (grasp, image row) that the grasp's bounding box covers (a "span"), the run of pixel
    centres inside the support rectangle (``|u| <= half_u``, ``|v| <= jaw / 2``) is solved in closed form;
    the spans are then expanded to pixels (one ragged ``np.repeat``), so the work is proportional to the
    pixels the grasps cover. Along a span (fixed row offset ``dy``) the Gaussian exponent is a quadratic
    in the column offset ``dx``, written in vertex form ``a (dx - tau)^2 + kappa`` with ``a > 0`` and
    ``kappa = dy^2 ix iy / a >= 0`` per span (float64), so q <= 1 needs no clamp and q is exactly 1 on
    the centre pixel when the centre lies on a pixel centre (there ``tau = kappa = 0``). Per pixel the
    work is four gathers of per-span numbers and a handful of in-place float32 operations. One int64
    ``scatter_reduce`` (amax) resolves maxima and owners together: key = (q quantised to 2^-24) << 32 |
    span id, spans being numbered grasp-major from 1, so the largest key holds the largest q and, on
    ties, the grasp that comes last. The maps are CPU tensors (datasets build them in their workers);
    the only torch operation is the scatter, so the encoder does not contend for torch's thread pool.
    """
    h, w = int(shape[0]), int(shape[1])
    if kind == "gaussian" and sigma not in ("pixels", "relative"):
        raise ValueError(f"sigma must be 'pixels' or 'relative', got {sigma!r}")
    if torch.is_tensor(polygons):
        polygons = polygons.detach().cpu().numpy()
    p = np.asarray(polygons, dtype=np.float64).reshape(-1, 4, 2)
    if p.shape[0] == 0 or h == 0 or w == 0:
        return _empty_maps((h, w))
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
        return _empty_maps((h, w))
    # Spans, grasp-major: grasp index gi and image row ys of each.
    gi = np.repeat(np.arange(g.shape[0]), n_rows)
    ys = _arange(n_span) - np.repeat(np.cumsum(n_rows) - n_rows - y0, n_rows)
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
        return _empty_maps((h, w))
    start = np.cumsum(counts) - counts  # position of each span's first pixel in the pixel list
    span = np.repeat(_arange(n_span + 1)[1:], counts)  # (P,) 1-based span id of each pixel
    # Per-span tables get a leading 0 entry (span id 0 = no grasp); pixel j of the list lies at
    # flat index j + off[span] and column x_lo + j - start.
    off = np.zeros(n_span + 1, dtype=np.int64)
    off[1:] = ys * w + x_lo - start
    flat = off[span]
    flat += _arange(total)
    if kind == "gaussian":
        if sigma == "pixels":
            ix = np.full_like(length, 0.5 / float(T) ** 2)
            iy = ix
        else:  # sx = length / T, sy = jaw / T
            ix, iy = 0.5 * (T / length) ** 2, 0.5 * (T / jaw) ** 2
        ixs, iys = ix[gi], iy[gi]
        # exponent ix u^2 + iy v^2 with u = dx c - dy s, v = dx s + dy c  (e_u = (cos, -sin), e_v = (sin, cos))
        a2 = ixs * c * c + iys * s * s  # coefficient of dx^2 (> 0)
        tau = dy * c * s * (ixs - iys) / a2  # dx of the row's minimum
        kappa = dy * dy * (ixs * iys / a2)  # the row's minimum (>= 0)
        phi = np.zeros(n_span + 1)
        phi[1:] = start - x_lo + cxs + tau  # dx - tau = j - phi[span]
        neg_a = np.zeros(n_span + 1, dtype=np.float32)
        neg_a[1:] = -a2
        neg_kappa = np.zeros(n_span + 1, dtype=np.float32)
        neg_kappa[1:] = -kappa
        qv = (_arange(total, np.float64) - phi[span]).astype(np.float32)
        qv *= qv
        qv *= neg_a[span]
        qv += neg_kappa[span]  # <= 0 exactly (a product and a sum of non-positive numbers)
        np.exp(qv, out=qv)
        qv *= np.float32(_Q_SCALE)
        np.rint(qv, out=qv)
        key = qv.astype(np.int64)
        key <<= 32
        key += span
    else:
        key = span + (int(_Q_SCALE) << 32)
    # One scatter does both the maximum and the ownership: key = (q quantised to 2^-24) << 32 | span.
    best = np.zeros(h * w, dtype=np.int64)  # 0 = no grasp (span 0, q 0)
    torch.from_numpy(best).scatter_reduce_(0, torch.from_numpy(flat), torch.from_numpy(key), reduce="amax")
    owner = best & 0xFFFFFFFF
    q = (best >> 32).astype(np.float32)
    q *= np.float32(1.0 / _Q_SCALE)
    per_grasp = (np.cos(2 * ang), np.sin(2 * ang), np.clip(length / max_width_px, 0.0, 1.0))
    maps = {"q": torch.from_numpy(q.reshape(h, w))}
    for key_name, values in zip(("cos", "sin", "width"), per_grasp, strict=True):
        table = np.zeros(n_span + 1, dtype=np.float32)
        table[1:] = values[gi]
        maps[key_name] = torch.from_numpy(table[owner].reshape(h, w))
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


@functools.lru_cache(maxsize=64)
def _gaussian_taps(n: int, sigma: float) -> tuple[int, torch.Tensor]:
    """``(radius, kernel (2 radius + 1,) float32)``: the 1-D kernel of ``_blur_matrix(n, sigma)`` (truncated at
    4 sigma and at ``n - 1``, normalised)."""
    radius = min(int(4.0 * sigma + 0.5), n - 1)
    t = torch.arange(-radius, radius + 1, dtype=torch.float64)
    kernel = torch.exp(-(t**2) / (2 * sigma**2))
    return radius, (kernel / kernel.sum()).to(torch.float32)


@functools.lru_cache(maxsize=64)
def _reflect_index(n: int, radius: int, device: torch.device) -> torch.Tensor:
    """``(n + 2 radius,)`` source index of each sample of a length-n signal reflect-padded by ``radius``
    (``radius <= n - 1``; mirrors without repeating the edge sample, as numpy / torch ``"reflect"``)."""
    i = torch.arange(-radius, n + radius).abs()
    return torch.where(i > n - 1, 2 * (n - 1) - i, i).to(device)


_BLUR_BLOCK = 32  # rows (columns) per block of the banded blur products


def _blur_rows(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """``_blur_matrix(L, sigma) @ x[i]`` for every ``i`` of a contiguous ``(B, L, C)`` tensor (blur along L).

    The blur matrix is banded, so it is applied block-wise: 32 output rows at a time take only the
    ``32 + 2 radius`` input rows they depend on. Interior blocks all use the same sub-matrix (one
    batched product over a strided view, no copy); the first and last blocks use their own rows of the
    matrix, which hold the reflect padding. Returns a contiguous ``(B, L, C)`` tensor.
    """
    b, n, c = x.shape
    mat = _blur_matrix(n, sigma).to(x.device)
    radius = min(int(4.0 * sigma + 0.5), n - 1)
    bk = max(_BLUR_BLOCK, radius)
    m = (n - radius) // bk - 1  # interior blocks 1..m read rows [i bk - r, (i + 1) bk + r)
    if m < 2:
        return torch.matmul(mat, x)
    e0 = (m + 1) * bk
    out = torch.empty_like(x)
    out[:, :bk] = torch.matmul(mat[:bk, : bk + radius], x[:, : bk + radius])
    out[:, e0:] = torch.matmul(mat[e0:, e0 - radius :], x[:, e0 - radius :])
    kern = mat[bk : 2 * bk, bk - radius : 2 * bk + radius].expand(m, bk, bk + 2 * radius)
    for i in range(b):
        xi = x[i]
        view = xi.as_strided((m, bk + 2 * radius, c), (bk * c, c, 1), xi.storage_offset() + (bk - radius) * c)
        torch.bmm(kern, view, out=out[i, bk:e0].view(m, bk, c))
    return out


def _blur_cols(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """``x[i] @ _blur_matrix(L, sigma)^T`` for a contiguous ``(B, R, L)`` tensor (blur along L), block-wise
    as ``_blur_rows``. Returns a contiguous ``(B, R, L)`` tensor."""
    b, r, n = x.shape
    x2 = x.reshape(b * r, n)
    mat = _blur_matrix(n, sigma).to(x.device)
    radius = min(int(4.0 * sigma + 0.5), n - 1)
    bk = max(_BLUR_BLOCK, radius)
    m = (n - radius) // bk - 1
    if m < 2:
        return torch.matmul(x, mat.T)
    e0 = (m + 1) * bk
    out = torch.empty_like(x2)
    out[:, :bk] = torch.matmul(x2[:, : bk + radius], mat[:bk, : bk + radius].T)
    out[:, e0:] = torch.matmul(x2[:, e0 - radius :], mat[e0:, e0 - radius :].T)
    kern = mat[bk : 2 * bk, bk - radius : 2 * bk + radius].T.expand(m, bk + 2 * radius, bk)
    view = x2.as_strided((m, b * r, bk + 2 * radius), (bk, n, 1), x2.storage_offset() + bk - radius)
    out[:, bk:e0].view(b * r, m, bk).copy_(torch.bmm(view, kern).permute(1, 0, 2))
    return out.view(b, r, n)


def _smooth(q: torch.Tensor, sigma: float) -> torch.Tensor:
    """Gaussian blur of ``q (B, H, W)`` (sigma pixels, truncated at 4 sigma, reflect padding): the numbers of
    ``_separable(q, _blur_matrix(H, sigma), _blur_matrix(W, sigma))`` up to float rounding, at a fraction
    of the cost (banded block products). Returns a contiguous ``(B, H, W)`` tensor."""
    return _blur_cols(_blur_rows(q.contiguous(), sigma), sigma)


def _running_max(x: torch.Tensor, radius: int, dim: int) -> torch.Tensor:
    """Exact running max over ``[i - radius, i + radius]`` along ``dim`` (values beyond the ends do not
    count), by doubling; float or integer ``x``, same shape and memory layout."""
    size = 2 * radius + 1
    n = x.shape[dim]
    low = -math.inf if x.is_floating_point() else torch.iinfo(x.dtype).min
    shape = list(x.shape)
    shape[dim] = n + 2 * radius
    m = x.new_full(shape, low)
    m.narrow(dim, radius, n).copy_(x)
    span = 1
    while 2 * span <= size:
        length = m.shape[dim]
        m = torch.maximum(m.narrow(dim, 0, length - span), m.narrow(dim, span, length - span))
        span *= 2
    # m[i] = max over [i, i + span); a window of `size` is covered by two such spans.
    return torch.maximum(m.narrow(dim, 0, n), m.narrow(dim, size - span, n))


def _max_filter(x: torch.Tensor, radius: int) -> torch.Tensor:
    """Max over the ``(2 radius + 1)^2`` window of ``(B, H, W)`` maps (-inf beyond the border)."""
    return _running_max(_running_max(x, radius, -1), radius, -2)


def _ordered_int(x: torch.Tensor) -> torch.Tensor:
    """int64 in ``[-2^31, 2^31)`` with the order of the float32 values ``x`` (-0.0 counts as +0.0)."""
    bits = (x.to(torch.float32) + 0.0).view(torch.int32)
    return torch.where(bits >= 0, bits, bits ^ 0x7FFFFFFF).to(torch.int64)


def _lexicographic_peaks(
    qs: torch.Tensor, radius: int, threshold: float, n_cand: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Peaks of ``qs (B, H, W)`` ranked by ``(qs, G)``, ``G`` a Gaussian blur of sigma ``radius``.

    A pixel is a peak when its ``(qs, G)`` pair is the lexicographic maximum of its window (an int64 key
    ``qs`` bits << 32 | ``G`` bits, so that ``G`` only breaks exact ties of ``qs``) and ``qs >= threshold``;
    among exactly equal keys within ``radius`` only the lowest flat index is kept.

    Returns ``(flat index (B, n_cand), alive (B, n_cand) bool)``, the peaks first, by descending key.
    """
    b, h, w = qs.shape
    blurred = _smooth(qs, float(radius))
    key = (_ordered_int(qs) << 32) | (_ordered_int(blurred) + (1 << 31))
    lowest = torch.iinfo(torch.int64).min
    peaks = (key == _max_filter(key, radius)) & (qs >= threshold)
    flat_key = torch.where(peaks, key, torch.full_like(key, lowest)).reshape(b, -1)
    cand_key, cand_idx = flat_key.topk(n_cand, dim=1)  # (B, n_cand), sorted descending
    alive = cand_key > lowest
    # Exact ties inside one window survive the max filter; keep the lowest flat index of each group.
    cy, cx = cand_idx // w, cand_idx % w
    near = ((cy[:, :, None] - cy[:, None, :]).abs() <= radius) & (
        (cx[:, :, None] - cx[:, None, :]).abs() <= radius
    )
    tied = (cand_key[:, :, None] == cand_key[:, None, :]) & near & alive[:, None, :]
    beaten = (tied & (cand_idx[:, None, :] < cand_idx[:, :, None])).any(dim=2)
    alive = alive & ~beaten
    order = torch.sort((~alive).to(torch.int8), dim=1, stable=True).indices
    return torch.gather(cand_idx, 1, order), torch.gather(alive, 1, order)


def _strict_window_max(
    qs: torch.Tensor, row_max: torch.Tensor, bi: torch.Tensor, yi: torch.Tensor, xi: torch.Tensor, radius: int
) -> torch.Tensor:
    """For candidate pixels ``(bi, yi, xi)`` (each ``(n,)``) that equal the max of their window, whether
    no other pixel of the window holds the same value.

    ``qs``: ``(B, H, W)`` (any strides); ``row_max``: its running max along W (``_running_max(qs, radius,
    2)``). The window without its centre = the other rows' ``row_max`` plus the centre row's other pixels.
    """
    _, h, w = qs.shape
    offsets = torch.cat([torch.arange(-radius, 0), torch.arange(1, radius + 1)]).to(qs.device)  # (2r,)
    rows = yi[:, None] + offsets
    cols = xi[:, None] + offsets
    b2 = bi[:, None].expand_as(rows)
    up_down = row_max[b2, rows.clamp(0, h - 1), xi[:, None].expand_as(rows)]
    up_down = torch.where((rows >= 0) & (rows < h), up_down, -math.inf)
    left_right = qs[b2, yi[:, None].expand_as(cols), cols.clamp(0, w - 1)]
    left_right = torch.where((cols >= 0) & (cols < w), left_right, -math.inf)
    others = torch.maximum(up_down.amax(dim=1), left_right.amax(dim=1))
    return others < qs[bi, yi, xi]


_DENSE_CHUNK_PX = 1 << 19  # pixels per chunk of the dense decoding steps (~2 MB of float32)
_FEW_TIES = 64  # tied pixels (candidates and their partners) resolved one by one; more -> whole images


def _break_few_ties(
    qs: torch.Tensor, bi: torch.Tensor, yi: torch.Tensor, xi: torch.Tensor, radius: int
) -> torch.Tensor | None:
    """The ``(q, G)`` ranking of ``_lexicographic_peaks`` for a few window maxima that tie with other pixels.

    ``(bi, yi, xi)`` (each ``(n,)``) are pixels of ``qs (B, H, W)`` that equal the max of their window and
    share it with at least one other pixel of the window (a "partner"). A pixel wins when its ``G``
    (Gaussian blur of sigma ``radius``, evaluated at that pixel only) beats every partner's, equal ``G``
    going to the lower flat index. Returns ``(n,)`` bool, or ``None`` when there are more than
    ``_FEW_TIES`` tied pixels (a plateau), for which the whole-image ranking is cheaper.
    """
    _, h, w = qs.shape
    if bi.numel() > _FEW_TIES:
        return None
    offsets = torch.arange(-radius, radius + 1, device=qs.device)
    rows = yi[:, None, None] + offsets[None, :, None]
    cols = xi[:, None, None] + offsets[None, None, :]
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    window = qs[bi[:, None, None], rows.clamp(0, h - 1), cols.clamp(0, w - 1)]
    partner = inside & (window == qs[bi, yi, xi][:, None, None])
    partner[:, radius, radius] = False
    t, dy, dx = partner.nonzero(as_tuple=True)
    if bi.numel() + t.numel() > _FEW_TIES:
        return None
    py, px = yi[t] + dy - radius, xi[t] + dx - radius
    g_self = _blur_at(qs, bi, yi, xi, float(radius))
    g_partner = _blur_at(qs, bi[t], py, px, float(radius))
    idx_self = yi * w + xi
    loses = (g_partner > g_self[t]) | ((g_partner == g_self[t]) & (py * w + px < idx_self[t]))
    beaten = torch.zeros(bi.numel(), dtype=torch.bool, device=qs.device)
    beaten[t[loses]] = True
    return ~beaten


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
    their ``(2 min_distance + 1)^2`` neighbourhood (the max-pool NMS, a separable running max) with
    ``q >= threshold``; the ``k`` highest peaks per image. The blur of q is two depthwise 1-D
    convolutions; cos, sin and width are smoothed only at the chosen peaks (a 17 x 17 weighted sum
    there for sigma 2: the same numbers as smoothing the whole map).

    Plateaus (e.g. the flat central third of a rectangle target) give one peak near their middle: where
    a window's maximum is held by several pixels, pixels are ranked by the pair ``(q, G)``
    lexicographically, with ``G`` a Gaussian blur of q of sigma ``min_distance`` (strictly largest in the
    middle of a flat region), so ``G`` only decides between exactly equal q; exact ties left after that
    keep only the lowest-index pixel within ``min_distance``. ``G`` is computed only for the images
    that have such a tie (a map without ties needs no tie-break), so it costs nothing on network output.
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
    radius = max(int(min_distance), 0)
    # The dense part (blur, running max, peak test) runs on a few images at a time so that its
    # intermediates stay in cache; it yields the window maxima of each chunk.
    chunk = max(1, _DENSE_CHUNK_PX // (h * w))
    qs_parts, found = [], []
    for c0 in range(0, b, chunk):
        qs_c = _smooth(q[c0 : c0 + chunk, 0], float(smooth_sigma)) if smooth else q[c0 : c0 + chunk, 0]
        qs_parts.append(qs_c)
        if radius > 0:
            row_max = _running_max(qs_c, radius, 2)
            bi, yi, xi = (qs_c == _running_max(row_max, radius, 1)).nonzero(as_tuple=True)
            score = qs_c[bi, yi, xi]
            keep = score >= threshold
            bi, yi, xi, score = bi[keep], yi[keep], xi[keep], score[keep]
            strict = _strict_window_max(qs_c, row_max, bi, yi, xi, radius)
            found.append((bi + c0, yi, xi, score, strict))
    qs = qs_parts[0] if len(qs_parts) == 1 else torch.cat(qs_parts)
    top_b, top_idx = (
        torch.zeros(0, dtype=torch.long, device=dev),
        torch.zeros(0, dtype=torch.long, device=dev),
    )
    slot = torch.zeros(0, dtype=torch.long, device=dev)
    if radius > 0:
        bi, yi, xi, score, keep = (torch.cat(parts) for parts in zip(*found, strict=True))
        tied_images = torch.zeros(b, dtype=torch.bool, device=dev)
        if not bool(keep.all()):
            tied = (~keep).nonzero()[:, 0]
            won = _break_few_ties(qs, bi[tied], yi[tied], xi[tied], radius)
            if won is None:  # plateaus: rank those images by (q, G) everywhere
                tied_images[bi[tied]] = True
            else:
                keep[tied] = won
        fast = keep & ~tied_images[bi]
        bi, idx, score = bi[fast], (yi * w + xi)[fast], score[fast]
        # per image: descending score, then ascending flat index
        order = torch.sort(idx, stable=True).indices
        order = order[torch.sort(score[order], descending=True, stable=True).indices]
        order = order[torch.sort(bi[order], stable=True).indices]
        bi, idx = bi[order], idx[order]
        counts = torch.bincount(bi, minlength=b)
        rank = torch.arange(bi.numel(), device=dev) - (torch.cumsum(counts, 0) - counts)[bi]
        first_k = rank < k
        top_b, top_idx, slot = bi[first_k], idx[first_k], rank[first_k]
        if bool(tied_images.any()):
            which = tied_images.nonzero()[:, 0]
            cand_idx, alive = _lexicographic_peaks(
                qs[which].contiguous(), radius, threshold, min(4 * k + 8, h * w)
            )
            kk = min(k, cand_idx.shape[1])
            cand_idx, alive = cand_idx[:, :kk], alive[:, :kk]
            pos = torch.arange(kk, device=dev).expand_as(cand_idx)
            top_b = torch.cat([top_b, which[:, None].expand_as(cand_idx)[alive]])
            top_idx = torch.cat([top_idx, cand_idx[alive]])
            slot = torch.cat([slot, pos[alive]])
    else:
        flat = torch.where(qs >= threshold, qs, torch.full_like(qs, -math.inf)).reshape(b, -1)
        cand_rank, cand_idx = flat.topk(min(k, h * w), dim=1)
        alive = torch.isfinite(cand_rank)
        pos = torch.arange(cand_idx.shape[1], device=dev).expand_as(cand_idx)
        top_b = torch.arange(b, device=dev)[:, None].expand_as(cand_idx)[alive]
        top_idx, slot = cand_idx[alive], pos[alive]
    ty, tx = top_idx // w, top_idx % w
    score = qs[top_b, ty, tx]
    values = []
    for key in ("cos", "sin", "width"):
        m = maps[key][:, 0]
        if smooth:
            values.append(_blur_at(m, top_b, ty, tx, float(smooth_sigma)))
        else:
            values.append(m[top_b, ty, tx].to(torch.float32))
    cos_at, sin_at, width_at = values
    angle = wrap_angle(0.5 * torch.atan2(sin_at, cos_at))
    length = width_at.clamp_min(0.0) * max_width_px
    rows = torch.stack([tx.float(), ty.float(), angle, length, length * jaw_ratio, score], dim=-1)
    out[top_b, slot] = rows
    return out


def _blur_at(
    m: torch.Tensor, bi: torch.Tensor, yi: torch.Tensor, xi: torch.Tensor, sigma: float
) -> torch.Tensor:
    """The Gaussian blur of ``m (B, H, W)`` (as ``_smooth_whb``) at the pixels ``(bi, yi, xi)`` only, ``(n,)``:
    a ``K x K`` weighted sum of reflect-indexed samples around each pixel."""
    _, h, w = m.shape
    rad_h, k_h = _gaussian_taps(h, sigma)
    rad_w, k_w = _gaussian_taps(w, sigma)
    rows = _reflect_index(h, rad_h, m.device)[yi[:, None] + torch.arange(2 * rad_h + 1, device=m.device)]
    cols = _reflect_index(w, rad_w, m.device)[xi[:, None] + torch.arange(2 * rad_w + 1, device=m.device)]
    patch = m[bi[:, None, None], rows[:, :, None], cols[:, None, :]].to(torch.float32)  # (n, Kh, Kw)
    return torch.einsum("nij,i,j->n", patch, k_h.to(m.device), k_w.to(m.device))
