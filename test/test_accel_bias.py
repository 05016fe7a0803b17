"""``accel_bias.*`` (pipeline/accel_bias.py): an accelerometer bias is found from the velocity changes
the markers fix, and a marker gap is then bridged without its double integral; an exact
accelerometer's bias stays near zero."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest
from pipeline_runs import push_in_arrival_order

from biomech_ekf.errors import ConfigError
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.accel_bias import AccelBiasConfig, AccelBiasTracker
from biomech_ekf.pipeline.pipeline import Pipeline
from biomech_ekf.simulation.session import SimulatedSession, SimulationConfig, simulate_session

BIAS_M_S2 = 0.2  # the largest simulated bias: |b| in [0.1, 0.2]
GAP_START_S, GAP_S = 24.0, 3.0


def _config(accel_bias_m_s2: float) -> SimulationConfig:
    return SimulationConfig(
        duration_s=30.0,
        still_s=1.0,
        onset_s=0.5,
        seed=5,
        motion_style="stress",
        accel_bias_m_s2=accel_bias_m_s2,
        gaps=(("all", GAP_START_S, GAP_S),),
    )


@pytest.fixture(scope="module")
def biased(rigid_body_model: BodyModel) -> SimulatedSession:
    return simulate_session(rigid_body_model, _config(BIAS_M_S2))


@pytest.fixture(scope="module")
def exact(rigid_body_model: BodyModel) -> SimulatedSession:
    return simulate_session(rigid_body_model, _config(0.0))  # the same motion and noises (own streams)


def _run(model: BodyModel, session: SimulatedSession, window_s: float) -> tuple[list, Pipeline]:
    config = PipelineConfig(variant=Variant.FULL, accel_bias=AccelBiasConfig(window_s=window_s))
    pipeline = Pipeline(model, config, session.gyro_biases)
    return push_in_arrival_order(pipeline, session), pipeline


def _gap_position_error_m(model: BodyModel, estimates: list, session: SimulatedSession) -> float:
    """RMS distance (m) between the estimated and the true body origin inside the gap."""
    data = model.create_data()
    body = model.pin_model.njoints - 1
    row = {round(float(t), 6): k for k, t in enumerate(session.marker_truth.times)}

    def origin(z: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(model.pin_model, data, model.q_from_z(z))
        return data.oMi[body].translation.copy()

    distances = [
        np.linalg.norm(origin(e.position) - origin(session.marker_truth.z[row[round(e.stamp_s, 6)]]))
        for e in estimates
        if GAP_START_S <= e.stamp_s < GAP_START_S + GAP_S
    ]
    return float(np.sqrt(np.mean(np.square(distances))))


def test_the_simulated_bias_is_what_the_accelerometer_reads_beyond_the_exact_one(
    biased: SimulatedSession, exact: SimulatedSession
) -> None:
    reading = np.array([s.linear_acceleration_m_s2 for s in biased.imu_samples])
    exact_reading = np.array([s.linear_acceleration_m_s2 for s in exact.imu_samples])
    bias = next(iter(biased.accel_biases.values()))
    assert 0.5 * BIAS_M_S2 <= np.linalg.norm(bias) <= BIAS_M_S2
    np.testing.assert_allclose(reading - exact_reading, np.broadcast_to(bias, reading.shape), atol=1e-12)
    assert not any(np.any(b) for b in exact.accel_biases.values())


def test_the_velocity_change_of_one_window_gives_the_bias(rigid_body_model: BodyModel) -> None:
    """The tracker alone, fed the true states at the window's ends and noise-free samples: one 1 s
    window's estimate is the bias (the trapezoid rule's error aside)."""
    model = rigid_body_model
    config = dataclasses.replace(
        _config(BIAS_M_S2), gaps=(), gyro_noise_rad_s=0.0, accel_noise_m_s2=0.0, gyro_bias=False, imu_rate_hz=1000.0
    )
    session = simulate_session(model, config)
    truth = session.imu_truth
    tracker = AccelBiasTracker(model, model.pin_model, AccelBiasConfig())
    start = int(np.searchsorted(truth.times, 5.0))
    end = int(np.searchsorted(truth.times, 6.0))
    samples = [s for s in session.imu_samples if truth.times[start] <= s.stamp_s <= truth.times[end]]
    assert tracker.window_due(-10.0) is False  # the first update since the initialisation
    assert tracker.window_due(truth.times[start])
    assert tracker.close_window(truth.times[start], truth.z[start], truth.zd[start]) is None  # the first window
    for s in samples[1:]:  # the window's first sample is at its start
        tracker.marker_frame(s.stamp_s)
        tracker.add(
            np.array([s.stamp_s]), np.array([0]), s.angular_velocity_rad_s[None], s.linear_acceleration_m_s2[None]
        )
    window = tracker.close_window(truth.times[end], truth.z[end], truth.zd[end])
    assert window is not None and window.imus.tolist() == [0] and not window.marker_gap
    bias = next(iter(session.accel_biases.values()))
    np.testing.assert_allclose(window.change_m_s2[0], bias, atol=0.01 * np.linalg.norm(bias))


def test_a_bias_is_found_and_a_gap_bridged_without_its_double_integral(
    rigid_body_model: BodyModel, biased: SimulatedSession
) -> None:
    model = rigid_body_model
    bias = np.array([biased.accel_biases[name] for name in model.imu_names])
    held, off = _run(model, biased, 0.0)
    followed, on = _run(model, biased, 1.0)
    assert not off.accel_bias.any() and off.stats.accel_bias_windows == 0
    assert np.linalg.norm(on.accel_bias - bias, axis=1).max() < 0.1 * np.linalg.norm(bias, axis=1).min()
    stats = on.stats
    assert stats.accel_bias_windows >= 25 and stats.accel_bias_clamped == 0
    assert 2 <= stats.accel_bias_windows_in_marker_gaps <= 4  # the 3 s gap's windows are not used
    assert stats.accel_bias_change_m_s2[model.imu_names[0]] == pytest.approx(np.linalg.norm(on.accel_bias[0]))
    # ½ |b| t² over the gap without the estimate (≈ 0.2-0.3 m); a tenth of that with it
    assert _gap_position_error_m(model, followed, biased) < 0.2 * _gap_position_error_m(model, held, biased)


def test_an_exact_accelerometer_keeps_its_bias_near_zero(rigid_body_model: BodyModel, exact: SimulatedSession) -> None:
    model = rigid_body_model
    held, _ = _run(model, exact, 0.0)
    followed, on = _run(model, exact, 1.0)
    assert np.linalg.norm(on.accel_bias, axis=1).max() < 0.005
    assert _gap_position_error_m(model, followed, exact) < _gap_position_error_m(model, held, exact) + 0.01


def test_markers_only_and_gyro_variants_track_nothing(rigid_body_model: BodyModel, biased: SimulatedSession) -> None:
    for variant in (Variant.MARKERS, Variant.GYRO):
        pipeline = Pipeline(rigid_body_model, PipelineConfig(variant=variant), biased.gyro_biases)
        push_in_arrival_order(pipeline, dataclasses.replace(biased, imu_samples=biased.imu_samples[:2000]))
        assert pipeline.stats.accel_bias_windows == 0 and not pipeline.accel_bias.any()


@pytest.mark.parametrize(
    "values",
    [{"window_s": -1.0}, {"gain": 0.0}, {"gain": 1.5}, {"max_change_m_s2": 0.0}, {"max_marker_gap_s": 0.0}],
)
def test_bad_values_are_refused(values: dict) -> None:
    with pytest.raises(ConfigError, match="accel_bias"):
        AccelBiasConfig(**values)
