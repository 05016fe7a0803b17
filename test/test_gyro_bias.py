"""``gyro_bias.*`` (pipeline/gyro_bias.py): a gyro bias that moves after the calibration is followed
from the filter's turns; a steady one stays where the calibration put it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest
from pipeline_runs import push_in_arrival_order

from biomech_ekf.errors import ConfigError
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.gyro_bias import GyroBiasConfig
from biomech_ekf.pipeline.pipeline import Pipeline
from biomech_ekf.simulation.session import SimulatedSession, SimulationConfig, simulate_session

STEP_S = 2.0
STEP_RAD_S = np.array([0.012, -0.015, 0.008])  # |b| 0.021 rad/s


@pytest.fixture(scope="module")
def session(rigid_body_model: BodyModel) -> SimulatedSession:
    config = SimulationConfig(duration_s=36.0, still_s=1.0, onset_s=0.5, seed=5, motion_style="stress")
    return simulate_session(rigid_body_model, config)


def _stepped(session: SimulatedSession) -> SimulatedSession:
    """Every IMU's bias moved by STEP_RAD_S (its own frame) at STEP_S, after the calibration."""
    samples = [
        dataclasses.replace(s, angular_velocity_rad_s=s.angular_velocity_rad_s + STEP_RAD_S * (s.stamp_s >= STEP_S))
        for s in session.imu_samples
    ]
    return dataclasses.replace(session, imu_samples=samples)


def _run(model: BodyModel, session: SimulatedSession, bias: GyroBiasConfig, variant: Variant = Variant.FULL):
    pipeline = Pipeline(model, PipelineConfig(variant=variant, gyro_bias=bias), session.gyro_biases)
    return push_in_arrival_order(pipeline, session), pipeline


