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
        n = self.n
        rows = np.arange(n)
        # Flat indices of the 9 diagonals (one per block of the 3×3 grid) of a 3n×3n matrix.
        block_row, block_col = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
        self._diag_index = ((block_row.reshape(9, 1) * n + rows) * (3 * n) + block_col.reshape(9, 1) * n + rows).ravel()

    def predict_state(self, x: np.ndarray, dt_s: float) -> np.ndarray:
        """x⁻ = F x."""
        return (transition_block(dt_s) @ x.reshape(3, self.n)).ravel()

    def predict_covariance(self, P: np.ndarray, dt_s: float) -> np.ndarray:
        """P⁻ = F P Fᵀ + Q, blockwise.

        With ``f`` upper triangular (1, dt, dt²/2 / 1, dt / 1), ``F P`` is three axpy's on the
        block rows and ``(F P) Fᵀ`` three on the block columns: ~6 passes over P, no products.
        """
        n = self.n
        half = 0.5 * dt_s * dt_s
        # In place on one copy, each block updated before the blocks it reads are.
        predicted = P.copy()
        predicted[:n] += dt_s * predicted[n : 2 * n] + half * predicted[2 * n :]  # rows: P₀ + dt P₁ + dt²/2 P₂
        predicted[n : 2 * n] += dt_s * predicted[2 * n :]  # P₁ + dt P₂
        predicted[:, :n] += dt_s * predicted[:, n : 2 * n] + half * predicted[:, 2 * n :]  # columns likewise
        predicted[:, n : 2 * n] += dt_s * predicted[:, 2 * n :]
        predicted.flat[self._diag_index] += np.outer(jerk_noise_block(dt_s).ravel(), self.jerk_psd).ravel()
        return predicted
