"""The mechanisms that keep the filter on motion nobody tuned it for (issue 8).

A truth past the URDF limits, fast motion, gaps without IMUs, outliers that are not motion,
numerically singular updates and non-physical states: each either tracked or refused and
counted, with the default configuration.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from biomech_ekf.bench.baselines import ekf_series
from biomech_ekf.bench.stress import StressCase, simulate_case
from biomech_ekf.cli.replay import summary_lines
from biomech_ekf.estimation.ekf import FilterConfig, MotionEKF
from biomech_ekf.evaluation import TimeSeries, score
from biomech_ekf.model.body_model import GROUP_JOINT, BodyModel
from biomech_ekf.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.parameters import default_model_file
from biomech_ekf.simulation.session import SimulatedSession, SimulationConfig, simulate_session

BEYOND_LIMITS_RAD = np.radians(20.0)


def _joint_rms_deg(model: BodyModel, series: TimeSeries, session: SimulatedSession, after_s: float) -> float:
    result = score(
        series, session.truth_series(), model.coordinate_kinds, model.coordinate_groups, mask=series.times_s >= after_s
    )
    return result.overall("position")


@pytest.fixture(scope="module", params=[1.0, 2.0], ids=["1x", "2x"])
def stress_session(request: pytest.FixtureRequest) -> tuple[float, BodyModel, SimulatedSession]:
    """The stress suite's motion (every joint up to 0.9 rad, truth up to 20° past the limits)."""
    case = StressCase("stress", default_model_file(), request.param, seed=3, beyond_limits_rad=BEYOND_LIMITS_RAD)
    _, true_model, session = simulate_case(case, duration_s=7.0)
    return request.param, true_model, session


@pytest.mark.parametrize("variant", [Variant.FULL, Variant.MARKERS])
def test_a_truth_past_the_joint_limits_is_tracked_without_reinitialisation(
    stress_session: tuple[float, BodyModel, SimulatedSession], variant: Variant
) -> None:
    speed, model, session = stress_session
    truth = session.marker_truth
    joints = np.array([g == GROUP_JOINT for g in model.coordinate_groups])
    past = ((truth.z < model.lower_limits) | (truth.z > model.upper_limits)) & joints
    assert past.any(axis=1).mean() > 0.1, "the session must leave the URDF limits"
    series, pipeline = ekf_series(model, session.marker_frames, session.imu_samples, variant, session.gyro_biases)
    assert pipeline.stats.resets == 0
    assert sum(pipeline.stats.gated_markers.values()) == 0, "no marker is an outlier here"
    rms = _joint_rms_deg(model, series, session, after_s=3.0)
    # Full fusion: the bound; markers only: a causal filter at 1 mm, well under a degree.
    assert rms <= (0.5 if variant is Variant.FULL else 1.0), f"{variant.value} {speed:g}×: {rms:.2f}°"
    # ... and where the truth is past a limit, the estimate is there too (not clamped at the limit).
    rows = np.searchsorted(truth.times, series.times_s)
    error = np.abs(series.position - truth.z[rows])[past[rows]]
    assert np.degrees(np.sqrt(np.mean(error**2))) < 2.0
    torque_bound = 3.0 * np.abs(truth.tau[:, joints]).max()
    assert np.abs(series.effort[:, joints]).max() < torque_bound


#: the oscillator's gap error at most this share of the better of holding and the decay (measured
#: when it was made the default: 7.3° against the decay's 8.5° and holding's 8.2°)
OSCILLATOR_SHARE = 0.95


