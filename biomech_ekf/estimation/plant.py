"""Constant-acceleration plant driven by white jerk, for n coordinates at once.

Per coordinate, state ``[z, ż, z̈]`` and step ``dt``::

    f(dt) = [[1, dt, dt²/2],        Q₁(dt) = [[dt⁵/20, dt⁴/8, dt³/6],
             [0,  1, dt   ],                  [dt⁴/8,  dt³/3, dt²/2],
             [0,  0, 1    ]]                  [dt³/6,  dt²/2, dt   ]]

and ``Q = Q₁ ⊗ diag(q_c)`` with ``q_c`` the jerk power spectral density of each coordinate
((unit/s³)²/Hz). The full state is ordered ``[z (n), ż (n), z̈ (n)]``, so ``F = f ⊗ I_n`` and
``F P Fᵀ`` is computed on the 3×3 grid of n×n blocks, never as a dense 3n×3n product.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import types

#: P and q_c, C-contiguous (read-only accepted); the signature compiles (or loads from cache) at import
_READ_ONLY_C1, _READ_ONLY_C2 = (types.Array(types.float64, dims, "C", readonly=True) for dims in (1, 2))


def transition_block(dt_s: float) -> np.ndarray:
    """The 3×3 per-coordinate transition f(dt)."""
    return np.array([[1.0, dt_s, 0.5 * dt_s * dt_s], [0.0, 1.0, dt_s], [0.0, 0.0, 1.0]])


def jerk_noise_block(dt_s: float) -> np.ndarray:
    """The 3×3 per-coordinate process noise Q₁(dt) for unit jerk spectral density."""
    d2 = dt_s * dt_s
    d3 = d2 * dt_s
    return np.array(
        [
            [d3 * d2 / 20.0, d2 * d2 / 8.0, d3 / 6.0],
            [d2 * d2 / 8.0, d3 / 3.0, d2 / 2.0],
            [d3 / 6.0, d2 / 2.0, dt_s],
        ]
    )


class ConstantAccelerationPlant:
    """Prediction of state and covariance for n coordinates with jerk densities ``q_c``."""

    def __init__(self, jerk_psd: np.ndarray) -> None:
        self.jerk_psd = np.asarray(jerk_psd, dtype=float)
        self.n = self.jerk_psd.size

    def predict_state(self, x: np.ndarray, dt_s: float) -> np.ndarray:
        """x⁻ = F x, for a state (3n,) or for every column of a (3n, k) array."""
        return (transition_block(dt_s) @ x.reshape(3, -1)).reshape(x.shape)

    def predict_covariance(self, P: np.ndarray, dt_s: float) -> np.ndarray:
        """P⁻ = F P Fᵀ + Q, blockwise (:func:`predict_covariance`)."""
        psd = np.ascontiguousarray(self.jerk_psd, dtype=float)
        return predict_covariance(np.ascontiguousarray(P, dtype=float), float(dt_s), psd)


@numba.njit(
    types.float64[:, ::1](_READ_ONLY_C2, types.float64, _READ_ONLY_C1),
    cache=True,
    nogil=True,
)
def predict_covariance(P: np.ndarray, dt_s: float, jerk_psd: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """``P⁻ = F P Fᵀ + Q`` for ``F = f(dt) ⊗ I_n``, ``Q = Q₁(dt) ⊗ diag(q_c)`` (the module docstring).

    With ``f`` upper triangular (1, dt, dt²/2 / 1, dt / 1), ``F P`` is two axpy's on P's block rows
    (``P₀ + dt P₁ + dt²/2 P₂``, ``P₁ + dt P₂``) and ``(F P) Fᵀ`` the same on its block columns, stored
    transposed (``F (F P)ᵀ``, the rounding of the block-row form for a symmetric P); Q goes on the 9
    block diagonals. One compiled pass (a 102-state update: ~10 µs, against ~50 µs for the six
    numpy passes it replaces; docs/benchmarks.md, section 5).
    """
    m = P.shape[0]
    n = m // 3
    half = 0.5 * dt_s * dt_s
    rows = np.empty_like(P)  # F P
    for i in range(n):
        for j in range(m):
            a, b, c = P[i, j], P[n + i, j], P[2 * n + i, j]
            rows[i, j] = a + (dt_s * b + half * c)
            rows[n + i, j] = b + dt_s * c
            rows[2 * n + i, j] = c
    predicted = np.empty_like(P)  # F (F P)ᵀ
    for i in range(m):
        for j in range(n):
            a, b, c = rows[i, j], rows[i, n + j], rows[i, 2 * n + j]
            predicted[j, i] = a + (dt_s * b + half * c)
            predicted[n + j, i] = b + dt_s * c
            predicted[2 * n + j, i] = c
    d2 = dt_s * dt_s
    d3 = d2 * dt_s
    block = ((d3 * d2 / 20.0, d2 * d2 / 8.0, d3 / 6.0), (d2 * d2 / 8.0, d3 / 3.0, d2 / 2.0), (d3 / 6.0, d2 / 2.0, dt_s))
    for a in range(3):
        for b in range(3):
            q = block[a][b]
            for k in range(n):
                predicted[a * n + k, b * n + k] += q * jerk_psd[k]
    return predicted
