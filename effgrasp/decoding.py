"""The decoder: network (or target) maps -> top-k grasps, batched, with no host sync.

- `decode`: maps ``dict(q, cos, sin, width)``, each ``(B, 1, H, W)``, -> ``(B, k, 6)`` rows
  ``(cx, cy, angle, length, jaw, score)`` in pixels / radians (the maps' meaning: `effgrasp.representation`);
- its Gaussian blur (`_blur`, banded matrix products; `_blur_at`, the same blur at given pixels only) and
  the running maximum of the peak test (`_running_max`);
- `DECODE_DEFAULTS` / `decode_settings`: the decoder settings a checkpoint saves (``module`` config) and
  their defaults, so that inference reads them without the LightningModule.
"""

from __future__ import annotations

import functools
import math

import torch
import torch.nn.functional as F

from effgrasp.geometry import wrap_angle

# Decoder settings and their defaults, as `effgrasp.module.GraspModule` takes them and checkpoints save them.
DECODE_DEFAULTS = {"min_distance": 10, "threshold": 0.1, "smooth_sigma": 2.0, "max_width_px": 150.0,
                   "jaw_ratio": 0.5}


def decode_settings(module_cfg: dict) -> dict:
    """The `decode` keyword arguments (less ``k``) of a saved module config (defaults: `DECODE_DEFAULTS`)."""
    return {key: type(default)(module_cfg.get(key, default)) for key, default in DECODE_DEFAULTS.items()}


_BLUR_BLOCK = 32  # outputs per block of the banded blur products
_TIE_BIAS = 2.0**-10  # weight of the wide blur that ranks the pixels of a plateau (see ``decode``)