def test_markers_only_gaps_stay_near_holding_the_last_pose(full_body_model: BodyModel) -> None:
    """Four 1 s forearm gaps, no IMUs: the unobserved coordinates follow the oscillator of their
    motion (the default), better than holding the last pose; with the decay alone (no oscillator)
    their velocity and acceleration decay, so the estimate stays near its last pose;
    constant-acceleration extrapolation (neither) goes far beyond it."""
    starts = (3.5, 5.3, 7.1, 8.9)
    gaps = tuple(("l_forearm", start, 1.0) for start in starts)
    session = simulate_session(full_body_model, SimulationConfig(duration_s=11.0, seed=5, gaps=gaps))
    index = full_body_model.segment_coordinates("l_forearm")
    truth = session.marker_truth

    def gap_rms(config: FilterConfig) -> tuple[float, float, MotionEKF]:
        series, pipeline = ekf_series(
            full_body_model, session.marker_frames, [], Variant.MARKERS, None, PipelineConfig(filter=config)
        )
        rows = np.searchsorted(truth.times, series.times_s)
        estimate, hold = [], []
        for start in starts:
            inside = (series.times_s >= start) & (series.times_s < start + 1.0)
            last = np.flatnonzero(series.times_s < start)[-1]
            true_z = truth.z[rows[inside]][:, index]
            estimate.append(series.position[inside][:, index] - true_z)
            hold.append(series.position[last, index] - true_z)
        rms = [float(np.sqrt(np.mean(np.concatenate(e) ** 2))) for e in (estimate, hold)]
        return rms[0], rms[1], pipeline.ekf

    oscillating, holding, ekf = gap_rms(FilterConfig())
    decaying, _, _ = gap_rms(FilterConfig(unobserved_oscillator_damping=0.0))
    extrapolating, _, _ = gap_rms(FilterConfig(unobserved_after_s=np.inf, posture_prior_std_rad=0.0))
    # A causal filter extrapolates for the frames before it knows the markers are gone (≈ 20 ms
    # and the decay's 50 ms): within 25 % of an oracle that holds the pose from the gap's start.
    assert decaying <= 1.25 * holding, f"{np.degrees(decaying):.1f}° vs hold {np.degrees(holding):.1f}°"
    assert oscillating < OSCILLATOR_SHARE * min(holding, decaying), (
        f"oscillator {np.degrees(oscillating):.1f}°, decay {np.degrees(decaying):.1f}°, hold {np.degrees(holding):.1f}°"
    )
    assert extrapolating > 3.0 * holding
    assert not ekf.unobserved.any(), "observed again after the gaps"


@pytest.mark.parametrize("speed_factor", [1.0, 4.0])
def test_the_decay_follows_the_motion_seen_before_a_total_marker_loss(
    rigid_body_model: BodyModel, speed_factor: float
) -> None:
    """All markers of a tumbling rigid body lost for 0.5 s, no IMU: its rates decay with a time
    constant of the motion seen before (0.4 × σ(ż)/σ(z̈)): at 4× the stress motion's speed
    (≈ 9 rad/s) shorter than the fixed 0.05 s, so the estimate moves less from its last pose; at
    1× longer, so it carries the motion on further."""
    start, length = 5.0, 0.5
    config = SimulationConfig(
        duration_s=7.0, seed=1, still_s=1.0, motion_style="stress", speed_factor=speed_factor,
        include_cluster_markers=False, gaps=(("all", start, length),),
    )  # fmt: skip
    session = simulate_session(rigid_body_model, config)
    rotation = slice(3, 6)

    def travel_rad(filter_config: FilterConfig) -> float:
        series, pipeline = ekf_series(
            rigid_body_model, session.marker_frames, [], Variant.MARKERS, None, PipelineConfig(filter=filter_config)
        )
        assert pipeline.stats.resets == 0
        inside = (series.times_s >= start) & (series.times_s < start + length)
        last = np.flatnonzero(series.times_s < start)[-1]
        return float(np.abs(series.position[inside][:, rotation] - series.position[last, rotation]).max())

    following = travel_rad(FilterConfig(unobserved_oscillator_damping=0.0))  # the decay alone
    fixed = travel_rad(FilterConfig(unobserved_decay_motion_ratio=0.0, unobserved_oscillator_damping=0.0))
    if speed_factor > 1.0:
        assert following < 0.8 * fixed, (following, fixed)
    else:
        assert following > 1.1 * fixed, (following, fixed)


def test_a_non_physical_estimate_is_never_published(full_body_model: BodyModel) -> None:
    """With a torque bound below what gait needs, every estimate past it is withheld, the filter
    re-initialises from the markers, and the reason is counted."""
    session = simulate_session(full_body_model, SimulationConfig(duration_s=5.0, seed=6))
    bound_nm = 20.0
    config = PipelineConfig(max_joint_torque_nm=bound_nm)
    series, pipeline = ekf_series(
        full_body_model, session.marker_frames, session.imu_samples, Variant.FULL, session.gyro_biases, config
    )
    joints = np.array([g == GROUP_JOINT for g in full_body_model.coordinate_groups])
    assert np.abs(session.marker_truth.tau[:, joints]).max() > bound_nm  # the bound is really crossed
    assert np.abs(series.effort[:, joints]).max() <= bound_nm
    assert pipeline.stats.divergences["joint torque"] > 0
    assert pipeline.stats.resets == sum(pipeline.stats.divergences.values())
    assert series.times_s.size < len(session.marker_frames)
    # ... and the replay summary says so, with the cause.
    summary = "\n".join(summary_lines(pipeline))
    assert f"reinitialised_joint_torque={pipeline.stats.divergences['joint torque']}" in summary


