"""The filter's algebra against the textbook dense formulas, and its handling of bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import block_diag

from biomech_ekf.errors import ConfigError
from biomech_ekf.estimation.ekf import FilterConfig, MotionEKF
from biomech_ekf.estimation.initialisation import solve_ik
from biomech_ekf.estimation.plant import ConstantAccelerationPlant, jerk_noise_block, transition_block
from biomech_ekf.measurements import ImuSample, MarkerFrame
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.observation.measurement_model import MeasurementModel
from biomech_ekf.pipeline import FilterState, Pipeline, PipelineConfig, Variant
from biomech_ekf.pipeline.time_alignment import AlignmentConfig, TimeAligner
from biomech_ekf.simulation.session import SimulationConfig, simulate_session


def _random_spd(rng: np.random.Generator, size: int) -> np.ndarray:
    A = rng.normal(size=(size, size))
    return A @ A.T + size * np.eye(size)


def test_blockwise_prediction_equals_dense_kronecker_form() -> None:
    rng = np.random.default_rng(0)
    n = 7
    psd = rng.uniform(1.0, 100.0, n)
    plant = ConstantAccelerationPlant(psd)
    P = _random_spd(rng, 3 * n)
    x = rng.normal(size=3 * n)
    dt = 0.0137
    F = np.kron(transition_block(dt), np.eye(n))
    Q = np.kron(jerk_noise_block(dt), np.diag(psd))
    np.testing.assert_allclose(plant.predict_covariance(P, dt), F @ P @ F.T + Q, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(plant.predict_state(x, dt), F @ x, rtol=1e-13)


def test_jerk_noise_is_the_integral_of_white_jerk() -> None:
    """Q₁(dt) = ∫₀^dt f(s) e₃ e₃ᵀ f(s)ᵀ ds (numerical quadrature)."""
    dt = 0.02
    s = np.linspace(0.0, dt, 20001)
    g = np.stack([s**2 / 2, s, np.ones_like(s)])  # f(s) e₃
    integrand = np.einsum("is,js->ijs", g, g)
    numeric = np.trapezoid(integrand, s, axis=2)
    np.testing.assert_allclose(jerk_noise_block(dt), numeric, rtol=1e-6)


def _initialised_ekf(model: BodyModel, rng: np.random.Generator) -> MotionEKF:
    # The textbook EKF over plain Euler angles and the markers alone (no chart, no posture prior).
    config = FilterConfig(
        marker_iterations=1, root_chart_threshold_deg=0.0, joint_chart_threshold_deg=0.0, posture_prior_std_rad=0.0
    )
    ekf = MotionEKF(model, config)
    margin = 0.2  # rad or m: keep the state inside the joint limits, which the filter enforces
    z = np.clip(rng.normal(0, 0.3, model.n), model.lower_limits + margin, model.upper_limits - margin)
    ekf.initialise(0.0, z)
    ekf.x[model.n :] = rng.normal(0, 1.0, 2 * model.n)
    ekf.P = _random_spd(rng, 3 * model.n) * 1e-3
    return ekf


def test_woodbury_marker_update_equals_the_dense_kalman_update(full_body_model: BodyModel) -> None:
    model = full_body_model
    rng = np.random.default_rng(1)
    ekf = _initialised_ekf(model, rng)
    n = model.n
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    indices = np.sort(rng.choice(len(model.markers), size=25, replace=False))
    mm = MeasurementModel(model)
    mm.update(x0[:n], x0[n : 2 * n], x0[2 * n :])
    rows = mm.placed_row[indices]
    measured = mm.marker_positions()[rows] + rng.normal(0, 0.002, (indices.size, 3))
    std = np.full(indices.size, 0.002)
    report = ekf.update_markers(indices, measured, std)
    assert report.used == indices.size and not report.gated

    H = np.zeros((3 * indices.size, 3 * n))
    H[:, :n] = mm.marker_jacobian()[rows].reshape(-1, n)
    R = np.eye(3 * indices.size) * 0.002**2
    y = (measured - mm.marker_positions()[rows]).ravel()
    S = H @ P0 @ H.T + R
    K = P0 @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(ekf.x, x0 + K @ y, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(ekf.P, P0 - K @ S @ K.T, rtol=1e-6, atol=1e-9)
    np.linalg.cholesky(ekf.P)  # still positive definite


def test_imu_update_equals_the_dense_kalman_update(full_body_model: BodyModel) -> None:
    model = full_body_model
    rng = np.random.default_rng(2)
    ekf = _initialised_ekf(model, rng)
    n = model.n
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    imus = np.array([0, 2, 7])
    mm = MeasurementModel(model)
    mm.update(x0[:n], x0[n : 2 * n], x0[2 * n :], imu_derivatives=True)
    h, H_z, H_zd, H_zdd = mm.imu_jacobians(imus, with_accel=True)
    measured = h + rng.normal(0, [0.01, 0.01, 0.01, 0.1, 0.1, 0.1], h.shape)
    covariance = np.array([np.diag([1e-4] * 3 + [1e-2] * 3)] * imus.size)
    report = ekf.update_imus(imus, measured[:, :3], measured[:, 3:], covariance)
    assert report.used == imus.size

    H = np.hstack([H_z.reshape(-1, n), H_zd.reshape(-1, n), H_zdd.reshape(-1, n)])
    # the accelerometer blocks with noise.accel_relative_std: + (κ |a − a_rest|)² I₃, a_rest = −A_sᵀ g
    gravity = np.asarray(model.pin_model.gravity.linear)
    dynamic = measured[:, 3:] + np.einsum("sji,j->si", mm.imu_orientations()[imus], gravity)
    relative = (ekf.config.accel_relative_std**2 * np.sum(dynamic**2, axis=1))[:, None, None] * np.eye(3)
    blocks = covariance.copy()
    blocks[:, 3:, 3:] += relative
    assert ekf.config.accel_relative_std > 0.0 and relative.max() > 0.0  # the default's term is in
    R = block_diag(*blocks)
    S = H @ P0 @ H.T + R
    K = P0 @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(ekf.x, x0 + K @ (measured - h).ravel(), rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(ekf.P, P0 - K @ S @ K.T, rtol=1e-6, atol=1e-9)


def test_iterated_marker_update_converges_where_one_linearisation_does_not(full_body_model: BodyModel) -> None:
    """A large correction (re-acquisition after a gap): relinearising lands on the true pose."""
    model = full_body_model
    rng = np.random.default_rng(8)
    mm = MeasurementModel(model)
    z_true = np.clip(rng.normal(0, 0.2, model.n), model.lower_limits + 0.3, model.upper_limits - 0.3)
    mm.update(z_true, np.zeros(model.n), np.zeros(model.n))
    indices = mm.placed_marker_indices
    measured = mm.marker_positions()
    errors = {}
    for iterations in (1, 6):
        ekf = MotionEKF(model, FilterConfig(marker_iterations=iterations, gate_chi2_marker=1e12))
        z_start = z_true.copy()
        z_start[model.coordinate_index("l_elbow_flexion")] += 0.8  # 46° off, as after a long gap
        ekf.initialise(0.0, z_start)
        ekf.update_markers(indices, measured, np.full(indices.size, 0.001))
        errors[iterations] = np.abs(ekf.z - z_true).max()
    assert errors[6] < 0.01 < errors[1]


def test_a_ghost_marker_is_gated_and_counted(rigid_body_model: BodyModel) -> None:
    model = rigid_body_model
    rng = np.random.default_rng(3)
    ekf = MotionEKF(model, FilterConfig())
    ekf.initialise(0.0, np.zeros(model.n))
    ekf.P[: model.n, : model.n] = np.eye(model.n) * 1e-6
    mm = MeasurementModel(model)
    mm.update(np.zeros(6), np.zeros(6), np.zeros(6))
    measured = mm.marker_positions() + rng.normal(0, 0.001, (4, 3))
    measured[2] += [0.0, 0.3, 0.0]  # a ghost 30 cm away
    report = ekf.update_markers(np.arange(4), measured, np.full(4, 0.002))
    assert report.gated == [2]
    assert report.used == 3


def test_ik_recovers_a_pose_of_the_full_body(full_body_model: BodyModel) -> None:
    model = full_body_model
    rng = np.random.default_rng(4)
    z_true = rng.normal(0, 0.15, model.n)
    z_true[:3] = [0.4, -0.2, 0.95]
    z_true[3] = 2.5  # facing backwards-ish: the heading search must find it
    mm = MeasurementModel(model)
    mm.update(z_true, np.zeros(model.n), np.zeros(model.n))
    indices = mm.placed_marker_indices
    result = solve_ik(model, mm, indices, mm.marker_positions())
    assert result.rms_residual_m < 1e-6
    assert not result.unobservable


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_ik_gives_a_heading_near_zero_on_its_principal_turn(full_body_model: BodyModel, seed: int) -> None:
    """A subject facing +x (heading a few mrad either side of 0): the heading search's fits from
    0 and 270° converge a turn apart at costs equal but for rounding; the initial heading must
    come out near 0, not near 360° (the first published yaw)."""
    model = full_body_model
    frame = simulate_session(
        model, SimulationConfig(duration_s=0.02, seed=seed, include_cluster_markers=False)
    ).marker_frames[0]
    indices = np.array([model.marker_index[label] for label in frame.labels])
    positions = np.asarray(frame.positions_m)
    visible = np.isfinite(positions).all(axis=1)
    result = solve_ik(model, MeasurementModel(model), indices[visible], positions[visible])
    assert abs(result.z[model.coordinate_names.index("pelvis_rz")]) < 0.05


def test_time_aligner_releases_in_stamp_order_and_counts_late() -> None:
    aligner: TimeAligner[str] = TimeAligner(AlignmentConfig(max_delay_s=0.05, sensor_timeout_s=0.2))
    released = []
    # Source b lags by 20 ms of arrival; a's items must wait for b to reach their stamp.
    for k in range(10):
        t = k * 0.01
        released += aligner.push("a", t, t, f"a{k}").released
        released += aligner.push("b", t, t + 0.02, f"b{k}").released
    released += aligner.flush()
    stamps = [float(item[1:]) for _, item in released]
    assert stamps == sorted(stamps)
    assert len(released) == 20
    late = aligner.push("a", 0.03, 0.2, "late")
    assert late.late and aligner.sources["a"].late == 1


def test_a_source_joining_behind_the_others_is_waited_for_after_its_first_late_message() -> None:
    """A source 50 ms behind the others (transport delay), whose first message comes once they
    have been released past it: its messages stamped before its first arrival (0.05 s) are late,
    and from then on the others wait for it (before: a late message did not make its source
    active, so none of its messages was waited for: 199 of 200 late)."""
    aligner: TimeAligner[str] = TimeAligner(AlignmentConfig(max_delay_s=0.1, sensor_timeout_s=0.5))
    pushes = sorted(
        [(k * 0.01, "imu", k * 0.01) for k in range(200)] + [(k * 0.01 + 0.05, "mocap", k * 0.01) for k in range(200)]
    )
    late = {"imu": 0, "mocap": 0}
    released = []
    for arrival, name, stamp in pushes:
        result = aligner.push(name, stamp, arrival, f"{name}{stamp:.2f}")
        late[name] += result.late
        released += result.released
    released += aligner.flush()
    assert late == {"imu": 0, "mocap": 5}
    assert len(released) == 395 and [item[-4:] for _, item in released] == sorted(item[-4:] for _, item in released)


def test_time_aligner_stops_waiting_for_a_silent_source() -> None:
    aligner: TimeAligner[str] = TimeAligner(AlignmentConfig(max_delay_s=10.0, sensor_timeout_s=0.1))
    out = aligner.push("imu", 0.0, 0.0, "i0").released
    out += aligner.push("markers", 0.01, 0.01, "m0").released
    assert [item for _, item in out] == ["i0"]  # m0 waits for imu to reach 0.01
    out = aligner.poll(0.2)  # imu silent for 0.2 s > timeout: no longer holds back
    assert [item for _, item in out] == ["m0"]
    assert "imu" in aligner.silent_sources(0.2)


Clocks = dict[str, tuple[float, float]]  # source → (stamp offset, transport delay) (s)


def _feed(aligner: TimeAligner[str], phases: list[tuple[float, float, Clocks]]) -> list[tuple[float, str, str]]:
    """Each source of a phase (t0, t1, clocks) at 100 Hz over [t0, t1), every message pushed in
    arrival order; returns (arrival, source, outcome) of each message not simply taken."""
    pushes = []
    for t0, t1, clocks in phases:
        for k in range(round((t1 - t0) * 100)):
            t = t0 + k * 0.01
            pushes += [(t + delay, name, t + offset) for name, (offset, delay) in clocks.items()]
    outcomes = []
    for arrival, name, stamp in sorted(pushes):
        result = aligner.push(name, stamp, arrival, name)
        kind = "jump" if result.clock_jump else "disagrees" if result.clock_disagrees else "late" if result.late else ""
        if result.clock_jump:  # what Pipeline.reset does
            aligner.clear()
            aligner.carry_over(result.stayed)
        if kind:
            outcomes.append((arrival, name, kind))
    return outcomes


def test_the_clock_vote_of_the_time_aligner() -> None:
    """A stamp jump confirmed by its source is put to the vote of the others: most of them moved,
    a clock jump; most stayed on the old clock, that source's clock disagrees (rejected, no longer
    waited for), until its stamps agree again. A message stamped before a real jump and still in
    transit after it (within max_delay_s) is no vote for the old clock."""
    aligner: TimeAligner[str] = TimeAligner(AlignmentConfig(max_delay_s=0.1, sensor_timeout_s=0.5))
    healthy: Clocks = {"a": (0.0, 0.0), "b": (0.0, 0.002), "c": (0.0, 0.004)}
    assert _feed(aligner, [(0.0, 1.0, healthy)]) == []
    # "a" alone 100 s ahead: rejected as a stamp jump until the others are heard on the old clock
    # 0.1 s (max_delay_s) after its jump began, then as disagreeing; taken again once back
    outcomes = _feed(aligner, [(1.0, 1.5, {**healthy, "a": (100.0, 0.0)})])
    assert [kind for _, _, kind in outcomes] == ["late"] * 11 + ["disagrees"] * 39
    assert {name for _, name, _ in outcomes} == {"a"} and outcomes[11][0] == pytest.approx(1.11)
    assert aligner.sources["a"].disagrees and aligner.active_sources(aligner.now_s) == ["b", "c"]
    assert _feed(aligner, [(1.5, 1.9, healthy)]) == []
    assert not aligner.sources["a"].disagrees
    # every source 100 s ahead from 2 s, "c" 50 ms in transit: one clock jump, once "a" confirmed
    # it (three messages in a row); c's last three on the old clock, arriving after the jump,
    # are late (no vote for the old clock, no second jump), its next ones on the new clock taken
    delayed = {**healthy, "c": (0.0, 0.05)}
    jumped = {name: (100.0, delay) for name, (_, delay) in delayed.items()}
    outcomes = _feed(aligner, [(1.9, 2.0, delayed), (2.0, 2.5, jumped)])
    expected = [("a", "late"), ("b", "late")] * 2 + [("a", "jump")] + [("c", "late")] * 3
    assert [(name, kind) for _, name, kind in outcomes] == expected
    assert aligner.sources["c"].last_stamp_s == pytest.approx(102.49)


def test_alignment_config_refuses_nonsense() -> None:
    with pytest.raises(ConfigError, match="max_delay_s"):
        AlignmentConfig(max_delay_s=-1.0)


def _standing_frames(model: BodyModel, count: int, rng: np.random.Generator) -> list[MarkerFrame]:
    mm = MeasurementModel(model)
    z = np.zeros(model.n)
    z[2] = 1.0
    mm.update(z, np.zeros(model.n), np.zeros(model.n))
    truth = mm.marker_positions()
    return [MarkerFrame(k * 0.01, model.marker_labels, truth + rng.normal(0, 0.001, truth.shape)) for k in range(count)]


def test_pipeline_survives_bad_input_and_counts_it(rigid_body_model: BodyModel) -> None:
    model = rigid_body_model
    rng = np.random.default_rng(6)
    pipeline = Pipeline(model, PipelineConfig(variant=Variant.FULL))
    frames = _standing_frames(model, 20, rng)
    estimates = []
    for frame in frames[:10]:
        estimates += pipeline.push(frame, frame.stamp_s)
    nan_frame = MarkerFrame(0.105, model.marker_labels, np.full((4, 3), np.nan))
    estimates += pipeline.push(nan_frame, 0.105)
    ghost = MarkerFrame(0.107, ("RB1", "NOT_A_MARKER"), np.array([[0.0, 0.0, 1.0], [0.1, 0.1, 0.1]]))
    estimates += pipeline.push(ghost, 0.107)
    unknown_imu = ImuSample(0.108, "no_such_imu", np.zeros(3), np.array([0, 0, 9.81]))
    estimates += pipeline.push(unknown_imu, 0.108)
    nan_imu = ImuSample(0.109, "body_imu", np.full(3, np.nan), np.zeros(3))
    estimates += pipeline.push(nan_imu, 0.109)
    for frame in frames[11:]:
        estimates += pipeline.push(frame, frame.stamp_s)
    estimates += pipeline.push(frames[3], 0.3)  # out of order: late
    estimates += pipeline.flush()
    assert pipeline.state is FilterState.RUNNING
    assert pipeline.stats.unknown_labels == {"NOT_A_MARKER": 1}
    assert pipeline.stats.unknown_imus == {"no_such_imu": 1}
    assert pipeline.stats.rejections["non-finite IMU sample"] == 1
    assert pipeline.stats.sources["markers"].late == 1
    assert any("NOT_A_MARKER" in w for w in pipeline.warnings)
    assert all(np.all(np.isfinite(e.position)) for e in estimates)
    final = estimates[-1]
    assert abs(final.position[2] - 1.0) < 0.003


def test_pipeline_waits_and_says_why(rigid_body_model: BodyModel) -> None:
    pipeline = Pipeline(rigid_body_model, PipelineConfig(variant=Variant.MARKERS))
    frame = MarkerFrame(0.0, ("RB1", "RB2"), np.array([[0.0, 0.0, 1.0], [0.3, 0.0, 1.0]]))
    assert pipeline.push(frame, 0.0) == []
    pipeline.flush()
    assert pipeline.state is FilterState.WAITING
    assert "2 markers visible" in pipeline.status_message


def test_pipeline_resets_on_a_backwards_clock_jump(rigid_body_model: BodyModel) -> None:
    rng = np.random.default_rng(7)
    pipeline = Pipeline(rigid_body_model, PipelineConfig(variant=Variant.MARKERS))
    frames = _standing_frames(rigid_body_model, 300, rng)
    for frame in frames:
        pipeline.push(frame, frame.stamp_s)
    pipeline.flush()
    # The stamps start again from 0 (arrival goes on): the jump is confirmed by the third such
    # frame in a row (alignment.jump_confirm_messages); the two before it are rejected as late.
    estimates = []
    for k, looped in enumerate(frames[:3]):
        estimates += pipeline.push(looped, 3.0 + 0.01 * k)
    estimates += pipeline.flush()
    assert pipeline.stats.clock_jumps == 1
    assert pipeline.stats.resets == 1
    assert pipeline.stats.stamp_jumps_rejected == 2
    assert estimates and estimates[0].stamp_s == frames[2].stamp_s


def test_a_new_calibration_places_open_markers_without_a_restart(rigid_body_model: BodyModel) -> None:
    from dataclasses import replace

    from biomech_ekf.model.body_model import read_model_description

    description = read_model_description(rigid_body_model.source)
    markers = dict(description.markers)
    markers["RB5"] = {"segment": "body", "position_m": None}  # left to static calibration
    model = BodyModel(replace(description, markers=markers))
    pipeline = Pipeline(model, PipelineConfig(variant=Variant.MARKERS))
    frames = _standing_frames(rigid_body_model, 40, np.random.default_rng(9))
    fifth = np.array([[0.05, 0.0, 1.1]])
    for frame in frames[:20]:
        pipeline.push(
            MarkerFrame(frame.stamp_s, (*frame.labels, "RB5"), np.vstack([frame.positions_m, fifth])), frame.stamp_s
        )
    assert pipeline.stats.visible_markers == 4  # RB5 has no position in its segment yet
    pipeline.set_calibration(model.imus, {}, {"RB5": fifth[0] - [0.0, 0.0, 1.0]})
    for frame in frames[20:]:
        pipeline.push(
            MarkerFrame(frame.stamp_s, (*frame.labels, "RB5"), np.vstack([frame.positions_m, fifth])), frame.stamp_s
        )
    assert pipeline.stats.visible_markers == 5
    assert pipeline.state is FilterState.RUNNING


@pytest.mark.parametrize("smooth", [False, True])
def test_a_late_marker_frame_is_counted_or_inserted_by_smooth_lagged_data(
    rigid_body_model: BodyModel, smooth: bool
) -> None:
    """With smooth_lagged_data, re-filtering from history gives exactly the in-order estimates."""
    from biomech_ekf.simulation.session import SimulationConfig, simulate_session

    session = simulate_session(rigid_body_model, SimulationConfig(duration_s=4.0, seed=5))
    ordered = sorted(session.marker_frames + session.imu_samples, key=lambda m: m.stamp_s)
    alignment = AlignmentConfig(max_delay_s=0.05, smooth_lagged_data=smooth, history_length_s=0.5)

    def run(arrivals: list[tuple[float, object]]) -> tuple[Pipeline, dict[float, np.ndarray]]:
        # output_rate_hz off: while the late frame is missing it would put an estimate at 3.005 s
        config = PipelineConfig(variant=Variant.FULL, alignment=alignment, output_rate_hz=0.0)
        pipeline = Pipeline(rigid_body_model, config)
        latest = {}
        for arrival, measurement in sorted(arrivals, key=lambda a: a[0]):
            for estimate in pipeline.push(measurement, arrival):
                latest[estimate.stamp_s] = estimate.position  # re-emitted estimates replace earlier ones
        for estimate in pipeline.flush():
            latest[estimate.stamp_s] = estimate.position
        return pipeline, latest

    _, reference = run([(m.stamp_s, m) for m in ordered])
    delayed = [(m.stamp_s + (0.2 if isinstance(m, MarkerFrame) and m.stamp_s == 3.0 else 0.0), m) for m in ordered]
    pipeline, latest = run(delayed)
    assert pipeline.stats.sources["markers"].late == 1
    if smooth:
        assert pipeline.stats.late_replayed == 1
        assert latest.keys() == reference.keys()
        worst = max(np.abs(latest[t] - reference[t]).max() for t in reference)
        assert worst < 1e-9
    else:
        assert 3.0 not in latest
        assert len(latest) == len(reference) - 1


def test_a_late_frame_before_a_total_marker_loss_is_re_filtered_as_in_order(rigid_body_model: BodyModel) -> None:
    """Markers only, the last frame before every marker is lost arrives 0.2 s late: re-filtered from
    history, the gap's decay (its time constant from the motion seen before, in the snapshot) gives
    exactly the in-order estimates."""
    from biomech_ekf.simulation.session import SimulationConfig, simulate_session

    config = SimulationConfig(duration_s=4.0, seed=5, motion_style="stress", gaps=(("all", 3.0, 0.4),))
    frames = simulate_session(rigid_body_model, config).marker_frames
    last_before = max(f.stamp_s for f in frames if f.stamp_s < 3.0 - 1e-9)
    alignment = AlignmentConfig(max_delay_s=0.05, smooth_lagged_data=True, history_length_s=0.5)

    def run(delay_s: float) -> tuple[Pipeline, dict[float, np.ndarray]]:
        pipeline = Pipeline(rigid_body_model, PipelineConfig(variant=Variant.MARKERS, alignment=alignment))
        latest = {}
        arrivals = [(f.stamp_s + (delay_s if f.stamp_s == last_before else 0.0), f) for f in frames]
        for arrival, frame in sorted(arrivals, key=lambda a: a[0]):
            for estimate in pipeline.push(frame, arrival):
                latest[estimate.stamp_s] = estimate.position
        for estimate in pipeline.flush():
            latest[estimate.stamp_s] = estimate.position
        return pipeline, latest

    _, reference = run(0.0)
    pipeline, latest = run(0.2)
    assert pipeline.stats.late_replayed == 1
    assert latest.keys() == reference.keys()
    gap = [t for t in reference if 3.0 <= t < 3.4]
    assert gap and max(np.abs(latest[t] - reference[t]).max() for t in reference) < 1e-9


def test_a_marker_frame_is_released_after_the_imu_samples_of_its_stamp() -> None:
    """The estimate emitted at a marker frame must include the IMU samples of that instant."""
    aligner: TimeAligner[str] = TimeAligner(AlignmentConfig())
    aligner.push("markers", 0.99, 0.99, "earlier frame", last_at_stamp=True)
    aligner.push("imu", 0.995, 0.995, "earlier sample")
    released = aligner.push("markers", 1.0, 1.0, "frame", last_at_stamp=True).released  # waits for imu
    released += aligner.push("imu", 1.0, 1.0, "gyro+accel").released
    released += aligner.flush()
    assert [item for _, item in released][-2:] == ["gyro+accel", "frame"]


def test_process_noise_adapts_to_a_motion_faster_than_the_defaults_allow(rigid_body_model: BodyModel) -> None:
    """A box shaken at 4 Hz (±8 cm, ±30°: up to 50 m/s²) with gait-tuned defaults."""
    model = rigid_body_model
    mm = MeasurementModel(model)
    rng = np.random.default_rng(11)
    omega = 2.0 * np.pi * np.array([4.0, 3.3, 3.7, 2.9, 3.1, 4.2])
    amplitude = np.array([0.08, 0.06, 0.08, 0.5, 0.4, 0.5])
    frames, truth = [], []
    for k in range(400):
        t = k / 100.0
        ramp = min(1.0, t / 0.5)  # start at rest so that initialisation is clean
        z = amplitude * ramp * np.sin(omega * t)
        z[2] += 1.0
        mm.update(z, np.zeros(6), np.zeros(6))
        frames.append(MarkerFrame(t, model.marker_labels, mm.marker_positions() + rng.normal(0, 0.001, (4, 3))))
        truth.append(z)
    errors = {}
    for limit in (1.0, 1.0e3):
        config = FilterConfig(marker_std_m=0.001, adaptive_process_noise_max=limit)
        pipeline = Pipeline(model, PipelineConfig(variant=Variant.MARKERS, filter=config))
        estimates = []
        for frame in frames:
            estimates += pipeline.push(frame, frame.stamp_s)
        estimates += pipeline.flush()
        late = [e for e in estimates if e.stamp_s >= 1.0]
        errors[limit] = float(
            np.sqrt(np.mean([(e.position[3:] - truth[round(e.stamp_s * 100)][3:]) ** 2 for e in late]))
        )
        if limit > 1.0:
            assert pipeline.ekf.process_noise_scale.max() > 10.0
    assert errors[1.0e3] < 0.5 * errors[1.0]
    assert np.degrees(errors[1.0e3]) < 0.5


def test_message_covariance_is_used_above_the_configured_floor(rigid_body_model: BodyModel) -> None:
    """Σ = Σ_msg + diag(max(0, σ_cfg² − diag Σ_msg)): a message variance below the configured std
    is raised to it, one above it kept, the correlations kept; counted per source."""
    config = PipelineConfig(filter=FilterConfig(gyro_std_rad_s=0.01, accel_std_m_s2=0.15))
    pipeline = Pipeline(rigid_body_model, config)
    gyro_cov = np.array([[1e-6, 5e-7, 0.0], [5e-7, 4e-4, 0.0], [0.0, 0.0, 1e-6]])  # y above 0.01², x/z below
    accel_cov = np.diag([0.04, 0.04, 0.04])  # every axis above 0.15² = 0.0225
    sample = ImuSample(0.0, "body_imu", np.zeros(3), np.zeros(3), gyro_cov, accel_cov, source="/imu/body_imu")
    plain = ImuSample(0.0, "body_imu", np.zeros(3), np.zeros(3), source="/imu/body_imu")
    covariance = pipeline._imu_covariance(np.array([0, 0]), [sample, plain], True, ["/imu/body_imu"] * 2)
    np.testing.assert_allclose(np.diag(covariance[0, :3, :3]), [1e-4, 4e-4, 1e-4])
    assert covariance[0, 0, 1] == covariance[0, 1, 0] == 5e-7
    np.testing.assert_allclose(covariance[0, 3:, 3:], accel_cov)
    np.testing.assert_allclose(np.diag(covariance[1]), [1e-4] * 3 + [0.0225] * 3)
    counters = pipeline.stats.sources["/imu/body_imu"]
    assert (counters.message_covariance, counters.raised_to_floor, counters.configured_std) == (1, 1, 1)
    for bad in (
        np.full((3, 3), np.nan),
        np.diag([-1e-4, 1e-4, 1e-4]),
        np.array([[1e-4, 1e-5, 0], [0, 1e-4, 0], [0, 0, 1e-4]]),
    ):
        odd = ImuSample(
            0.0, "body_imu", np.zeros(3), np.zeros(3), bad, source="/imu/body_imu"
        )  # NaN, negative, asymmetric
        covariance = pipeline._imu_covariance(np.array([0]), [odd], False, ["/imu/body_imu"])
        np.testing.assert_allclose(covariance[0], np.diag([1e-4] * 3))  # the configured std alone
    assert counters.configured_std == 4
    off = Pipeline(rigid_body_model, PipelineConfig(filter=FilterConfig(use_message_covariance=False)))
    covariance = off._imu_covariance(np.array([0]), [sample], True, ["/imu/body_imu"])
    np.testing.assert_allclose(np.diag(covariance[0]), [1e-4] * 3 + [0.0225] * 3)


def test_the_state_prediction_applies_to_every_column_alike() -> None:
    """``predict_state`` on a (3n, k) array is F applied to each column (the oscillator's G P Gᵀ)."""
    n, dt = 4, 0.01
    plant = ConstantAccelerationPlant(np.ones(n))
    columns = np.random.default_rng(2).normal(size=(3 * n, 5))
    F = np.kron(transition_block(dt), np.eye(n))
    np.testing.assert_allclose(plant.predict_state(columns, dt), F @ columns, rtol=1e-13, atol=1e-15)