@functools.lru_cache(maxsize=64)
def _taps(
    n: int, sigma: float, bias_sigma: float = 0.0, device: str = "cpu"
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(kernel (2 radius + 1,), M (n, n))`` float32: the 1-D kernel is the normalised Gaussian of ``sigma``
    (a unit impulse for 0) plus ``_TIE_BIAS`` times that of ``bias_sigma`` (if > 0), each truncated at
    4 sigma (scipy / skimage default), the kernel at ``n - 1``; ``M @ x`` convolves ``x (n,)`` with it,
    reflect padding (mirrors without repeating the edge sample, as numpy / torch ``"reflect"``)."""
    radius = min(max([int(4.0 * s + 0.5) for s in (sigma, bias_sigma) if s > 0], default=0), n - 1)
    t = torch.arange(-radius, radius + 1, dtype=torch.float64)
    kernel = (t == 0).double() if sigma <= 0 else torch.zeros_like(t)
    for s, weight in ((sigma, 1.0), (bias_sigma, _TIE_BIAS)):
        if s > 0:
            g = torch.exp(-(t**2) / (2 * s**2)) * (t.abs() <= int(4.0 * s + 0.5))
            kernel += weight * g / g.sum()
    cols = (torch.arange(n)[:, None] + t.long()).abs()
    cols = torch.where(cols > n - 1, 2 * (n - 1) - cols, cols)
    mat = torch.zeros(n, n, dtype=torch.float64).scatter_add_(1, cols, kernel.expand(n, -1).contiguous())
    return kernel.float().to(device), mat.float().to(device)


def _blur(x: torch.Tensor, sigma: float, bias_sigma: float = 0.0) -> torch.Tensor:
    """``x (B, H, W)`` convolved along H and W with ``_taps`` (reflect padding): the Gaussian blur of
    ``sigma`` plus the tie-break bias; contiguous float32 ``(B, H, W)``. Banded products, block-wise: 32
    outputs read only their ``32 + 2 r`` inputs; interior blocks share one sub-matrix (a batched product
    over a strided view, no copy), the first and last blocks use their own rows (the reflect padding)."""
    b, h, w = x.shape
    x = x.to(torch.float32).contiguous()
    for dim, n in ((1, h), (2, w)):
        kernel, mat = _taps(n, sigma, bias_sigma, str(x.device))
        r = (kernel.numel() - 1) // 2
        bk = max(_BLUR_BLOCK, r)
        m = (n - r) // bk - 1  # interior blocks 1..m read inputs [i bk - r, (i + 1) bk + r)
        if m < 2:
            x = torch.matmul(mat, x) if dim == 1 else torch.matmul(x, mat.T)
            continue
        e0, out = (m + 1) * bk, torch.empty_like(x)
        kern = mat[bk : 2 * bk, bk - r : 2 * bk + r]
        for o, a, e in ((0, 0, bk), (e0, e0 - r, n)):  # first and last blocks
            part = mat[o:e, a : min(e + r, n)]
            segment = x.narrow(dim, a, part.shape[1])
            out.narrow(dim, o, e - o).copy_(part @ segment if dim == 1 else segment @ part.T)
        if dim == 1:  # (B, H, W): rows
            for i in range(b):
                view = x[i].as_strided(
                    (m, bk + 2 * r, w), (bk * w, w, 1), x[i].storage_offset() + (bk - r) * w
                )
                torch.bmm(kern.expand(m, bk, bk + 2 * r), view, out=out[i, bk:e0].view(m, bk, w))
        else:  # (B H, W): columns
            x2, o2 = x.view(b * h, w), out.view(b * h, w)
            view = x2.as_strided((m, b * h, bk + 2 * r), (bk, w, 1), x2.storage_offset() + bk - r)
            o2[:, bk:e0].view(b * h, m, bk).copy_(torch.bmm(view, kern.T.expand(m, -1, -1)).permute(1, 0, 2))
        x = out
    return x


def _running_max(x: torch.Tensor, radius: int) -> torch.Tensor:
    """Exact running max over ``[i - radius, i + radius]`` along the last dim (nothing beyond the ends), by
    doubling spans (``log2(2 radius + 1)`` elementwise maxima); same shape as ``x``."""
    size, n, span = 2 * radius + 1, x.shape[-1], 1
    m = F.pad(x, (radius, radius), value=-math.inf)
    while 2 * span <= size:
        m = torch.maximum(m[..., :-span], m[..., span:])
        span *= 2
    return torch.maximum(m[..., :n], m[..., size - span : size - span + n])  # two spans cover a window


def _blur_at(
    m: torch.Tensor, bi: torch.Tensor, yi: torch.Tensor, xi: torch.Tensor, sigma: float
) -> torch.Tensor:
    """``_blur(m, sigma)`` of ``m (B, H, W)`` at the pixels ``(bi, yi, xi)`` only (index tensors of one shape,
    returned too): ``K x K`` weighted sums of reflect-indexed samples (``K = 1``, the values, for sigma 0)."""
    taps, idx = [_taps(n, sigma, 0.0, str(m.device))[0] for n in m.shape[1:]], []
    for i, kern, n in zip((yi, xi), taps, m.shape[1:], strict=True):
        j = (i[..., None] + torch.arange(kern.numel(), device=m.device) - kern.numel() // 2).abs()
        idx.append(torch.where(j > n - 1, 2 * (n - 1) - j, j))
    patch = m[bi[..., None, None], idx[0][..., :, None], idx[1][..., None, :]].to(torch.float32)
    return torch.einsum("...ij,i,j->...", patch, *taps)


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
    """Top-k grasps per image from predicted (or target) maps, batched over images, with no host sync.

    Optional Gaussian smoothing of q, cos, sin and width (``smooth_sigma`` px, truncated at 4 sigma, reflect
    padding; 0 disables), never of the angle. Peaks: pixels whose rank is the maximum of their
    ``(2 min_distance + 1)^2`` window (max-pool NMS) with smoothed ``q >= threshold``; the ``k`` with the
    highest smoothed q (the score) per image. Plateaus and exact ties, one rule: rank = smoothed q + 2^-10 x
    a blur of q of sigma ``min_distance`` (in the same separable blur when smoothing): largest mid-plateau,
    it moves a real peak by ~1e-3 px; exactly equal ranks within ``min_distance`` keep the lowest flat
    index. Candidates: the ``4 k + 16`` best maxima of ``(min_distance + 1)^2`` cells (one max-pool; a
    cell holds at most one peak) that equal their window maximum.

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
        score (equal scores by flat index); rows beyond the peaks found are all zero.
    """
    q = maps["q"][:, 0].to(torch.float32)
    (b, h, w), dev = q.shape, q.device
    k, r, sigma = int(k), max(int(min_distance), 0), max(float(smooth_sigma), 0.0)
    out = torch.zeros(b, k, 6, dtype=torch.float32, device=dev)
    if k <= 0 or h * w == 0 or b == 0:
        return out
    rank = _blur(q, sigma, float(r)) if sigma else q + _TIE_BIAS * _blur(q, float(r))
    cells = F.max_pool2d(rank[:, None], r + 1, r + 1, ceil_mode=True, return_indices=True)
    cell_rank, cell_idx = (t.reshape(b, -1) for t in cells)  # (B, cells)
    rows = cell_idx[:, :, None] // w + torch.arange(-r, r + 1, device=dev)  # (B, cells, 2r + 1)
    at_rows = (rows.clamp(0, h - 1) * w + (cell_idx % w)[:, :, None]).view(b, -1)
    above = _running_max(rank, r).view(b, -1).gather(1, at_rows).view(rows.shape)
    peak = cell_rank >= torch.where((rows >= 0) & (rows < h), above, -math.inf).amax(2)
    cand_rank, pick = torch.where(peak, cell_rank, -math.inf).topk(min(4 * k + 16, peak.shape[1]), dim=1)
    idx = cell_idx.gather(1, pick)  # (B, C) flat pixel index, by descending rank
    y, x = idx // w, idx % w
    near = ((y[:, :, None] - y[:, None, :]).abs() <= r) & ((x[:, :, None] - x[:, None, :]).abs() <= r)
    tie = near & (cand_rank[:, :, None] == cand_rank[:, None, :]) & (idx[:, None, :] < idx[:, :, None])
    bi = torch.arange(b, device=dev)[:, None].expand_as(idx)
    score = _blur_at(q, bi, y, x, sigma)
    alive = torch.isfinite(cand_rank) & ~tie.any(2) & (score >= threshold)
    order = idx.argsort(dim=1, stable=True)  # by score descending, then flat index
    by_score = torch.where(alive, score, -math.inf).gather(1, order)
    order = order.gather(1, by_score.argsort(dim=1, descending=True, stable=True))
    bi, y, x, score, alive = (t.gather(1, order[:, :k]) for t in (bi, y, x, score, alive))
    cos, sin, width = (_blur_at(maps[key][:, 0], bi, y, x, sigma) for key in ("cos", "sin", "width"))
    length = width.clamp_min(0.0) * max_width_px
    angle = wrap_angle(0.5 * torch.atan2(sin, cos))
    grasps = torch.stack([x.float(), y.float(), angle, length, length * jaw_ratio, score], -1)
    out[:, : y.shape[1]] = torch.where(alive[..., None], grasps, 0.0)
    return out