def _at_rest(model: BodyModel, config: FilterConfig | None = None) -> MotionEKF:
    ekf = MotionEKF(model, config or FilterConfig())
    z = model.neutral_z()
    z[2] = 1.0
    ekf.initialise(0.0, z)
    return ekf


def test_a_singular_imu_update_is_a_counted_rejection(rigid_body_model: BodyModel) -> None:
    ekf = _at_rest(rigid_body_model)
    ekf.P[:] = 0.0  # with zero noise below, every innovation covariance is exactly singular
    before = ekf.x.copy()
    report = ekf.update_imus(np.array([0]), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 6, 6)))
    assert report.rejected_numerics and report.used == 0
    np.testing.assert_array_equal(ekf.x, before)


def test_a_singular_marker_update_is_a_counted_rejection(rigid_body_model: BodyModel) -> None:
    ekf = _at_rest(rigid_body_model)
    ekf.P[:] = 0.0  # with zero marker noise, every marker's 3×3 innovation covariance is exactly singular
    before = ekf.x.copy()
    ekf.measurement_model.update_geometry(ekf.z)
    markers = np.arange(len(rigid_body_model.markers))
    positions = ekf.measurement_model.marker_positions() + 0.001
    report = ekf.update_markers(markers, positions, np.zeros(markers.size))
    assert report.rejected_numerics and report.used == 0
    np.testing.assert_array_equal(ekf.x, before)


def test_an_isolated_gyro_spike_is_rejected_a_sustained_rotation_is_weighted(rigid_body_model: BodyModel) -> None:
    ekf = _at_rest(rigid_body_model)
    noise = np.diag([0.01**2] * 3)[None]
    ekf.predict(0.005)
    ekf.update_imus(np.array([0]), np.zeros((1, 3)), None, noise)
    fast = np.array([[0.0, 0.0, 8.0]])  # 8 rad/s out of nowhere: a spike until the next sample agrees
    ekf.predict(0.010)
    spike = ekf.update_imus(np.array([0]), fast, None, noise)
    assert spike.gated == [0] and spike.used == 0
    ekf.predict(0.015)
    sustained = ekf.update_imus(np.array([0]), fast, None, noise)
    assert sustained.gated == [] and sustained.used == 1 and sustained.downweighted == 1
    assert ekf.zd[3] > 0.1  # the root yaw rate moved toward the measured rotation


def test_a_first_sample_just_past_the_gate_is_weighted_not_rejected(rigid_body_model: BodyModel) -> None:
    """Only a first sample beyond imu_spike_ratio × the gate is a spike: one just past it (where
    runs beyond the gate on real motion start) is down-weighted and used; the same sample is
    rejected with the ratio at 1 (every first sample past the gate a spike)."""
    reports = {}
    for ratio in (1.0, 10.0):
        ekf = _at_rest(rigid_body_model, FilterConfig(imu_spike_ratio=ratio))
        noise = np.diag([0.01**2] * 3)[None]
        ekf.predict(0.005)
        ekf.update_imus(np.array([0]), np.zeros((1, 3)), None, noise)
        ekf.predict(0.010)
        mm = ekf.measurement_model
        mm.update(ekf.z, ekf.zd, ekf.zdd, imu_derivatives=True)
        predicted, H = mm.imu_jacobian_stack(np.array([0]), False)
        S = H[0] @ ekf.P[: H.shape[2], : H.shape[2]] @ H[0].T + noise[0]
        unit_nis = np.linalg.solve(S, np.array([0.0, 0.0, 1.0]))[2]
        gyro = predicted.copy()
        gyro[0, 2] += np.sqrt(3.0 * ekf.config.gate_chi2_gyro / unit_nis)  # ν = 3 × the gate
        reports[ratio] = ekf.update_imus(np.array([0]), gyro, None, noise)
        np.testing.assert_allclose(reports[ratio].nis, 3.0 * ekf.config.gate_chi2_gyro, rtol=1e-6)
    assert reports[1.0].gated == [0] and reports[1.0].used == 0
    assert reports[10.0].gated == [] and reports[10.0].used == 1 and reports[10.0].downweighted == 1


