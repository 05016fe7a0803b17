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

import numpy as np
from numpy.lib.stride_tricks import as_strided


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
        """x⁻ = F x."""
        return (transition_block(dt_s) @ x.reshape(3, self.n)).ravel()

    def predict_covariance(self, P: np.ndarray, dt_s: float) -> np.ndarray:
        """P⁻ = F P Fᵀ + Q, blockwise.

        With ``f`` upper triangular (1, dt, dt²/2 / 1, dt / 1), ``F P`` is three axpy's on the
        block rows; P being symmetric, ``F P Fᵀ = F (F P)ᵀ`` is three more on the block rows of
        the transpose (contiguous rows, no strided column passes); Q is added on a strided view
        of the 9 block diagonals. ~6 passes over P, no products.
        """
        n = self.n
        half = 0.5 * dt_s * dt_s
        # In place on one copy, each block updated before the blocks it reads are.
        rows = P.copy()
        rows[:n] += dt_s * rows[n : 2 * n] + half * rows[2 * n :]  # P₀ + dt P₁ + dt²/2 P₂
        rows[n : 2 * n] += dt_s * rows[2 * n :]  # P₁ + dt P₂
        predicted = rows.T.copy()  # (F P)ᵀ = P Fᵀ
        predicted[:n] += dt_s * predicted[n : 2 * n] + half * predicted[2 * n :]
        predicted[n : 2 * n] += dt_s * predicted[2 * n :]
        item = predicted.itemsize
        diagonals = as_strided(predicted, shape=(3, 3, n), strides=(3 * n * n * item, n * item, (3 * n + 1) * item))
        diagonals += jerk_noise_block(dt_s)[:, :, None] * self.jerk_psd
        return predicted
