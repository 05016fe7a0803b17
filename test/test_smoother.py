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


# ---------------------------------------------------------------------- through the Pipeline
from biomech_ekf.evaluation import TimeSeries, series_from_estimates  # noqa: E402
from biomech_ekf.measurements import MarkerFrame  # noqa: E402
from biomech_ekf.observation.measurement_model import MeasurementModel  # noqa: E402
from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant  # noqa: E402
from biomech_ekf.pipeline.smoothing import FixedIntervalSmoother, fixed_lag_filter_config  # noqa: E402


def _run(model, frames, config, checkpoint_steps=256, between=None):
    """The pipeline over ``frames`` (markers only) with a fixed-interval smoother: (filtered, smoothed, smoother)."""
    pipeline = Pipeline(model, config)
    smoother = FixedIntervalSmoother(pipeline, checkpoint_steps=checkpoint_steps)
    filtered = []
    for k, frame in enumerate(frames):
        if between is not None:
            between(k, pipeline)
        filtered += pipeline.push(frame, frame.stamp_s)
    filtered += pipeline.flush()
    return filtered, smoother.smoothed(), smoother


def _rotating_frames(model: BodyModel, seconds: float, seed: int = 0) -> tuple[list[MarkerFrame], TimeSeries]:
    """A rigid body whose middle root angle swings ±70° (the chart re-centres), markers at 100 Hz, 1 mm."""
    mm = MeasurementModel(model)
    rng = np.random.default_rng(seed)
    n = model.n
    t = np.arange(0.0, seconds, 0.01)
    w = 2 * np.pi * 0.4
    z = np.zeros((t.size, n))
    zd, zdd = np.zeros_like(z), np.zeros_like(z)
    r = [i for i, g in enumerate(model.coordinate_groups) if g == "root_rotation"]
    amplitude = np.array([0.6, 1.2, 0.8])
    phase = np.array([0.0, 0.0, 1.0])
    for k, j in enumerate(r):
        z[:, j] = amplitude[k] * np.sin(w * t + phase[k]) * np.clip(t / 1.0, 0, 1) ** 3
    z[:, 2] = 1.0
    zd = np.gradient(z, t, axis=0)
    zdd = np.gradient(zd, t, axis=0)
    labels = model.marker_labels
    frames = []
    for k in range(t.size):
        mm.update(z[k], zd[k], zdd[k])
        positions = mm.marker_positions() + rng.normal(0.0, 0.001, (len(labels), 3))
        frames.append(MarkerFrame(float(t[k]), labels, positions))
    truth = TimeSeries(t, model.coordinate_names, z, zd, zdd, np.zeros_like(z))
    return frames, truth


def _rms(series: TimeSeries, truth: TimeSeries, columns, quantity="position", mask=None) -> float:
    index = np.searchsorted(truth.times_s, series.times_s - 1e-9)
    error = getattr(series, quantity)[:, columns] - getattr(truth, quantity)[index][:, columns]
    if mask is not None:
        error = error[mask(series.times_s)]
    return float(np.sqrt(np.mean(error**2)))


