"""The RTS smoother over the EKF pass (biomech_ekf/estimation/smoother.py, pipeline/smoothing.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from biomech_ekf.estimation.ekf import FilterConfig, MotionEKF
from biomech_ekf.estimation.plant import jerk_noise_block, transition_block
from biomech_ekf.estimation.smoother import NodeRecorder, smooth_piece
from biomech_ekf.model.body_model import BodyModel


# ---------------------------------------------------------------------- linear model: textbook RTS
def _textbook_rts(xs, Ps, x_priors, P_priors, As):
    """Rauch–Tung–Striebel with explicit inverses: xs[k], Ps[k] filtered; priors and A of step k→k+1."""
    N = len(xs)
    x_s, P_s = [None] * N, [None] * N
    x_s[-1], P_s[-1] = xs[-1], Ps[-1]
    for k in range(N - 2, -1, -1):
        G = Ps[k] @ As[k].T @ np.linalg.inv(P_priors[k])
        x_s[k] = xs[k] + G @ (x_s[k + 1] - x_priors[k])
        P_s[k] = Ps[k] + G @ (P_s[k + 1] - P_priors[k]) @ G.T
    return x_s, P_s


@pytest.mark.parametrize("decay", [False, True], ids=["plain", "unobserved-decay"])
def test_linear_model_equals_textbook_rts(rigid_body_model: BodyModel, decay: bool) -> None:
    """MotionEKF's own predict (plant, adaptive-noise plant state, decay, observer hooks) with
    linear updates: the recorded chain smoothed equals the textbook RTS on the same model."""
    config = FilterConfig(
        root_chart_threshold_deg=0.0,  # plain Euler angles: no chart steps in this test
        unobserved_after_s=0.0 if decay else 1e9,
        unobserved_decay_s=0.05,
    )
    ekf = MotionEKF(rigid_body_model, config)
    recorder = NodeRecorder()
    ekf.observer = recorder
    n = ekf.n
    rng = np.random.default_rng(3)
    H = rng.normal(size=(4, 3 * n))  # a linear sensor on z, ż and z̈
    R = np.diag(rng.uniform(0.01, 0.1, 4) ** 2)
    q = config.jerk_psd(rigid_body_model)
    ekf.initialise(0.0, rng.normal(0.0, 0.1, n))
    xs, Ps, x_priors, P_priors, As = [ekf.x.copy()], [ekf.P.copy()], [], [], []
    t = 0.0
    for k in range(60):
        dt = 0.004 + 0.003 * (k % 3)  # uneven steps, as markers + IMUs give
        t += dt
        # the textbook model
        F = np.kron(transition_block(dt), np.eye(n))
        Q = np.kron(jerk_noise_block(dt), np.diag(q))
        # with unobserved_after_s = 0 every coordinate is unobserved from the second step on (no
        # update went through _apply, which tracks the information)
        factor = math.exp(-dt / 0.05) if decay and k > 0 else 1.0
        D = np.diag(np.r_[np.ones(n), np.full(2 * n, factor)])
        A = D @ F
        x_prior = A @ xs[-1]
        P_prior = D @ (F @ Ps[-1] @ F.T + Q) @ D
        ekf.predict(t)
        np.testing.assert_allclose(ekf.x, x_prior, rtol=1e-12, atol=1e-14)
        # a linear Kalman update, by hand on both
        y = rng.normal(size=4)
        S = H @ P_prior @ H.T + R
        K = P_prior @ H.T @ np.linalg.inv(S)
        x_post = x_prior + K @ (y - H @ x_prior)
        P_post = (np.eye(3 * n) - K @ H) @ P_prior
        P_post = 0.5 * (P_post + P_post.T)
        ekf.x, ekf.P = x_post.copy(), P_post.copy()
        xs.append(x_post)
        Ps.append(P_post)
        x_priors.append(x_prior)
        P_priors.append(P_prior)
        As.append(A)
    recorder.sync(ekf)
    nodes = recorder.nodes
    assert len(nodes) == len(xs)
    smoothed = {k: (x, P) for k, x, P in smooth_piece(nodes)}
    x_ref, P_ref = _textbook_rts(xs, Ps, x_priors, P_priors, As)
    for k in range(len(xs)):
        scale = np.sqrt(np.diag(P_ref[k]))
        np.testing.assert_allclose((smoothed[k][0] - x_ref[k]) / scale, 0.0, atol=1e-9)
        np.testing.assert_allclose(
            smoothed[k][1] / np.outer(scale, scale), P_ref[k] / np.outer(scale, scale), atol=1e-9
        )
    # and smoothing did something: no variance above the filtered one, less in total
    assert np.all(np.diag(smoothed[30][1]) <= np.diag(Ps[30]) + 1e-15)
    assert np.trace(smoothed[30][1]) < np.trace(Ps[30])
