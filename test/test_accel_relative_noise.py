"""Accelerometer noise that grows with the specific force beyond gravity (``noise.accel_relative_std``,
ekf.py ``MotionEKF._relative_accel_noise``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from biomech_ekf.bench.baselines import ekf_series
from biomech_ekf.errors import ConfigError
from biomech_ekf.estimation.ekf import FilterConfig, MotionEKF
from biomech_ekf.evaluation import score
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.observation.measurement_model import MeasurementModel
from biomech_ekf.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.parameters import check_values
from biomech_ekf.simulation import SimulationConfig, simulate_session

CONFIGURED = FilterConfig(use_message_covariance=False, accel_relative_std=0.0)  # the constant std alone
#: scale factor and cross-axis error of the miscalibrated accelerometer below (a 3-4 % MEMS part)
ACCEL_ERROR = np.array([[0.04, 0.03, 0.0], [0.0, -0.03, 0.03], [0.03, 0.0, 0.02]])


def test_the_noise_block_grows_with_the_specific_force_beyond_gravity(rigid_body_model: BodyModel) -> None:
    """``R_a + κ² |a − a_rest|² I₃`` on the accelerometer's block, the gyro's untouched; a reading of
    gravity at the predicted orientation adds nothing. ``a_rest`` read from H's root-translation
    columns equals the placements' ``−A_sᵀ g``."""
    kappa = 0.03
    ekf = MotionEKF(rigid_body_model, dataclasses.replace(CONFIGURED, accel_relative_std=kappa))
    ekf.initialise(0.0, np.array([0.0, 0.0, 1.0, 0.3, -0.2, 0.1]))
    mm = ekf.measurement_model
    mm.update(ekf.z, ekf.zd, ekf.zdd, imu_derivatives=True)
    imus = np.array([0])
    _, stack = mm.imu_jacobian_stack(imus, with_accel=True)
    at_rest = mm.accel(imus)  # gravity's reading, the body at rest
    np.testing.assert_allclose(mm.rest_specific_force(imus, stack), at_rest, atol=1e-12)
    np.testing.assert_allclose(mm.rest_specific_force(imus), at_rest, atol=1e-12)
    noise = np.diag([1e-4] * 3 + [0.0225] * 3)[None]
    unchanged = ekf._relative_accel_noise(noise, at_rest, imus, stack)
    np.testing.assert_allclose(unchanged, noise, atol=1e-12)
    extra = np.array([[6.0, -3.0, 2.0]])  # m/s², |extra| = 7
    grown = ekf._relative_accel_noise(noise, at_rest + extra, imus, stack)
    np.testing.assert_array_equal(grown[0, :3, :3], noise[0, :3, :3])
    np.testing.assert_allclose(grown[0, 3:, 3:], noise[0, 3:, 3:] + (kappa * 7.0) ** 2 * np.eye(3), rtol=1e-12)
    np.testing.assert_array_equal(noise, np.diag([1e-4] * 3 + [0.0225] * 3)[None])  # the caller's is not changed


def test_the_rest_reading_from_the_jacobian_matches_the_placements_on_the_full_body(
    full_body_model: BodyModel,
) -> None:
    """The full body at a random pose: every IMU's ``a_rest`` from H's columns equals ``−A_sᵀ g``."""
    model = full_body_model
    mm = MeasurementModel(model)
    rng = np.random.default_rng(5)
    z = np.clip(rng.normal(0.0, 0.5, model.n), model.lower_limits, model.upper_limits)
    mm.update(z, rng.normal(0.0, 1.0, model.n), rng.normal(0.0, 5.0, model.n), imu_derivatives=True)
    imus = np.arange(len(model.imus))
    _, stack = mm.imu_jacobian_stack(imus, with_accel=True)
    np.testing.assert_allclose(mm.rest_specific_force(imus, stack), mm.rest_specific_force(imus), atol=1e-12)
    assert np.allclose(np.linalg.norm(mm.rest_specific_force(imus), axis=1), 9.81)


def _rotation_error_deg(model: BodyModel, config: FilterConfig, miscalibrated: bool) -> float:
    """RMS of the rotation angle error (°) of the full variant on a fast 6 s rigid-body session
    (speed × 2), the accelerometer miscalibrated by :data:`ACCEL_ERROR` or exact."""
    session = simulate_session(
        model, SimulationConfig(duration_s=6.0, still_s=0.5, onset_s=0.5, seed=4, speed_factor=2.0, gyro_bias=False)
    )
    imus = session.imu_samples
    if miscalibrated:
        gain = np.eye(3) + ACCEL_ERROR
        imus = [dataclasses.replace(s, linear_acceleration_m_s2=gain @ s.linear_acceleration_m_s2) for s in imus]
    series, _ = ekf_series(model, session.marker_frames, imus, Variant.FULL, None, PipelineConfig(filter=config))
    truth = session.truth_series()
    result = score(series, truth, model.coordinate_kinds, model.coordinate_groups, mask=series.times_s >= 1.0)
    return float(np.sqrt(np.mean(result.rms["position"][3:6] ** 2)))  # score() reports degrees


def test_a_miscalibrated_accelerometer_on_fast_motion_costs_less_orientation(rigid_body_model: BodyModel) -> None:
    """A 3-4 % scale / cross-axis error at 2× speed: with the constant std the filter reads the
    error as tilt (0.053°); with κ = 0.03 the orientation error is smaller (0.040°), and on an
    exact accelerometer κ costs nothing here (0.0236 / 0.0235°)."""
    with_kappa = dataclasses.replace(CONFIGURED, accel_relative_std=0.03)
    constant = _rotation_error_deg(rigid_body_model, CONFIGURED, miscalibrated=True)
    relative = _rotation_error_deg(rigid_body_model, with_kappa, miscalibrated=True)
    exact = _rotation_error_deg(rigid_body_model, CONFIGURED, miscalibrated=False)
    exact_relative = _rotation_error_deg(rigid_body_model, with_kappa, miscalibrated=False)
    assert relative < 0.85 * constant, (relative, constant)
    assert exact_relative < 1.1 * exact, (exact_relative, exact)


def test_the_parameter_refuses_a_negative_or_a_whole_factor() -> None:
    for bad in (-0.01, 1.0):
        with pytest.raises(ConfigError, match=r"noise\.accel_relative_std"):
            check_values({"noise.accel_relative_std": bad})