def test_chart_recentring_is_smoothed_through(rigid_body_model: BodyModel) -> None:
    """The root chart re-centres many times (middle angle ±70°): the chart steps are transitions
    of the chain (G), and the smoothed published angles beat the filtered ones; ignoring the chart
    steps (G = I) would mix charts and be far off."""
    frames, truth = _rotating_frames(rigid_body_model, 6.0)
    config = PipelineConfig(variant=Variant.MARKERS, filter=FilterConfig(marker_std_m=0.001))
    filtered, smoothed, smoother = _run(rigid_body_model, frames, config, checkpoint_steps=50)
    assert smoother.stats.recentrings >= 3
    r = [i for i, g in enumerate(rigid_body_model.coordinate_groups) if g == "root_rotation"]
    late = lambda t: t > 1.5  # noqa: E731
    f_pos = _rms(series_from_estimates(filtered), truth, r, mask=late)
    s_pos = _rms(series_from_estimates(smoothed), truth, r, mask=late)
    f_acc = _rms(series_from_estimates(filtered), truth, r, "acceleration", late)
    s_acc = _rms(series_from_estimates(smoothed), truth, r, "acceleration", late)
    assert s_pos < 0.8 * f_pos and s_acc < 0.5 * f_acc, (f_pos, s_pos, f_acc, s_acc)
    # plain Euler angles (no chart; ±70° is still far from their pole): the same smoothed angles
    plain = PipelineConfig(
        variant=Variant.MARKERS, filter=FilterConfig(marker_std_m=0.001, root_chart_threshold_deg=0.0)
    )
    euler_filtered, euler, euler_smoother = _run(rigid_body_model, frames, plain, checkpoint_steps=50)
    assert euler_smoother.stats.recentrings == 0
    e_pos = _rms(series_from_estimates(euler), truth, r, mask=late)
    e_filtered = _rms(series_from_estimates(euler_filtered), truth, r, mask=late)
    # the charted filter is its own filter (its pass differs): the smoother gains as much on it
    assert s_pos / f_pos < 1.25 * e_pos / e_filtered, (s_pos, f_pos, e_pos, e_filtered)
    # a chain that ignores the re-centrings (a state in the new chart differenced with a prior in
    # the old one) is far off: the chart step is needed
    original = NodeRecorder.on_recentre
    try:
        NodeRecorder.on_recentre = lambda self, ekf, x, P: None  # type: ignore[method-assign]
        _, naive, _ = _run(rigid_body_model, frames, config, checkpoint_steps=50)
    finally:
        NodeRecorder.on_recentre = original  # type: ignore[method-assign]
    n_pos = _rms(series_from_estimates(naive), truth, r, mask=late)
    assert n_pos > 3.0 * s_pos, (n_pos, s_pos)


def test_segments_are_exact_and_memory_is_bounded(rigid_body_model: BodyModel) -> None:
    """Checkpoint segments (re-filtered, checked bit for bit) give exactly the one-segment result;
    what is kept grows with the recording only by the operation log and the checkpoints."""
    frames, _ = _rotating_frames(rigid_body_model, 4.0, seed=1)
    config = PipelineConfig(variant=Variant.MARKERS, filter=FilterConfig(marker_std_m=0.001))
    _, whole, one = _run(rigid_body_model, frames, config, checkpoint_steps=10**6)
    _, pieces, many = _run(rigid_body_model, frames, config, checkpoint_steps=40)
    assert one.stats.segments == 1 and many.stats.segments >= 9
    for a, b in zip(whole, pieces, strict=True):
        assert a.stamp_s == b.stamp_s
        np.testing.assert_allclose(b.position, a.position, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.acceleration, a.acceleration, rtol=0, atol=1e-6)
        np.testing.assert_allclose(b.position_std, a.position_std, rtol=1e-6)
    n3 = 3 * rigid_body_model.n
    node = 2 * n3 * n3 * 8  # prior + posterior covariance
    stats = many.stats
    # one segment: its steps (+ the chart steps in it) — not the recording
    assert stats.peak_segment_bytes < (40 + 10) * node * 1.2
    assert one.stats.peak_segment_bytes > 5 * stats.peak_segment_bytes
    per_frame = (stats.log_bytes + stats.checkpoint_bytes) / len(frames)
    assert per_frame < 0.5 * node, per_frame  # the log keeps the data, never a covariance per step


def test_resets_split_the_recording_into_pieces(rigid_body_model: BodyModel) -> None:
    """A reset ends a piece: what is smoothed before it does not depend on anything after it."""
    frames, _ = _rotating_frames(rigid_body_model, 4.0, seed=2)
    config = PipelineConfig(variant=Variant.MARKERS, filter=FilterConfig(marker_std_m=0.001))

    def reset_at_200(k: int, pipeline: Pipeline) -> None:
        if k == 200:
            pipeline.reset("test")

    _, smoothed, smoother = _run(rigid_body_model, frames, config, checkpoint_steps=64, between=reset_at_200)
    assert smoother.stats.pieces == 2
    _, first_part, _ = _run(rigid_body_model, frames[:200], config, checkpoint_steps=64)
    before = [e for e in smoothed if e.stamp_s < frames[200].stamp_s]
    assert len(before) == len(first_part)
    for a, b in zip(before, first_part, strict=True):
        np.testing.assert_allclose(a.position, b.position, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.acceleration, b.acceleration, rtol=0, atol=1e-9)
    assert smoothed[-1].stamp_s == frames[-1].stamp_s  # the second piece is published too