def _orientation_error_deg(model: BodyModel, estimates, session: SimulatedSession, from_s: float) -> float:
    """RMS angle (°) between the estimated and the true orientation of the body (the rigid body's
    last joint) from ``from_s``."""
    data = model.create_data()
    body = model.pin_model.njoints - 1
    row = {round(float(t), 6): k for k, t in enumerate(session.marker_truth.times)}

    def rotation(z: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(model.pin_model, data, model.q_from_z(z))
        return data.oMi[body].rotation.copy()

    angles = [
        np.linalg.norm(pin.log3(rotation(e.position).T @ rotation(session.marker_truth.z[row[round(e.stamp_s, 6)]])))
        for e in estimates
        if e.stamp_s >= from_s
    ]
    return float(np.degrees(np.sqrt(np.mean(np.square(angles)))))


@pytest.mark.parametrize("variant", [Variant.FULL, Variant.GYRO])
def test_a_bias_step_after_the_calibration_is_followed(
    rigid_body_model: BodyModel, session: SimulatedSession, variant: Variant
) -> None:
    model = rigid_body_model
    stepped = _stepped(session)
    held, off = _run(model, stepped, GyroBiasConfig(window_s=0.0), variant)
    followed, on = _run(model, stepped, GyroBiasConfig(), variant)
    truth = np.array([session.gyro_biases[name] for name in model.imu_names]) + STEP_RAD_S
    assert np.linalg.norm(off.gyro_bias - truth, axis=1).max() > 0.9 * np.linalg.norm(STEP_RAD_S)
    assert np.linalg.norm(on.gyro_bias - truth, axis=1).max() < 0.25 * np.linalg.norm(STEP_RAD_S)
    stats = on.stats
    assert stats.gyro_bias_windows >= 3 and stats.gyro_bias_clamped == 0
    name = model.imu_names[0]
    assert stats.gyro_bias_change_rad_s[name] == pytest.approx(np.linalg.norm(STEP_RAD_S), rel=0.3)
    late = 20.0  # after a few windows
    assert _orientation_error_deg(model, followed, stepped, late) < 0.7 * _orientation_error_deg(
        model, held, stepped, late
    )
    from biomech_ekf.cli.replay import summary_lines
    from biomech_ekf.pipeline import diagnostics

    assert any("gyro_bias.window_s" in line for line in summary_lines(on))
    assert diagnostics.statuses(on)[-1].values["gyro_bias_windows"] == str(stats.gyro_bias_windows)


def test_a_steady_bias_stays_calibrated_and_the_estimates_hold(
    rigid_body_model: BodyModel, session: SimulatedSession
) -> None:
    model = rigid_body_model
    off_estimates, _ = _run(model, session, GyroBiasConfig(window_s=0.0))
    on_estimates, on = _run(model, session, GyroBiasConfig())
    truth = np.array([session.gyro_biases[name] for name in model.imu_names])
    assert np.linalg.norm(on.gyro_bias - truth, axis=1).max() < 0.002  # rad/s
    before = _orientation_error_deg(model, off_estimates, session, 2.0)
    after = _orientation_error_deg(model, on_estimates, session, 2.0)
    assert after < 1.1 * before, (before, after)


def test_a_gap_in_an_imu_skips_its_window_and_markers_only_tracks_nothing(
    rigid_body_model: BodyModel, session: SimulatedSession
) -> None:
    model = rigid_body_model
    gapped = dataclasses.replace(session, imu_samples=[s for s in session.imu_samples if not 7.2 <= s.stamp_s < 7.7])
    _, pipeline = _run(model, gapped, GyroBiasConfig())
    assert pipeline.stats.gyro_bias_skipped >= 1
    _, markers = _run(model, session, GyroBiasConfig(), Variant.MARKERS)
    assert markers.stats.gyro_bias_windows == 0


def test_the_change_is_held_within_its_bound_counted(rigid_body_model: BodyModel, session: SimulatedSession) -> None:
    model = rigid_body_model
    _, pipeline = _run(model, _stepped(session), GyroBiasConfig(max_change_rad_s=0.005))
    truth = np.array([session.gyro_biases[name] for name in model.imu_names])
    assert np.linalg.norm(pipeline.gyro_bias - truth, axis=1).max() <= 0.005 + 1e-12
    assert pipeline.stats.gyro_bias_clamped >= 1
    assert pipeline.stats.robustness()["gyro_biases_clamped"] == pipeline.stats.gyro_bias_clamped


@pytest.mark.parametrize("values", [{"window_s": -1.0}, {"gain": 0.0}, {"gain": 1.5}, {"max_change_rad_s": 0.0}])
def test_a_broken_setting_is_refused_with_what_to_do(values: dict) -> None:
    with pytest.raises(ConfigError, match="gyro_bias"):
        GyroBiasConfig(**values)


def test_the_turn_and_its_transport_match_the_step_by_step_product_and_the_bias_they_see() -> None:
    """G = Δ₁ ⋯ Δ_K and M (composed in blocks) equal the sample-by-sample recursion
    (G ← G Δ, M ← Δᵀ M + I dt), and a small bias b on every rate turns G by exp([M b]×)."""
    from biomech_ekf.geometry import rotation_exp, rotation_log
    from biomech_ekf.pipeline.gyro_bias import _BLOCK, _turn_and_transport

    rng = np.random.default_rng(2)
    K = 3 * _BLOCK
    t = np.arange(K) * 0.005
    rates = np.stack([4.0 * np.sin(3.0 * t + p) for p in (0.0, 1.0, 2.0)], axis=1)[None]  # up to 4 rad/s
    dt = np.full((1, K), 0.005)
    dt[0, : _BLOCK // 2] = 0.0  # padding at the front is the identity
    G, M = _turn_and_transport(rates, dt)
    G_ref, M_ref = np.eye(3), np.zeros((3, 3))
    for step, h in zip(rotation_exp(rates[0] * dt[0, :, None]), dt[0], strict=True):
        G_ref, M_ref = G_ref @ step, step.T @ M_ref + np.eye(3) * h
    np.testing.assert_allclose(G[0], G_ref, atol=1e-12)
    np.testing.assert_allclose(M[0], M_ref, atol=1e-12)
    bias = 1e-3 * rng.normal(size=3)
    G_biased, _ = _turn_and_transport(rates + bias, dt)
    seen = rotation_log((G[0].T @ G_biased[0])[None])[0]
    np.testing.assert_allclose(seen, M[0] @ bias, atol=0.02 * np.linalg.norm(M[0] @ bias))


def test_an_imu_saturated_in_a_window_is_skipped_there(rigid_body_model: BodyModel, session: SimulatedSession) -> None:
    """A rate beyond the gyro's range (gating.gyro_range_rad_s) is unknown: the window skips the IMU
    rather than read the held rate as a bias."""
    from biomech_ekf.estimation.ekf import FilterConfig

    model = rigid_body_model
    speeds = np.array([np.abs(s.angular_velocity_rad_s).max() for s in session.imu_samples])
    range_rad_s = float(np.quantile(speeds[speeds > 0.5], 0.9))  # the fastest tenth of the motion saturates
    config = PipelineConfig(filter=FilterConfig(gyro_range_rad_s=range_rad_s), gyro_bias=GyroBiasConfig())
    pipeline = Pipeline(model, config, session.gyro_biases)
    push_in_arrival_order(pipeline, session)
    assert pipeline.stats.saturated_gyro_samples > 0
    assert pipeline.stats.gyro_bias_skipped >= pipeline.stats.gyro_bias_windows - 1 >= 3
    truth = np.array([session.gyro_biases[name] for name in model.imu_names])
    assert np.linalg.norm(pipeline.gyro_bias - truth, axis=1).max() < 0.002
