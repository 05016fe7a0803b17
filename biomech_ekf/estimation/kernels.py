"""Compiled (numba) kernels of the filter's update algebra: the small per-sensor blocks.

The dense products (``H P``, ``H P Hᵀ``, the Cholesky factor and its triangular solve) stay with
BLAS/LAPACK; what is compiled here are the steps around them that numpy does as many calls on
small blocks, each a few µs of call overhead (full body: 47 marker and 13 IMU blocks per step):

* :func:`block_nis`: the normalised innovation squared ``ν_k = y_kᵀ S_k⁻¹ y_k`` of each sensor's
  own block (a Cholesky factor per block, against numpy's batched LU solve: ~3 µs, not 40–60);
* :func:`add_diagonal_blocks`: ``S_kk += R_k`` on the block diagonal of an IMU update's S, and the
  blocks out for :func:`block_nis`;
* :func:`marker_innovation_covariances`: ``S_k = H_k (P H_kᵀ) + σ_k² I`` per marker;
* :func:`subtract_symmetrised`: the posterior ``P⁺ = ½ ((P − ΔP) + (P − ΔP)ᵀ)`` in one pass, with
  the checks that refuse it (a non-finite entry, a variance ≤ 0).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import types

#: Signatures are given, so the kernels compile (or load from numba's cache) at import, never at a
#: message; inputs are read-only arrays of any layout (any numpy array converts to one).
_IN1, _IN2, _IN3 = (types.Array(types.float64, dims, "A", readonly=True) for dims in (1, 2, 3))


@numba.njit(types.float64[::1](_IN3, _IN2), cache=True, nogil=True)
def block_nis(blocks: np.ndarray, residuals: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """``ν_k = y_kᵀ S_k⁻¹ y_k`` for blocks ``S`` (k, d, d) and residuals ``y`` (k, d), by the
    Cholesky factor of each block (``ν = |L⁻¹ y|²``). NaN where a block is not positive definite
    (or holds a NaN): the caller refuses the update."""
    count, d = blocks.shape[0], blocks.shape[1]
    nis = np.empty(count)
    L = np.empty((d, d))
    u = np.empty(d)
    for k in range(count):
        S = blocks[k]
        total = 0.0
        for j in range(d):
            pivot = S[j, j]
            for c in range(j):
                pivot -= L[j, c] * L[j, c]
            if not pivot > 0.0:
                total = math.nan
                break
            L[j, j] = math.sqrt(pivot)
            for i in range(j + 1, d):
                value = S[i, j]
                for c in range(j):
                    value -= L[i, c] * L[j, c]
                L[i, j] = value / L[j, j]
            value = residuals[k, j]
            for c in range(j):
                value -= L[j, c] * u[c]
            u[j] = value / L[j, j]
            total += u[j] * u[j]
        nis[k] = total
    return nis


@numba.njit(types.float64[:, :, ::1](types.float64[:, ::1], _IN3), cache=True, nogil=True)
def add_diagonal_blocks(S: np.ndarray, noise: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """``S_kk += R_k`` in place for the k = 0…s−1 diagonal blocks of size d (``noise`` (s, d, d));
    returns the blocks (s, d, d) after the addition."""
    count, d = noise.shape[0], noise.shape[1]
    blocks = np.empty((count, d, d))
    for k in range(count):
        first = k * d
        for i in range(d):
            for j in range(d):
                S[first + i, first + j] += noise[k, i, j]
                blocks[k, i, j] = S[first + i, first + j]
    return blocks


@numba.njit(types.float64[:, :, ::1](_IN3, _IN3, _IN1), cache=True, nogil=True)
def marker_innovation_covariances(
    HP: np.ndarray, H: np.ndarray, variance: np.ndarray
) -> np.ndarray:  # pragma: no cover - compiled
    """``S_k = (H_k P) H_kᵀ + σ_k² I`` (k, 3, 3) from ``H P`` and ``H`` (k, 3, n) and the markers'
    variances σ² (k,)."""
    count, rows, n = H.shape
    S = np.empty((count, rows, rows))
    for k in range(count):
        for i in range(rows):
            for j in range(rows):
                total = 0.0
                for c in range(n):
                    total += HP[k, i, c] * H[k, j, c]
                S[k, i, j] = total
            S[k, i, i] += variance[k]
    return S


@numba.njit(types.Tuple((types.float64[:, ::1], types.boolean))(_IN2, _IN2), cache=True, nogil=True)
def subtract_symmetrised(P: np.ndarray, dP: np.ndarray) -> tuple[np.ndarray, bool]:  # pragma: no cover - compiled
    """``(P⁺, usable)``: ``P⁺ = ½ ((P − ΔP) + (P − ΔP)ᵀ)`` (a new array), and False when an entry
    is not finite or a variance is not positive (the update is then refused)."""
    m = P.shape[0]
    out = np.empty((m, m))
    usable = True
    total = 0.0  # a NaN or an infinity anywhere makes the sum non-finite (no test per entry)
    for i in range(m):
        for j in range(i, m):
            value = 0.5 * ((P[i, j] - dP[i, j]) + (P[j, i] - dP[j, i]))
            out[i, j] = value
            out[j, i] = value
            total += value
        if not out[i, i] > 0.0:
            usable = False
    return out, usable and math.isfinite(total)
