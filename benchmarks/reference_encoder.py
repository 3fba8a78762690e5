"""The per-pixel part of the Gaussian / rectangle encoder as it was before the exponent-keyed scatter
(`effgrasp.representation._rasterise`): every covered pixel of every grasp exponentiated, rounded to 2^-24 and
keyed by that rounded q, so that grasps whose rounded q tie go to the last one.  Kept, unchanged, as the
reference that ``benchmarks/bench_data.py`` times the encoder against and that ``tests/test_representation.py``
compares it with; the spans come from the same `effgrasp.representation.span_table`."""

from __future__ import annotations

import numpy as np
import torch

from effgrasp.representation import Q_SCALE, cached_arange, empty_maps, span_table


def reference_rasterise(polygons, shape: tuple[int, int], kind: str = "gaussian", T: float = 16.0,
                        sigma: str = "pixels", max_width_px: float = 150.0) -> dict[str, torch.Tensor]:
    """``dict(q, cos, sin, width)`` of ``(H, W)`` float32 tensors, as the encoder computed them before."""
    h, w = int(shape[0]), int(shape[1])
    table = span_table(polygons, shape, kind, T, sigma)
    if table is None:
        return empty_maps((h, w))
    counts, total, n_span = table.counts, table.total, len(table.counts)
    span = np.repeat(cached_arange(n_span + 1)[1:], counts)  # (P,) 1-based span id of each pixel
    off = np.zeros(n_span + 1, dtype=np.int64)
    off[1:] = table.ys * w + table.x_lo - table.start
    flat = off[span]
    flat += cached_arange(total)
    if kind == "gaussian":
        phi = np.zeros(n_span + 1)
        phi[1:] = table.start - table.x_lo + table.cx + table.tau  # dx - tau = j - phi[span]
        neg_a = np.zeros(n_span + 1, dtype=np.float32)
        neg_a[1:] = -table.a
        neg_kappa = np.zeros(n_span + 1, dtype=np.float32)
        neg_kappa[1:] = -table.kappa
        qv = (cached_arange(total, np.float64) - phi[span]).astype(np.float32)
        qv *= qv
        qv *= neg_a[span]
        qv += neg_kappa[span]
        np.exp(qv, out=qv)
        qv *= np.float32(Q_SCALE)
        np.rint(qv, out=qv)
        key = qv.astype(np.int64)
        key <<= 32
        key += span
    else:
        key = span + (int(Q_SCALE) << 32)
    best = np.zeros(h * w, dtype=np.int64)
    torch.from_numpy(best).scatter_reduce_(0, torch.from_numpy(flat), torch.from_numpy(key), reduce="amax")
    covered = np.flatnonzero(best)
    owner_grasp = table.grasp[(best[covered] & 0xFFFFFFFF) - 1]
    per_pixel = {
        "q": (best[covered] >> 32).astype(np.float32) * np.float32(1.0 / Q_SCALE),
        "cos": np.cos(2 * table.angle).astype(np.float32)[owner_grasp],
        "sin": np.sin(2 * table.angle).astype(np.float32)[owner_grasp],
        "width": np.clip(table.length / max_width_px, 0.0, 1.0).astype(np.float32)[owner_grasp],
    }
    maps = {}
    for name, values in per_pixel.items():
        flat_map = np.zeros(h * w, dtype=np.float32)
        flat_map[covered] = values
        maps[name] = torch.from_numpy(flat_map.reshape(h, w))
    return maps