def test_fixed_lag_is_the_interval_smoother_of_the_pass_so_far(rigid_body_model: BodyModel) -> None:
    """smoothing.lag_s: the estimate of stamp t comes when the filter reaches t + lag, with stamp t,
    equal to the fixed-interval smoothing of the data up to t + lag by a filter whose jerk
    densities are × smoothing.lag_process_noise_scale."""
    frames, _ = _rotating_frames(rigid_body_model, 3.0, seed=3)
    lag = 0.05
    causal = FilterConfig(marker_std_m=0.001)
    config = PipelineConfig(variant=Variant.MARKERS, filter=causal, smoothing_lag_s=lag)
    pipeline = Pipeline(rigid_body_model, config)
    scale = config.smoothing_lag_process_noise_scale
    assert 0.0 < scale < 1.0
    forward = pipeline.ekf.config
    assert forward.jerk_psd_joint == causal.jerk_psd_joint * scale
    assert forward.jerk_psd_root_rotation == causal.jerk_psd_root_rotation * scale
    assert forward.jerk_psd_root_translation == causal.jerk_psd_root_translation * scale
    assert pipeline.config.filter is causal  # the user's settings stay as given
    released = {}
    for frame in frames:
        for estimate in pipeline.push(frame, frame.stamp_s):
            assert estimate.stamp_s <= frame.stamp_s - lag + 1e-9
            released[round(estimate.stamp_s, 6)] = (estimate, frame.stamp_s)
    tail = pipeline.flush()
    assert len(released) + len(tail) == len(frames)
    stamps = sorted(released)
    assert all(abs(released[s][1] - s - lag) < 0.011 for s in stamps)  # published ≈ lag late
    k = 150
    t = frames[k].stamp_s
    reference_config = PipelineConfig(variant=Variant.MARKERS, filter=fixed_lag_filter_config(causal, scale))
    _, interval, _ = _run(rigid_body_model, frames[: k + 6], reference_config)  # up to t + 50 ms
    lagged = released[round(t, 6)][0]
    reference = next(e for e in interval if abs(e.stamp_s - t) < 1e-9)
    np.testing.assert_allclose(lagged.position, reference.position, rtol=0, atol=1e-10)
    np.testing.assert_allclose(lagged.acceleration, reference.acceleration, rtol=0, atol=1e-7)
    np.testing.assert_allclose(lagged.velocity_std, reference.velocity_std, rtol=1e-8)


def test_gap_is_bridged_from_both_ends(full_body_model: BodyModel) -> None:
    """A 1 s gap of the left forearm's markers: the smoothed forearm angles inside the gap are
    better than the causal ones, and the truth lies within ±2 std of the smoothed estimate most of
    the time (inside the gap and outside)."""
    from biomech_ekf.bench.baselines import standard_pipeline
    from biomech_ekf.pipeline.smoothing import SmoothingConfig, smoothing_pipeline_config
    from biomech_ekf.simulation.session import SimulationConfig, simulate_session

    model = full_body_model
    session = simulate_session(
        model, SimulationConfig(duration_s=5.0, seed=4, include_cluster_markers=False, gaps=(("l_forearm", 2.5, 1.0),))
    )
    truth = session.marker_truth
    truth = TimeSeries(truth.times, session.coordinate_names, truth.z, truth.zd, truth.zdd, truth.tau)
    config = PipelineConfig(variant=Variant.MARKERS)
    causal, _, _ = _run(model, session.marker_frames, config)
    _, smoothed, _ = _run(model, session.marker_frames, smoothing_pipeline_config(config, model, SmoothingConfig()))
    gap = model.segment_coordinates("l_forearm")
    inside = lambda t: (t >= 2.5) & (t < 3.5)  # noqa: E731
    outside = lambda t: (t >= 0.5) & ((t < 2.5) | (t >= 4.0)) & (t < 4.5)  # noqa: E731
    s = series_from_estimates(smoothed)
    e_smooth = _rms(s, truth, gap, mask=inside)
    e_causal = _rms(series_from_estimates(causal), truth, gap, mask=inside)
    e_pipeline = _rms(standard_pipeline(model, session.marker_frames), truth, gap, mask=inside)
    # (against the pipeline's interpolation it depends on the gait phase the gap hits: the
    # benchmark's gap tables have the averages)
    assert e_smooth < 0.8 * e_causal and e_smooth < 1.25 * e_pipeline, (e_smooth, e_causal, e_pipeline)
    index = np.searchsorted(truth.times_s, s.times_s - 1e-9)
    std = np.array([e.position_std for e in smoothed])
    within = np.abs(s.position - truth.position[index]) <= 2.0 * std
    joints = [i for i, g in enumerate(model.coordinate_groups) if g == "joint"]
    assert 0.85 <= within[inside(s.times_s)][:, gap].mean() <= 1.0
    assert 0.85 <= within[outside(s.times_s)][:, joints].mean() <= 1.0


