"""IMU windows (``alignment.imu_window_s``): unsynchronised or fast IMUs fused in one update per
window, each sample predicted at its own stamp through the plant."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pipeline_runs import push_in_arrival_order, score_after_onset

from biomech_ekf.cli.replay import summary_lines
from biomech_ekf.errors import ConfigError
from biomech_ekf.estimation.ekf import FilterConfig, MotionEKF
from biomech_ekf.estimation.plant import transition_block
from biomech_ekf.evaluation import score, series_from_estimates
from biomech_ekf.measurements import ImuSample
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.observation.measurement_model import MeasurementModel
from biomech_ekf.pipeline import PipelineConfig
from biomech_ekf.pipeline.pipeline import Pipeline
from biomech_ekf.pipeline.time_alignment import AlignmentConfig
from biomech_ekf.simulation.session import SimulatedSession, SimulationConfig, simulate_session


def _config(window_s: float) -> PipelineConfig:
    """The window alone: no IMU samples joining the marker frame before them (imu_after_frame_s,
    test_imu_after_frame.py)."""
    config = PipelineConfig()
    config.alignment = dataclasses.replace(config.alignment, imu_window_s=window_s, imu_after_frame_s=0.0)
    return config


def _counting_updates(pipeline: Pipeline) -> list[int]:
    """Wrap the filter's IMU update: the list gets one entry (the IMU count) per update."""
    calls: list[int] = []
    update = pipeline.ekf.update_imus

    def counted(imus: np.ndarray, *args, **kwargs):
        calls.append(imus.size)
        return update(imus, *args, **kwargs)

    pipeline.ekf.update_imus = counted  # type: ignore[method-assign]
    return calls


def _run(model: BodyModel, session: SimulatedSession, window_s: float, arrival_delay_s: np.ndarray | None = None):
    """The full variant through the Pipeline, pushed in arrival order (default arrival = stamp)."""
    pipeline = Pipeline(model, _config(window_s), session.gyro_biases)
    calls = _counting_updates(pipeline)
    estimates = push_in_arrival_order(pipeline, session, arrival_delay_s)
    return estimates, pipeline, calls


def _joint_rms_deg(model: BodyModel, estimates, session: SimulatedSession) -> float:
    return score_after_onset(model, estimates, session).overall("position")


# --- the prediction at another instant -------------------------------------------------------


