"""The compiled update kernels (estimation/kernels.py) against the numpy algebra they replace."""

from __future__ import annotations

import numpy as np
import pytest

from biomech_ekf.estimation.kernels import (
    add_diagonal_blocks,
    block_nis,
    marker_innovation_covariances,
    subtract_symmetrised,
)


def _spd(rng: np.random.Generator, count: int, d: int) -> np.ndarray:
    A = rng.normal(size=(count, d, d))
    return A @ A.transpose(0, 2, 1) + 0.1 * np.eye(d)


@pytest.mark.parametrize("d", [3, 6])
def test_block_nis_equals_the_solved_quadratic_form(d: int) -> None:
    rng = np.random.default_rng(d)
    S = _spd(rng, 13, d)
    y = rng.normal(size=(13, d))
    expected = np.einsum("ki,ki->k", y, np.linalg.solve(S, y[..., None])[..., 0])
    np.testing.assert_allclose(block_nis(S, y), expected, rtol=1e-12)


def test_block_nis_is_nan_for_a_block_that_is_not_positive_definite_or_holds_a_nan() -> None:
    rng = np.random.default_rng(1)
    S = _spd(rng, 4, 3)
    S[1] = np.diag([1.0, -1.0, 1.0])  # indefinite
    S[2, 0, 0] = np.nan
    nis = block_nis(S, rng.normal(size=(4, 3)))
    assert np.isfinite(nis[[0, 3]]).all() and np.isnan(nis[[1, 2]]).all()


def test_add_diagonal_blocks_adds_in_place_and_returns_the_blocks() -> None:
    rng = np.random.default_rng(2)
    count, d = 5, 6
    S = rng.normal(size=(count * d, count * d))
    noise = _spd(rng, count, d)
    expected = S.copy()
    for k in range(count):
        expected[k * d : (k + 1) * d, k * d : (k + 1) * d] += noise[k]
    blocks = add_diagonal_blocks(S, noise)
    np.testing.assert_array_equal(S, expected)
    for k in range(count):
        np.testing.assert_array_equal(blocks[k], expected[k * d : (k + 1) * d, k * d : (k + 1) * d])


def test_marker_innovation_covariances_equal_h_p_ht_plus_the_variance() -> None:
    rng = np.random.default_rng(3)
    n = 34
    A = rng.normal(size=(n, n))
    P = A @ A.T
    H = rng.normal(size=(47, 3, n))
    variance = rng.uniform(1e-6, 1e-4, 47)
    HP = np.ascontiguousarray(H @ P)
    expected = HP @ H.transpose(0, 2, 1) + variance[:, None, None] * np.eye(3)
    np.testing.assert_allclose(marker_innovation_covariances(HP, H, variance), expected, rtol=1e-12, atol=1e-12)


def test_subtract_symmetrised_equals_the_numpy_form_and_refuses_what_it_must() -> None:
    rng = np.random.default_rng(4)
    m = 102
    A = rng.normal(size=(m, m))
    P = A @ A.T + m * np.eye(m)
    dP = 0.1 * rng.normal(size=(m, m))
    posterior, usable = subtract_symmetrised(P, dP)
    np.testing.assert_array_equal(posterior, 0.5 * ((P - dP) + (P - dP).T))
    assert usable
    for broken in (np.nan, np.inf):
        bad = dP.copy()
        bad[3, 7] = broken
        assert not subtract_symmetrised(P, bad)[1]
    negative = dP.copy()
    negative[5, 5] = P[5, 5] + 1.0  # a variance below zero
    assert not subtract_symmetrised(P, negative)[1]