# ---------------------------------------------------------------------- what the smoothed std is made of
def test_smoothed_std_is_the_white_jerk_posterior(full_body_model: BodyModel) -> None:
    """All markers visible, the smoothed pass's error is its noise response (the same session without
    marker noise is within its std by far), and that response is the share of the reported variance
    the white-jerk posterior predicts for a smooth truth, ∫ H² ω²ᵏ / ∫ H ω²ᵏ with H = 1 / (1 + u⁶):
    5/6 for q, 1/2 for q̇ — and for τ, whose std leaves the observed coordinates' jerk out
    (smoothing.torque_std_observed_jerk false), all of it. (With the whole P, the old τ std, the
    share was 1/6, as for z̈: the prior's jerk above the smoother's bandwidth, which simulated gait
    does not have, made the τ variance ~6× the error's; docs/benchmarks.md, S1b.)"""
    from biomech_ekf.bench.smoothing import error_decomposition

    result = error_decomposition(full_body_model, seed=1, noise_m=0.001, duration_s=4.0)
    for quantity, share in (("position", 5 / 6), ("velocity", 1 / 2), ("effort", 1.0)):
        noise = float(np.median(result[quantity]["noise"]))
        assert abs(noise - share) < 0.25 * share, (quantity, noise)
        assert float(np.median(result[quantity]["bias"])) < 0.05
    assert float(np.max(result["effort"]["bias"])) < 0.05
    assert 0.9 <= result["cover"]["effort"] <= 0.99