@pytest.mark.parametrize("with_accel", [True, False])
def test_a_sample_predicted_through_the_plant_matches_the_model_at_its_own_time(
    full_body_model: BodyModel, with_accel: bool
) -> None:
    """h(x) + H (F(δ) − I) x against h(F(δ) x) evaluated by the model: the gap is second order
    in δ (halving δ divides it by ≈ 4), and small at a few ms."""
    model = full_body_model
    n = model.n
    rng = np.random.default_rng(4)
    x = np.concatenate([rng.normal(0, 0.4, n), rng.normal(0, 3.0, n), rng.normal(0, 30.0, n)])
    mm = MeasurementModel(model)
    ekf = MotionEKF(model, FilterConfig(), mm)
    ekf.initialise(0.0, x[:n])
    ekf.x = x.copy()
    imus = np.arange(len(model.imus))
    d = 6 if with_accel else 3

    def exact(delta_s: float) -> np.ndarray:
        f = transition_block(delta_s)
        shifted = np.kron(f, np.eye(n)) @ x
        mm.update(shifted[:n], shifted[n : 2 * n], shifted[2 * n :], imu_derivatives=True)
        return mm.imu_jacobian_stack(imus, with_accel)[0]

    gaps = []
    for delta_s in (-0.004, -0.002):
        mm.update(x[:n], x[n : 2 * n], x[2 * n :], imu_derivatives=True)
        h, H = mm.imu_jacobian_stack(imus, with_accel)
        offsets = np.full((imus.size, d // 3), delta_s)
        h_shifted, H_shifted = ekf._shift_in_time(h, H, offsets)
        assert H_shifted.shape == (imus.size, d, 3 * n)  # a gyro depends on z̈ through F(δ)
        moved = np.abs(exact(delta_s) - h).max()
        gap = np.abs(exact(delta_s) - h_shifted).max()
        assert gap < 0.1 * moved, f"δ {delta_s}: first-order prediction off by {gap:.3g} of a change {moved:.3g}"
        gaps.append(gap)
        # the Jacobian: H F, i.e. ∂h(F(δ) x)/∂x at δ → 0
        f = np.kron(transition_block(delta_s), np.eye(n))
        padded = np.zeros_like(H_shifted)
        padded[:, :, : H.shape[2]] = H
        np.testing.assert_allclose(H_shifted, padded @ f, atol=1e-12)
    assert 2.5 < gaps[0] / gaps[1] < 6.0, f"not second order: {gaps}"


# --- the simulator's unsynchronised IMUs ------------------------------------------------------


def test_unsynchronised_simulated_imus_are_sampled_at_their_own_stamps(full_body_model: BodyModel) -> None:
    model = full_body_model
    spread = 0.004
    config = SimulationConfig(
        duration_s=1.0,
        still_s=0.2,
        onset_s=0.3,
        gyro_noise_rad_s=0.0,
        accel_noise_m_s2=0.0,
        gyro_bias=False,
        imu_phase_spread_s=spread,
        seed=2,
    )
    session = simulate_session(model, config)
    count = len(model.imus)
    first = session.imu_samples[:count]
    np.testing.assert_allclose([s.stamp_s for s in first], np.arange(count) * spread / count, atol=1e-12)
    assert session.motion is not None
    mm = MeasurementModel(model)
    for sample in session.imu_samples[count * 150 : count * 151]:  # one sampling period in the motion
        s = [spec.frame_id for spec in model.imus].index(sample.frame_id)
        z, zd, zdd = (v[0] for v in session.motion(np.array([sample.stamp_s])))
        mm.update(z, zd, zdd)
        np.testing.assert_allclose(sample.angular_velocity_rad_s, mm.gyro()[s], atol=1e-9)
        np.testing.assert_allclose(sample.linear_acceleration_m_s2, mm.accel()[s], atol=1e-9)


# --- the pipeline's windows ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def unsynchronised(full_body_model: BodyModel) -> SimulatedSession:
    """13 IMUs at 200 Hz, each on its own phase over 4.9 ms: no two share a stamp."""
    config = SimulationConfig(duration_s=4.0, still_s=1.0, onset_s=0.5, imu_phase_spread_s=0.0049, seed=3)
    return simulate_session(full_body_model, config)


def test_unsynchronised_imus_fuse_in_windows_and_track_as_well_as_one_update_per_stamp(
    full_body_model: BodyModel, unsynchronised: SimulatedSession
) -> None:
    model, session = full_body_model, unsynchronised
    per_stamp, _, calls_per_stamp = _run(model, session, 0.0)
    windowed, pipeline, calls = _run(model, session, AlignmentConfig().imu_window_s)  # the default
    assert max(calls_per_stamp) == 1, "one IMU per stamp: one update per sample"
    assert len(calls) < 0.3 * len(calls_per_stamp), f"{len(calls)} updates against {len(calls_per_stamp)}"
    assert pipeline.stats.windowed_imu_updates > 0.5 * len(calls)
    assert pipeline.stats.fused_imu_samples == 0, "200 Hz: no IMU has two samples in 3 ms"
    rms_per_stamp = _joint_rms_deg(model, per_stamp, session)
    rms_windowed = _joint_rms_deg(model, windowed, session)
    assert rms_windowed <= 1.2 * rms_per_stamp + 0.005, f"{rms_windowed:.4f}° against {rms_per_stamp:.4f}°"
    assert rms_windowed < 0.1
    assert pipeline.stats.resets == 0


def test_fast_imus_fuse_their_samples_and_the_summary_says_so(rigid_body_model: BodyModel) -> None:
    """1 kHz: three samples per 3 ms window, the gyro averaged, the accelerometer's last one used."""
    model = rigid_body_model
    session = simulate_session(model, SimulationConfig(duration_s=3.0, still_s=0.5, onset_s=0.5, imu_rate_hz=1000.0))
    exact, _, calls_exact = _run(model, session, 0.0)
    windowed, pipeline, calls = _run(model, session, AlignmentConfig().imu_window_s)
    assert len(calls) < 0.45 * len(calls_exact)
    stats = pipeline.stats
    received = sum(c.received for c in stats.sources.values() if c.imu)
    processed = sum(c.processed for c in stats.sources.values() if c.imu)
    assert processed == received, "fused, not dropped: every sample is processed"
    assert stats.fused_imu_samples > 0.5 * received
    assert any("IMU windows (alignment.imu_window_s)" in line for line in summary_lines(pipeline))
    truth = session.truth_series()

    def root_rms(estimates) -> np.ndarray:
        series = series_from_estimates(estimates)
        return score(series, truth, model.coordinate_kinds, model.coordinate_groups, mask=series.times_s >= 1.0).rms[
            "position"
        ]

    np.testing.assert_array_less(root_rms(windowed), 1.5 * root_rms(exact) + 0.05)  # deg and mm


def test_synchronised_imus_slower_than_the_window_are_never_fused(rigid_body_model: BodyModel) -> None:
    model = rigid_body_model
    session = simulate_session(model, SimulationConfig(duration_s=2.0, still_s=0.5, onset_s=0.5, seed=5))  # 200 Hz
    exact, _, _ = _run(model, session, 0.0)
    windowed, pipeline, _ = _run(model, session, AlignmentConfig().imu_window_s)
    assert pipeline.stats.windowed_imu_updates == 0
    assert len(exact) == len(windowed)
    for a, b in zip(exact, windowed, strict=True):
        assert a.stamp_s == b.stamp_s
        np.testing.assert_array_equal(a.position, b.position)


def test_a_window_groups_alike_whatever_the_arrival_times(
    full_body_model: BodyModel, unsynchronised: SimulatedSession
) -> None:
    """Live, messages arrive late and in bursts; the window closes on what the sources have
    reached (their stamps), not on arrival: the same estimates as a replay at arrival = stamp."""
    model, session = full_body_model, unsynchronised
    replayed, _, calls_replayed = _run(model, session, AlignmentConfig().imu_window_s)
    count = len(session.marker_frames) + len(session.imu_samples)
    # < max_delay_s: nothing late (from 0.2 s: a source first heard after the others released
    # past its first stamp would be)
    jitter = np.random.default_rng(8).uniform(0.0, 0.03, count)
    jitter[np.array([m.stamp_s for m in (*session.marker_frames, *session.imu_samples)]) < 0.2] = 0.0
    live, pipeline, calls_live = _run(model, session, AlignmentConfig().imu_window_s, arrival_delay_s=jitter)
    assert sum(c.late for c in pipeline.stats.sources.values()) == 0
    assert calls_live == calls_replayed
    assert [e.stamp_s for e in live] == [e.stamp_s for e in replayed]
    for a, b in zip(live, replayed, strict=True):
        np.testing.assert_allclose(a.position, b.position, atol=1e-12)


def test_an_open_window_closes_on_poll_after_max_delay_on_flush_and_is_counted_at_a_reset(
    rigid_body_model: BodyModel,
) -> None:
    model = rigid_body_model
    session = simulate_session(model, SimulationConfig(duration_s=1.0, still_s=1.0, onset_s=0.5))
    pipeline = Pipeline(model, _config(0.003), session.gyro_biases)
    frame = session.marker_frames[0]
    pipeline.push(frame, frame.stamp_s)
    assert pipeline.ekf.initialised
    base = session.imu_samples[0]
    source = Pipeline.source_of(base)

    def sample(stamp_s: float) -> ImuSample:
        return dataclasses.replace(base, stamp_s=stamp_s)

    counters = pipeline.stats.sources[source]
    # after the marker source's sensor_timeout_s: the IMU alone holds the release back, the aligner
    # releases each sample as it comes, and the window decides
    start = pipeline.config.alignment.sensor_timeout_s + 0.1
    max_delay = pipeline.config.alignment.max_delay_s
    pipeline.push(sample(start), start)
    assert counters.processed == 0, "the window is open: a sample may still join it"
    pipeline.push(sample(start + 0.001), start + 0.001)
    assert counters.processed == 0
    pipeline.poll(start + 0.5 * max_delay)
    assert counters.processed == 0
    pipeline.poll(start + max_delay)
    assert counters.processed == 2, "closed after max_delay_s of waiting"
    assert pipeline.stats.windowed_imu_updates == 1 and pipeline.stats.fused_imu_samples == 1
    assert pipeline.ekf.time_s == pytest.approx(start + 0.001)
    pipeline.push(sample(start + 0.150), start + 0.150)
    pipeline.push(sample(start + 0.155), start + 0.155)  # beyond the window: the first closes
    assert counters.processed == 3
    pipeline.flush()
    assert counters.processed == 4, "flush closes the window"
    pipeline.push(sample(start + 0.160), start + 0.160)
    dropped = pipeline.stats.dropped_at_reset
    pipeline.reset()
    assert pipeline.stats.dropped_at_reset == dropped + 1
    assert pipeline.stats.rejections["buffered when the filter reset"] >= 1


ALIGNMENT_WINDOWS = ("imu_window_s", "imu_after_frame_s")  # and test_imu_after_frame.py


@pytest.mark.parametrize("name", ALIGNMENT_WINDOWS)
@pytest.mark.parametrize("window_s", [-0.001, 0.1, float("nan")])
def test_an_impossible_window_is_a_config_error(name: str, window_s: float) -> None:
    with pytest.raises(ConfigError, match=name):
        AlignmentConfig(**{name: window_s})


@pytest.mark.parametrize("name", ALIGNMENT_WINDOWS)
def test_the_window_parameter_turns_off_at_zero_and_refuses_what_cannot_be(name: str) -> None:
    from biomech_ekf.pipeline.parameters import PARAMETERS, check_values, pipeline_config

    defaults = {p.name: p.default for p in PARAMETERS}
    assert defaults[f"alignment.{name}"] == getattr(AlignmentConfig(), name)
    off = pipeline_config(check_values(defaults | {f"alignment.{name}": 0.0}))
    assert getattr(off.alignment, name) == 0.0
    with pytest.raises(ConfigError, match=name):
        pipeline_config(check_values(defaults | {f"alignment.{name}": 0.2}))  # ≥ max_delay_s


def test_the_smoothed_replay_replays_the_windows_it_logged(rigid_body_model: BodyModel) -> None:
    """``replay --smooth`` logs each IMU update with its window's time offsets and replays them
    in its backward pass: the smoothed estimate of a 1 kHz session beats its forward pass's. With
    the smoothed pass's fixed prior (no adaptive noise on the IMU coordinates), so that the backward
    pass alone is judged: with the default's adaptation the 2 s session's forward pass is 3× better
    (0.026° against 0.081°) and the smoothed one 2.5× (0.028° against 0.071°), the adaptation's ramp
    at the onset then weighing on the smoothed angle (test_smoothing_prior.py judges it)."""
    from biomech_ekf.pipeline import Variant
    from biomech_ekf.pipeline.smoothing import FixedIntervalSmoother, SmoothingConfig, smoothing_pipeline_config

    model = rigid_body_model
    session = simulate_session(model, SimulationConfig(duration_s=2.0, still_s=0.5, onset_s=0.5, imu_rate_hz=1000.0))
    fixed_prior = SmoothingConfig(adaptive_process_noise_imu=False, adaptive_process_noise_without_imu=False)
    config = smoothing_pipeline_config(PipelineConfig(variant=Variant.FULL), model, fixed_prior)
    assert config.alignment.imu_window_s > 0.0
    pipeline = Pipeline(model, config, session.gyro_biases)
    smoother = FixedIntervalSmoother(pipeline)
    causal = []
    for item in sorted([*session.marker_frames, *session.imu_samples], key=lambda m: m.stamp_s):
        causal += pipeline.push(item, item.stamp_s)
    causal += pipeline.flush()
    assert pipeline.stats.windowed_imu_updates > 0
    assert any(op[0] == "update_imus" and op[5] is not None for op in smoother.ops)
    smoothed = smoother.smoothed()
    truth = session.truth_series()

    def root_rotation_rms(estimates) -> float:
        series = series_from_estimates(estimates)
        rms = score(series, truth, model.coordinate_kinds, model.coordinate_groups, mask=series.times_s >= 0.8).rms
        return float(np.sqrt(np.mean(rms["position"][3:] ** 2)))  # the rigid body's rotation, deg

    assert root_rotation_rms(smoothed) < root_rotation_rms(causal)


def test_the_gyro_variant_fuses_windows_too(rigid_body_model: BodyModel) -> None:
    """Gyros alone: their rows gain z̈ columns through F(δ); the windowed estimate tracks as the
    one with an update per stamp does."""
    from biomech_ekf.pipeline import Variant

    model = rigid_body_model
    session = simulate_session(model, SimulationConfig(duration_s=3.0, still_s=0.5, onset_s=0.5, imu_rate_hz=1000.0))
    truth = session.truth_series()
    rms = {}
    for window_s in (0.0, AlignmentConfig().imu_window_s):
        config = _config(window_s)
        config.variant = Variant.GYRO
        pipeline = Pipeline(model, config, session.gyro_biases)
        estimates = []
        for item in sorted([*session.marker_frames, *session.imu_samples], key=lambda m: m.stamp_s):
            estimates += pipeline.push(item, item.stamp_s)
        estimates += pipeline.flush()
        series = series_from_estimates(estimates)
        result = score(series, truth, model.coordinate_kinds, model.coordinate_groups, mask=series.times_s >= 1.0)
        rms[window_s] = float(np.sqrt(np.mean(result.rms["position"][3:] ** 2)))  # rotation, deg
        assert pipeline.stats.resets == 0
    assert pipeline.stats.windowed_imu_updates > 0
    assert rms[AlignmentConfig().imu_window_s] <= 1.5 * rms[0.0] + 0.02, rms


def test_a_late_frame_inserted_by_smooth_lagged_data_regroups_the_windows_as_in_order(
    rigid_body_model: BodyModel,
) -> None:
    """smooth_lagged_data with 1 kHz IMUs: the windows re-filtered from history (and the one still
    open) give the in-order estimates."""
    from biomech_ekf.measurements import MarkerFrame

    session = simulate_session(
        rigid_body_model, SimulationConfig(duration_s=2.0, still_s=0.5, onset_s=0.5, imu_rate_hz=1000.0, seed=5)
    )
    ordered = sorted([*session.marker_frames, *session.imu_samples], key=lambda m: m.stamp_s)
    alignment = AlignmentConfig(max_delay_s=0.05, smooth_lagged_data=True, history_length_s=0.5)

    def run(arrivals: list[tuple[float, object]]) -> tuple[Pipeline, dict[float, np.ndarray]]:
        config = PipelineConfig(alignment=alignment, output_rate_hz=0.0)
        pipeline = Pipeline(rigid_body_model, config, session.gyro_biases)
        latest = {}
        for arrival, measurement in sorted(arrivals, key=lambda a: a[0]):
            for estimate in pipeline.push(measurement, arrival):  # type: ignore[arg-type]
                latest[estimate.stamp_s] = estimate.position  # re-emitted estimates replace earlier ones
        for estimate in pipeline.flush():
            latest[estimate.stamp_s] = estimate.position
        return pipeline, latest

    reference_pipeline, reference = run([(m.stamp_s, m) for m in ordered])
    late_at = 1.5
    delayed = [(m.stamp_s + (0.2 if isinstance(m, MarkerFrame) and m.stamp_s == late_at else 0.0), m) for m in ordered]
    pipeline, latest = run(delayed)
    assert pipeline.stats.late_replayed == 1
    # the windows after the late frame are fused again as it is inserted (the counter counts both)
    assert pipeline.stats.windowed_imu_updates > reference_pipeline.stats.windowed_imu_updates > 0
    assert latest.keys() == reference.keys()
    assert max(np.abs(latest[t] - reference[t]).max() for t in reference) < 1e-9


def test_force_plate_samples_inside_a_window_do_not_cut_it(full_body_model: BodyModel) -> None:
    """1 kHz force plates between 400 Hz IMU samples: the windows fuse as without plates, and
    every plate sample is applied (the plates explain the root residual)."""
    from biomech_ekf.dynamics.inverse_dynamics import ForcePlate

    model = full_body_model
    config = SimulationConfig(
        duration_s=2.0, still_s=0.5, onset_s=0.5, imu_rate_hz=400.0, force_plates=True, force_plate_rate_hz=1000.0
    )
    session = simulate_session(model, config)
    segments = session.plate_segments.items()
    plates = tuple(ForcePlate(name, segment, np.zeros(3), np.eye(3)) for name, segment in segments)
    runs = {}
    for with_plates in (False, True):
        pipeline_config = _config(AlignmentConfig().imu_window_s)
        pipeline_config.force_plates = plates if with_plates else ()
        pipeline = Pipeline(model, pipeline_config, session.gyro_biases)
        calls = _counting_updates(pipeline)
        items = [*session.marker_frames, *session.imu_samples, *(session.wrench_samples if with_plates else [])]
        estimates = []
        for item in sorted(items, key=lambda m: m.stamp_s):
            estimates += pipeline.push(item, item.stamp_s)
        estimates += pipeline.flush()
        residual = np.array([np.linalg.norm(e.effort[:3]) for e in estimates if e.stamp_s >= 1.0])
        runs[with_plates] = (len(calls), pipeline.stats.windowed_imu_updates, float(np.median(residual)))
    assert runs[True][:2] == runs[False][:2], runs
    assert runs[False][1] > 0
    assert runs[True][2] < 0.2 * runs[False][2], f"the plates were not applied: {runs}"
