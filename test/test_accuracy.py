"""Estimates against ground truth on simulated sessions, for the three variants."""

from __future__ import annotations

import numpy as np
import pytest

from biomech_ekf.dynamics.inverse_dynamics import ForcePlate, InverseDynamics
from biomech_ekf.evaluation import TimeSeries, score, series_from_estimates
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant
from biomech_ekf.simulation.session import SimulatedSession, SimulationConfig, simulate_session

GAP = ("l_forearm", 4.5, 2.0)


@pytest.fixture(scope="module")
def gait_session(full_body_model: BodyModel) -> SimulatedSession:
    return simulate_session(full_body_model, SimulationConfig(duration_s=7.5, seed=2, gaps=(GAP,)))


@pytest.fixture(scope="module")
def estimates(full_body_model: BodyModel, gait_session: SimulatedSession) -> dict[Variant, TimeSeries]:
    measurements = sorted(gait_session.marker_frames + gait_session.imu_samples, key=lambda m: m.stamp_s)
    out = {}
    for variant in Variant:
        pipeline = Pipeline(full_body_model, PipelineConfig(variant=variant), gait_session.gyro_biases)
        produced = []
        for measurement in measurements:
            produced += pipeline.push(measurement, measurement.stamp_s)
        produced += pipeline.flush()
        assert pipeline.stats.numerical_rejections == 0
        out[variant] = series_from_estimates(produced)
    return out


def _scores(model: BodyModel, session: SimulatedSession, series: TimeSeries) -> tuple[float, float, float]:
    """(angle RMS outside the gap, angle RMS of the gapped joint inside it, acceleration RMS outside)."""
    t = series.times_s
    segment, start, duration = GAP
    inside = (t >= start) & (t < start + duration)
    after = (t >= start + duration) & (t < start + duration + 1.0)  # re-acquisition, not scored
    outside = (t >= 0.5) & ~inside & ~after
    kinds, groups = model.coordinate_kinds, model.coordinate_groups
    truth = session.truth_series()
    general = score(series, truth, kinds, groups, mask=outside)
    names = tuple(model.coordinate_names[i] for i in model.segment_coordinates(segment))
    sub = tuple(model.coordinate_index(n) for n in names)
    gap = score(series.columns(names), truth, tuple(kinds[i] for i in sub), tuple(groups[i] for i in sub), mask=inside)
    return general.overall("position"), gap.overall("position"), general.overall("acceleration")


@pytest.mark.parametrize("variant", [Variant.FULL, Variant.GYRO])
def test_imu_variants_track_within_1_deg_and_through_a_2_s_gap_within_3_deg(
    full_body_model: BodyModel, gait_session: SimulatedSession, estimates: dict[Variant, TimeSeries], variant: Variant
) -> None:
    angle, in_gap, _ = _scores(full_body_model, gait_session, estimates[variant])
    assert angle <= 1.0, f"{variant.value}: joint-angle RMS {angle:.3f}° outside the gap"
    assert in_gap <= 3.0, f"{variant.value}: elbow RMS {in_gap:.3f}° inside the 2 s forearm gap"


def test_markers_only_tracks_but_loses_the_occluded_segment(
    full_body_model: BodyModel, gait_session: SimulatedSession, estimates: dict[Variant, TimeSeries]
) -> None:
    series = estimates[Variant.MARKERS]
    angle, in_gap, _ = _scores(full_body_model, gait_session, series)
    assert angle <= 1.0
    assert in_gap > 3.0  # the paper's point: without IMUs nothing carries the forearm through the gap
    # ... and it re-acquires the forearm within 50 ms of the markers' return
    segment, start, duration = GAP
    names = tuple(full_body_model.coordinate_names[i] for i in full_body_model.segment_coordinates(segment))
    index = [full_body_model.coordinate_index(n) for n in names]
    t = series.times_s
    back = (t >= start + duration + 0.05) & (t < start + duration + 1.0)
    truth = gait_session.marker_truth
    rows = np.searchsorted(truth.times, t[back])
    error = np.degrees(series.position[back][:, index] - truth.z[rows][:, index])
    assert np.sqrt(np.mean(error**2)) < 1.0


def test_accelerometers_improve_accelerations(
    full_body_model: BodyModel, gait_session: SimulatedSession, estimates: dict[Variant, TimeSeries]
) -> None:
    accelerations = {v: _scores(full_body_model, gait_session, s)[2] for v, s in estimates.items()}
    assert accelerations[Variant.FULL] < accelerations[Variant.GYRO] < accelerations[Variant.MARKERS]
    assert accelerations[Variant.FULL] < 100.0  # deg/s², against peaks of ~2500 deg/s² at the knee


def test_torques_equal_pinocchio_rnea_on_the_ground_truth(
    full_body_model: BodyModel, gait_session: SimulatedSession
) -> None:
    import pinocchio as pin

    truth = gait_session.marker_truth
    dynamics = InverseDynamics(full_body_model)
    data = full_body_model.create_data()
    for k in range(0, truth.times.size, 97):
        z, zd, zdd = truth.z[k], truth.zd[k], truth.zdd[k]
        ours = dynamics.torques(z, zd, zdd)
        reference = pin.rnea(full_body_model.pin_model, data, full_body_model.q_from_z(z), zd, zdd)
        np.testing.assert_allclose(ours, reference, atol=1e-9)
        np.testing.assert_allclose(ours, truth.tau[k], atol=1e-6)


def test_force_plate_wrenches_cancel_the_root_residual(full_body_model: BodyModel) -> None:
    """Plates in the world frame (wrench about the origin), as the simulator writes them."""
    session = simulate_session(full_body_model, SimulationConfig(duration_s=4.0, seed=4, force_plates=True))
    plates = tuple(
        ForcePlate(name, segment, np.zeros(3), np.eye(3)) for name, segment in session.plate_segments.items()
    )
    dynamics = InverseDynamics(full_body_model, plates)
    truth = session.marker_truth
    by_stamp: dict[float, list] = {}
    for sample in session.wrench_samples:
        by_stamp.setdefault(sample.stamp_s, []).append(sample)
    checked = 0
    for k in range(0, truth.times.size, 23):
        for sample in by_stamp.get(truth.times[k], []):
            dynamics.set_wrench(sample.plate, sample.force_n, sample.torque_nm)
        tau = dynamics.torques(truth.z[k], truth.zd[k], truth.zdd[k])
        if truth.times[k] in by_stamp:
            checked += 1
            np.testing.assert_allclose(tau[:6], 0.0, atol=1e-6)  # the plates explain the motion
            np.testing.assert_allclose(tau, truth.tau[k], atol=1e-6)
    assert checked > 5