def test_a_swapped_marker_is_rejected_the_others_are_used(full_body_model: BodyModel) -> None:
    model = full_body_model
    ekf = _at_rest(model)
    mm = ekf.measurement_model
    mm.update(ekf.z, ekf.zd, ekf.zdd)
    indices = mm.placed_marker_indices
    positions = mm.marker_positions().copy()
    std = np.full(indices.size, 0.002)
    for k in range(1, 21):  # settle: a filter fresh from IK is too unsure to call anything an outlier
        ekf.predict(0.01 * k)
        assert ekf.update_markers(indices, positions, std).gated == []
    swapped = int(np.flatnonzero([model.markers[i].segment == "r_thigh" for i in indices])[0])
    positions[swapped] += np.array([0.0, 0.12, 0.0])  # a ghost 12 cm off, its segment's others fine
    ekf.predict(0.21)
    report = ekf.update_markers(indices, positions, std)
    assert report.gated == [int(indices[swapped])]
    assert report.used == indices.size - 1


def test_a_gyro_held_at_its_range_is_rejected_as_clipped(rigid_body_model: BodyModel) -> None:
    """A box turning past an 8 rad/s gyro range for 0.3 s: the held samples are rejected and
    counted, and the orientation stays with the markers and the good samples."""
    model = rigid_body_model
    session = simulate_session(model, SimulationConfig(duration_s=5.0, seed=7, still_s=1.0, speed_m_s=0.0))
    range_rad_s = 0.8 * max(np.abs(s.angular_velocity_rad_s).max() for s in session.imu_samples)
    assert range_rad_s > 1.0
    clipped = [
        dataclasses.replace(s, angular_velocity_rad_s=np.clip(s.angular_velocity_rad_s, -range_rad_s, range_rad_s))
        for s in session.imu_samples
    ]
    held = sum(np.any(np.abs(s.angular_velocity_rad_s) >= range_rad_s) for s in clipped)
    assert held > 5
    config = PipelineConfig(clip_gyro_above_rad_s=0.5 * range_rad_s)
    _, pipeline = ekf_series(model, session.marker_frames, clipped, Variant.GYRO, session.gyro_biases, config)
    # every held sample from the third on (two equal values before are needed to call it clipped)
    assert 0.5 * held <= pipeline.stats.saturated_imu_samples <= held
    assert pipeline.stats.robustness()["imu_samples_clipped"] == pipeline.stats.saturated_imu_samples
    assert pipeline.stats.resets == 0


def test_rotations_one_marker_per_segment_cannot_fix_stay_bounded(full_body_model: BodyModel) -> None:
    """Markers only, one marker on each limb segment: the rotations about the segments' long axes
    are unobservable. The weak posture prior and the far-limit pull hold them; without, they wander."""
    from biomech_ekf.bench.experiments import minimal_marker_labels, reduce_frames

    model = full_body_model
    session = simulate_session(model, SimulationConfig(duration_s=6.0, seed=9))
    frames = reduce_frames(session.marker_frames, minimal_marker_labels(model), 1.0)

    def run(config: FilterConfig) -> tuple[float, int]:
        series, pipeline = ekf_series(model, frames, [], Variant.MARKERS, None, PipelineConfig(filter=config))
        return _joint_rms_deg(model, series, session, after_s=1.5), pipeline.stats.resets

    held, resets = run(FilterConfig())
    wandering, _ = run(FilterConfig(posture_prior_std_rad=0.0, joint_limit_std=0.0))
    assert resets == 0
    assert held < wandering, f"{held:.1f}° with the prior and limits, {wandering:.1f}° without"


def test_markers_noisier_than_configured_are_not_downweighted_but_an_outlier_still_is() -> None:
    """Marker noise 3× the configured std (as skin artefact makes it): the gate's robust scale keeps
    the frame's markers at full weight (without it they are down-weighted by the thousand); a marker
    8 cm off its place for 0.15 s in the same frames is rejected as often; the estimate is no worse."""
    model = BodyModel.load(default_model_file())
    config = SimulationConfig(duration_s=4.0, seed=11, marker_noise_m=0.006, include_cluster_markers=False)
    session = simulate_session(model, config)
    label = session.marker_frames[0].labels.index("RTHI")
    frames = []
    for frame in session.marker_frames:
        if 2.0 <= frame.stamp_s < 2.15:
            positions = frame.positions_m.copy()
            positions[label] += [0.08, 0.0, 0.0]
            frame = dataclasses.replace(frame, positions_m=positions)
        frames.append(frame)
    runs = {}
    for robust in (False, True):
        mode = "markers_only" if robust else "off"  # the default applies it: no IMU in use here
        # the gate alone: the variance matching, which would raise the std to the noise, held at the std
        filter_config = dataclasses.replace(FilterConfig(), gate_marker_robust_scale=mode, marker_noise_scale_max=1.0)
        series, pipeline = ekf_series(model, frames, [], Variant.MARKERS, None, PipelineConfig(filter=filter_config))
        runs[robust] = (_joint_rms_deg(model, series, session, after_s=1.0), pipeline.stats)
    (rms_plain, plain), (rms_robust, robust) = runs[False], runs[True]
    assert plain.downweighted_markers > 1000
    assert robust.downweighted_markers < plain.downweighted_markers / 4
    assert robust.marker_gate_scale > 1.2  # the last frame's: its markers fit worse than configured
    # the outlier: rejected as often as without the robust scale (its first frames; the thigh's three
    # markers then disagree among themselves), and no other marker
    assert robust.gated_markers["RTHI"] >= max(3, plain.gated_markers["RTHI"])
    assert sum(robust.gated_markers.values()) == robust.gated_markers["RTHI"]
    assert rms_robust <= rms_plain + 0.01, (rms_robust, rms_plain)


