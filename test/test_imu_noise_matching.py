"""IMU noise matched to the post-fit residuals (ekf.py ``MotionEKF._match_imu_noise``, noise.imu_matching_*)."""

from __future__ import annotations

import dataclasses

import numpy as np

from biomech_ekf.bench.baselines import ekf_series
from biomech_ekf.estimation.ekf import FilterConfig, MotionEKF
from biomech_ekf.evaluation import score
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.diagnostics import statuses
from biomech_ekf.simulation import SimulationConfig, simulate_session

# the configured std the whole noise model (no noise.accel_relative_std): what the matching is measured against
CONFIGURED = FilterConfig(
    gyro_std_rad_s=0.01, accel_std_m_s2=0.15, use_message_covariance=False, accel_relative_std=0.0
)
SETTLED_S = 2.0  # scored from here (the matched factors start at 1)


def _run(model: BodyModel, gyro_noise: float, accel_noise: float, config: FilterConfig) -> tuple[dict, np.ndarray]:
    """(RMS of the rotation angle °, its rate °/s and acceleration °/s²; the matched factors) of the
    full variant on a 6 s rigid-body session with the given true IMU noise."""
    session = simulate_session(
        model,
        SimulationConfig(
            duration_s=6.0,
            still_s=0.5,
            onset_s=0.5,
            seed=3,
            gyro_noise_rad_s=gyro_noise,
            accel_noise_m_s2=accel_noise,
            gyro_bias=False,
        ),
    )
    series, pipeline = ekf_series(
        model, session.marker_frames, session.imu_samples, Variant.FULL, None, PipelineConfig(filter=config)
    )
    truth = session.truth_series()
    result = score(series, truth, model.coordinate_kinds, model.coordinate_groups, mask=series.times_s >= SETTLED_S)
    rotation = slice(3, 6)
    quantities = ("position", "velocity", "acceleration")
    errors = {q: float(np.sqrt(np.mean(result.rms[q][rotation] ** 2))) for q in quantities}
    assert pipeline.stats.imu_noise_scale is pipeline.ekf.imu_noise_scale  # the stats show the filter's
    return errors, pipeline.ekf.imu_noise_scale.copy()


def test_gyro_noise_4x_the_configured_std_is_matched_and_the_estimate_improves(rigid_body_model: BodyModel) -> None:
    """True gyro noise 0.04 rad/s against a configured 0.01: the gyro variance factor rises to
    ~16 × what the same filter matches on a gyro as noisy as configured (the residuals also carry
    the plant's own mismatch there: ~2), the accelerometer's (noise as configured) stays at 1, and
    the rotation is estimated better than with the configured std (the old filter): 0.053° against
    0.066° (0.098° when every first sample past the gate was rejected as a spike, imu_spike_ratio 1:
    noise 4× the configured put many past it)."""
    fixed, _ = _run(rigid_body_model, 0.04, 0.15, CONFIGURED)
    matching = dataclasses.replace(CONFIGURED, imu_noise_gain=0.03)
    matched, scale = _run(rigid_body_model, 0.04, 0.15, matching)
    _, scale_as_configured = _run(rigid_body_model, 0.01, 0.15, matching)
    assert 10.0 < scale[0, 0] / scale_as_configured[0, 0] < 25.0, (scale, scale_as_configured)
    assert scale[0, 1] < 1.5
    assert matched["position"] < 0.9 * fixed["position"], (matched, fixed)
    assert matched["acceleration"] < 0.6 * fixed["acceleration"], (matched, fixed)


def test_imu_noise_below_the_floor_is_matched_down_only_when_allowed(rigid_body_model: BodyModel) -> None:
    """True noise ¼ of the configured stds (gyro 0.0025 rad/s, accelerometer 0.0375 m/s²): with
    ``imu_noise_scale_min`` below 1 both variance factors go down (toward 1/16) and the estimate
    beats the floor's; with the default minimum 1 they never go below the floor."""
    fixed, _ = _run(rigid_body_model, 0.0025, 0.0375, CONFIGURED)
    down = dataclasses.replace(CONFIGURED, imu_noise_gain=0.03, imu_noise_scale_min=0.01)
    matched, scale = _run(rigid_body_model, 0.0025, 0.0375, down)
    assert scale[0, 0] < 0.25 and scale[0, 1] < 0.25, scale
    assert matched["position"] < 0.85 * fixed["position"], (matched, fixed)
    assert matched["velocity"] < 0.7 * fixed["velocity"], (matched, fixed)
    _, floor = _run(rigid_body_model, 0.0025, 0.0375, dataclasses.replace(down, imu_noise_scale_min=1.0))
    assert (floor >= 1.0).all(), floor


def test_a_spike_leaves_the_matched_noise_alone_and_snapshots_carry_it(rigid_body_model: BodyModel) -> None:
    """An isolated IMU spike is rejected before the matching sees it; the weighted sample after it
    counts with its Huber-clipped residual; snapshot / restore carry the factors, and
    /diagnostics lists them per IMU."""
    model = rigid_body_model
    ekf = MotionEKF(model, dataclasses.replace(CONFIGURED, imu_noise_gain=0.1))
    ekf.initialise(0.0, np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
    noise = np.diag([1e-4] * 3 + [0.0225] * 3)[None]
    index = np.array([0])
    still_accel = np.array([[0.0, 0.0, 9.81]])
    ekf.update_imus(index, np.zeros((1, 3)), still_accel, noise)  # settle the initial uncertainty
    before = ekf.imu_noise_scale.copy()
    spike = np.array([[50.0, 0.0, 0.0]])  # rad/s: far beyond the gate
    report = ekf.update_imus(index, spike, still_accel, noise)
    assert report.gated == [0]
    np.testing.assert_array_equal(ekf.imu_noise_scale, before)
    report = ekf.update_imus(index, spike, still_accel, noise)  # a second one in a row: weighted
    assert report.used == 1 and report.downweighted == 1
    # unclipped, its residual (most of the 50 rad/s: the sample is weighted) would take the factor
    # to the ceiling (100) at once
    assert ekf.imu_noise_scale[0, 0] < 5.0, ekf.imu_noise_scale
    snapshot = ekf.snapshot()
    scale = ekf.imu_noise_scale.copy()
    other = MotionEKF(model, ekf.config)
    other.restore(snapshot)
    np.testing.assert_array_equal(other.imu_noise_scale, scale)


def test_diagnostics_list_the_matched_factors(rigid_body_model: BodyModel) -> None:
    from biomech_ekf.pipeline import Pipeline

    pipeline = Pipeline(rigid_body_model, PipelineConfig())
    pipeline.stats.imu_noise_scale = np.array([[16.0, 1.0]])
    values = next(e.values for e in statuses(pipeline, 0.0) if e.name.endswith("filter"))
    assert values["imu_noise_scale"] == "body_imu=16/1"