def test_jerk_response_matches_monte_carlo() -> None:
    """The smoothed error's response to the observed coordinates' jerk (smoother.py: D⁺ forwards,
    D^s backwards through M) equals its sample covariance over trajectories driven by that jerk alone
    (initial state known, no measurement noise), one coordinate unobserved (decaying, no jerk
    followed) half-way."""
    from biomech_ekf.estimation.smoother import (
        JerkResponse,
        Node,
        PlantTransition,
        forward_jerk_response,
        smooth_piece_with_jerk_response,
    )

    rng = np.random.default_rng(3)
    n, dt, steps, trials = 2, 0.01, 60, 4000
    q = np.array([50.0, 80.0])
    r = 1e-6
    f = np.kron(transition_block(dt), np.eye(n))
    Q = np.zeros((3 * n, 3 * n))
    for a in range(3):
        for b in range(3):
            Q[a * n : (a + 1) * n, b * n : (b + 1) * n] = np.diag(jerk_noise_block(dt)[a, b] * q)
    x_true = np.zeros((trials, 3 * n))
    x_hat = np.zeros((trials, 3 * n))
    P = np.diag(np.full(3 * n, 1e-3))
    nodes = [Node(0.0, np.zeros(3 * n), P.copy())]
    estimates, truths = [x_hat.copy()], [x_true.copy()]
    for k in range(1, steps):
        unobserved = 20 <= k < 40  # coordinate 1: no marker, its rates decay, its jerk not followed
        decay = np.ones(3 * n)
        if unobserved:
            decay[[n + 1, 2 * n + 1]] = math.exp(-dt / 0.3)
        A = decay[:, None] * f
        P_prior = A @ P @ A.T + np.outer(decay, decay) * Q
        followed = np.outer(decay, decay) * Q
        if unobserved:
            followed[1::n, :] = 0.0
            followed[:, 1::n] = 0.0
        w = rng.multivariate_normal(np.zeros(3 * n), followed + 1e-30 * np.eye(3 * n), size=trials)
        x_true = x_true @ A.T + w
        x_prior = x_hat @ A.T
        H = np.eye(3 * n)[[0]] if unobserved else np.eye(3 * n)[:n]
        S = H @ P_prior @ H.T + r * np.eye(H.shape[0])
        K = P_prior @ H.T @ np.linalg.inv(S)
        x_hat = x_prior + (x_true @ H.T - x_prior @ H.T) @ K.T
        P = (np.eye(3 * n) - K @ H) @ P_prior
        P = 0.5 * (P + P.T)
        transition = PlantTransition(dt, None if not unobserved else decay)
        nodes.append(Node(k * dt, np.zeros(3 * n), P.copy(), transition, np.zeros(3 * n), P_prior))
        estimates.append(x_hat.copy())
        truths.append(x_true.copy())
    D = forward_jerk_response(nodes, np.zeros((3 * n, 3 * n)))
    smoothed = estimates[-1]
    errors = {steps - 1: smoothed - truths[-1]}
    responses = {}
    for k, _, _, response in smooth_piece_with_jerk_response(nodes, D, JerkResponse.at_end(D[-1])):
        responses[k] = response.smoothed
        if k < steps - 1:
            J = nodes[k].P @ nodes[k + 1].transition.left(np.eye(3 * n)).T @ np.linalg.inv(nodes[k + 1].P_prior)
            smoothed = estimates[k] + (smoothed - estimates[k] @ nodes[k + 1].transition.left(np.eye(3 * n)).T) @ J.T
            errors[k] = smoothed - truths[k]
    for k in (5, 30, 45, 58):
        sample = np.cov(errors[k].T)
        assert np.allclose(np.diagonal(responses[k]), np.diagonal(sample), rtol=0.1, atol=1e-14), k
        assert np.all(np.diagonal(responses[k]) <= np.diagonal(nodes[k].P) * 1.0 + 1e-18)


def test_transitions_multiply_from_the_right_as_their_matrix() -> None:
    """``right(M) = M A`` for the plant (with a decay) and chart steps, A from ``left(I)``."""
    from biomech_ekf.estimation.smoother import ChartTransition, PlantTransition

    rng = np.random.default_rng(0)
    n = 4
    decay = np.ones(3 * n)
    decay[[n + 2, 2 * n + 2]] = 0.9
    G = rng.normal(size=(9, 9))
    indices = np.array([0, 1, 2, n, n + 1, n + 2, 2 * n, 2 * n + 1, 2 * n + 2])
    M = rng.normal(size=(5, 3 * n))
    for transition in (PlantTransition(0.01, decay), ChartTransition(((indices, G),))):
        A = transition.left(np.eye(3 * n))
        assert np.allclose(transition.right(M), M @ A)


def test_fixed_lag_with_imus_keeps_the_causal_root_in_a_total_marker_gap(rigid_body_model: BodyModel) -> None:
    """The fixed lag's forward filter (densities × smoothing.lag_process_noise_scale) takes the
    causal filter's root densities back while no update has used a marker, as the smoothed pass
    does (smoothing.marker_gap_causal_root): the IMUs alone carry the root there (BROAD 15's 10 s
    gap, full variant, lag 50 ms: 0.50° with the stiffer root, 0.37° with the causal one, the causal
    filter 0.36°). Markers only, nothing carries the root: no such weights."""
    from biomech_ekf.model.body_model import GROUP_JOINT

    scale = 0.3
    full = Pipeline(rigid_body_model, PipelineConfig(variant=Variant.FULL, smoothing_lag_s=0.05))
    weights = np.asarray(full.ekf.config.marker_gap_jerk_weights)
    root = np.asarray(rigid_body_model.coordinate_groups) != GROUP_JOINT
    assert root.all() and np.allclose(weights, 1.0 / scale)
    assert full.ekf.config.jerk_psd_root_rotation == pytest.approx(FilterConfig().jerk_psd_root_rotation * scale)
    markers = Pipeline(rigid_body_model, PipelineConfig(variant=Variant.MARKERS, smoothing_lag_s=0.05))
    assert getattr(markers.ekf.config, "marker_gap_jerk_weights", None) is None