@pytest.mark.parametrize("noise_m", [0.001, 0.003], ids=["1mm", "3mm"])
def test_the_marker_variance_is_matched_to_the_noise_up_or_down(noise_m: float) -> None:
    """Markers at 1 or 3 mm under the default 2 mm std, markers only, on the stress motion: the
    matched factor on the variance reaches (noise / std)² (0.25, 2.25), and the joint accelerations
    stay within twice the IK + 6 Hz pipeline's (a causal filter against a zero-phase one). Left at
    the std, 3 mm markers were read as motion by the adaptive process noise (jerk densities 10⁴×,
    accelerations 9000 °/s², torques 90 N·m RMS)."""
    from biomech_ekf.bench.baselines import standard_pipeline

    case = StressCase(
        "stress", default_model_file(), 1.0, 8, beyond_limits_rad=BEYOND_LIMITS_RAD, marker_noise_m=noise_m
    )
    model, _, session = simulate_case(case, duration_s=7.0)
    truth = session.truth_series()

    def acceleration_rms(series: TimeSeries) -> float:
        result = score(series, truth, model.coordinate_kinds, model.coordinate_groups, mask=series.times_s >= 4.0)
        return result.overall("acceleration")

    series, pipeline = ekf_series(model, session.marker_frames, [], Variant.MARKERS, None, PipelineConfig())
    expected = (noise_m / FilterConfig().marker_std_m) ** 2
    assert pipeline.ekf.marker_noise_scale == pytest.approx(expected, rel=0.15)
    assert pipeline.stats.resets == 0
    assert acceleration_rms(series) < 2.0 * acceleration_rms(standard_pipeline(model, session.marker_frames))


def test_the_lower_quartile_is_numpys() -> None:
    from biomech_ekf.estimation.ekf import _lower_quartile

    rng = np.random.default_rng(0)
    for size in (1, 2, 3, 8, 9, 47, 48):
        values = rng.chisquare(3, size)
        assert _lower_quartile(values) == pytest.approx(float(np.quantile(values, 0.25)), rel=1e-12)


def test_a_filter_started_mid_motion_fuses_the_first_imu_samples_by_their_gyros() -> None:
    """Started (or re-initialised) in fast motion, the IK gives the pose and ż = z̈ = 0: the first
    IMU update fuses the gyros alone (they set ż; an accelerometer linearised at ż = 0 bent the
    pose: 3.1° in the first 0.1 s at 3×, the gyro variant 0.3°), counted; the accelerometers from
    the next update on."""
    case = StressCase("stress", default_model_file(), 3.0, seed=2)
    _, true_model, session = simulate_case(case, duration_s=5.0)
    start_s = 4.3  # in the motion, 1.3 s after the stand
    frames = [f for f in session.marker_frames if f.stamp_s >= start_s]
    samples = [s for s in session.imu_samples if s.stamp_s >= start_s]
    errors = {}
    for variant in (Variant.FULL, Variant.GYRO):
        series, pipeline = ekf_series(true_model, frames, samples, variant, session.gyro_biases)
        assert pipeline.stats.resets == 0
        if variant is Variant.FULL:
            assert pipeline.stats.accel_samples_after_init == len(true_model.imus)
            assert any("left out of each IMU's first update" in line for line in summary_lines(pipeline))
        first = series.times_s < start_s + 0.1
        errors[variant] = score(
            series, session.truth_series(), true_model.coordinate_kinds, true_model.coordinate_groups, mask=first
        ).overall("position")
    assert pipeline.stats.accel_samples_after_init == 0  # the gyro variant has no accelerometer to leave out
    assert errors[Variant.FULL] <= 1.5 * errors[Variant.GYRO], errors
