"""Host-independent arithmetic of the synthetic scenes (`effgrasp.synth`): products, lengths and
transcendental functions that give the same bits on every x86-64 host.

The same seed gives the same scene on every x86-64 host only if no step rounds by CPU: numpy's ``@`` and
``linalg.norm`` of a vector call OpenBLAS, whose kernels (chosen per CPU: Haswell / Zen, SkylakeX,
Sandybridge...) fuse and order the products differently, and numpy's sin / cos / arctan2 / power take
AVX-512 code paths that differ from the others in the last bit (numpy issue 23523).  A last-bit difference
in an object's starting pose grows through the physics.  So the generator multiplies with `matmul` and
`norm` (single IEEE products and sums in a fixed order) and takes its transcendental functions from
`math` (the C library, one per host image) through `cos_sin`, `atan2` and `power`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` for ``a (..., K)`` and ``b (K, M)`` → ``(..., M)`` or ``b (K,)`` → ``(...)``, summed over K
    in order, one IEEE multiply and add per term (never BLAS): the same bits on every host."""
    a, b = np.asarray(a), np.asarray(b)
    if b.ndim == 1:
        out = a[..., 0] * b[0]
        for k in range(1, b.shape[0]):
            out = out + a[..., k] * b[k]
        return out
    out = a[..., 0:1] * b[0]
    for k in range(1, b.shape[0]):
        out = out + a[..., k:k + 1] * b[k]
    return out


def norm(vector: np.ndarray) -> float:
    """Euclidean length of a vector (``math.fsum`` of the squares: correctly rounded, never BLAS)."""
    return math.sqrt(math.fsum(float(v) * float(v) for v in np.asarray(vector, dtype=np.float64).ravel()))


def _elementwise(function: Any, *arrays: np.ndarray) -> np.ndarray:
    """``function`` (a scalar ``math`` function) of each element of the broadcast ``arrays``, float64."""
    broadcast = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in arrays))
    flat = [a.ravel().tolist() for a in broadcast]
    return np.fromiter(map(function, *flat), np.float64, len(flat[0])).reshape(broadcast[0].shape)


def cos_sin(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(cos, sin)`` float64 of radians ``angles`` (any shape) from ``math``: the same bits on every host."""
    return _elementwise(math.cos, angles), _elementwise(math.sin, angles)


def atan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``arctan2(y, x)`` float64 radians elementwise from ``math`` (see `cos_sin`)."""
    return _elementwise(math.atan2, y, x)


def power(base: np.ndarray, exponent: float) -> np.ndarray:
    """``base ** exponent`` float64 elementwise from ``math`` (see `cos_sin`)."""
    return _elementwise(lambda value: math.pow(value, exponent), base)
