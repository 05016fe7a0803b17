"""The simulated subject differs from the model (issue 9), and what ``scale`` recovers of it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from biomech_ekf.bench import mismatch
from biomech_ekf.calibration.static import fit_rigid
from biomech_ekf.cli.main import main
from biomech_ekf.errors import ConfigError
from biomech_ekf.estimation.initialisation import solve_ik
from biomech_ekf.model.body_model import GROUP_JOINT, BodyModel
from biomech_ekf.observation.measurement_model import MeasurementModel
from biomech_ekf.simulation.session import SimulatedSession, SimulationConfig, simulate_session
from biomech_ekf.simulation.subject import THIGH_GAIN, joint_centre_distances_m, perturbed_subject

#: (segment, child) pairs whose joint-centre distance is the segment's length.
CHAINS = (
    ("pelvis", "torso"),
    ("l_thigh", "l_shank"),
    ("r_shank", "r_foot"),
    ("l_upper_arm", "l_forearm"),
    ("torso", "head"),
)


def _fingerprint(session: SimulatedSession) -> tuple[float, ...]:
    markers = np.array([f.positions_m for f in session.marker_frames])
    gyro = np.array([s.angular_velocity_rad_s for s in session.imu_samples])
    accel = np.array([s.linear_acceleration_m_s2 for s in session.imu_samples])
    return (
        float(np.nansum(markers)),
        float(np.nansum(markers**2)),
        float(gyro.sum()),
        float((accel**2).sum()),
        float(session.marker_truth.tau.sum()),
    )


def test_zero_mismatch_is_the_session_of_before(full_body_model: BodyModel) -> None:
    """All options 0: the very session the simulator made before the options existed (these
    figures were computed with that code, commit c57a2ec)."""
    session = simulate_session(full_body_model, SimulationConfig(duration_s=1.0, seed=3, still_s=0.3, onset_s=0.2))
    before = (8868.815106481052, 9252.25040780613, 237.39975534219462, 710481.9836689966, 84169.97511580335)
    assert _fingerprint(session) == pytest.approx(before, rel=1e-12)
    assert session.subject is full_body_model and session.soft_tissue_m.size == 0


def test_subject_lengths_and_marker_placement(full_body_model: BodyModel) -> None:
    subject = perturbed_subject(full_body_model, 0.05, 0.010, np.random.default_rng(4))
    factors = np.array(list(subject.segment_scale.values()))
    assert np.all(np.abs(factors - 1.0) <= 0.05) and np.abs(factors - 1.0).max() > 0.03
    # the URDF's joint-centre distances follow the parent segment's factor
    ratio = joint_centre_distances_m(subject.model, CHAINS) / joint_centre_distances_m(full_body_model, CHAINS)
    np.testing.assert_allclose(ratio, [subject.segment_scale[a] for a, _ in CHAINS], rtol=1e-9)
    # markers: scaled with their segment, then moved by the placement error (10 mm RMS)
    offsets = np.array(list(subject.marker_offsets_m.values()))
    assert np.sqrt(np.mean(np.sum(offsets**2, axis=1))) == pytest.approx(0.010, rel=1e-9)
    for nominal, moved in zip(full_body_model.markers, subject.model.markers, strict=True):
        expected = nominal.position_m * subject.segment_scale[nominal.segment] + subject.marker_offsets_m[nominal.label]
        np.testing.assert_allclose(moved.position_m, expected, atol=1e-12)
    # IMUs: positions scaled with the segment; the rigid case clusters are not
    for nominal, moved in zip(full_body_model.imus, subject.model.imus, strict=True):
        np.testing.assert_allclose(moved.position_m, nominal.position_m * subject.segment_scale[nominal.segment])
        np.testing.assert_array_equal(
            moved.cluster_m[next(iter(moved.cluster_m))], next(iter(nominal.cluster_m.values()))
        )
    # inertia follows the length (mass kept)
    thigh = full_body_model.pin_model.frames[full_body_model.segments["l_thigh"]].parentJoint
    k = subject.segment_scale["l_thigh"]
    assert subject.model.pin_model.inertias[thigh].mass == pytest.approx(full_body_model.pin_model.inertias[thigh].mass)
    np.testing.assert_allclose(
        subject.model.pin_model.inertias[thigh].lever, full_body_model.pin_model.inertias[thigh].lever * k
    )


@pytest.fixture(scope="module")
def sta_session(full_body_model: BodyModel) -> SimulatedSession:
    """4 s of gait with 10 mm soft tissue only, noise-free sensors, markers and IMUs at 200 Hz."""
    config = SimulationConfig(
        duration_s=3.0,
        still_s=1.0,
        onset_s=0.5,
        seed=5,
        soft_tissue_m=0.010,
        marker_rate_hz=200.0,
        marker_noise_m=0.0,
        gyro_noise_rad_s=0.0,
        accel_noise_m_s2=0.0,
        gyro_bias=False,
        dropout_probability=0.0,
    )
    return simulate_session(full_body_model, config)


def test_soft_tissue_amplitudes(full_body_model: BodyModel, sta_session: SimulatedSession) -> None:
    session = sta_session
    steady = session.marker_truth.times >= 1.5
    rms = np.sqrt(np.mean(np.sum(session.soft_tissue_m[steady] ** 2, axis=2), axis=0))
    by_label = dict(zip(session.marker_labels, rms, strict=True))
    assert by_label["LASI"] == pytest.approx(0.010, rel=1e-6)
    assert by_label["C7"] == pytest.approx(0.010, rel=1e-6)
    assert by_label["LTHI"] == pytest.approx(0.010 * THIGH_GAIN, rel=1e-6)
    assert by_label["RANK"] == pytest.approx(0.014, rel=1e-6)
    # the static stand has none; the straps (cluster markers) move, less than the skin
    assert np.abs(session.soft_tissue_m[session.marker_truth.times < 1.0]).max() == 0.0
    for spec in full_body_model.imus:
        skin = np.mean([by_label[m.label] for m in full_body_model.markers if m.segment == spec.segment])
        strap = np.array([by_label[label] for label in spec.cluster_m])
        assert np.all((strap > 0.1 * skin) & (strap < 0.6 * skin)), (spec.name, strap, skin)


def test_strap_imu_readings_are_the_derivatives_of_the_strap_pose(
    full_body_model: BodyModel, sta_session: SimulatedSession
) -> None:
    """The moving strap's gyro and accelerometer readings are those of the IMU pose its case
    markers show (central differences at 200 Hz); the rigid-mount readings are not."""
    session = sta_session
    spec = next(s for s in full_body_model.imus if s.segment == "r_thigh")
    columns = [session.marker_labels.index(label) for label in spec.cluster_m]
    local = np.array(list(spec.cluster_m.values()))
    poses = [fit_rigid(local, frame[columns])[:2] for frame in session.marker_truth_m]
    rotations = np.array([r for r, _ in poses])
    positions = np.array([t for _, t in poses])
    h = 1.0 / session.config.marker_rate_hz
    k = np.flatnonzero(session.marker_truth.times >= 1.6)[::7][:40]
    accel_fd = (positions[k + 1] - 2.0 * positions[k] + positions[k - 1]) / h**2 + np.array([0.0, 0.0, 9.81])
    accel_fd = np.einsum("kba,kb->ka", rotations[k], accel_fd)
    gyro_fd = np.array([pin.log3(rotations[i - 1].T @ rotations[i + 1]) / (2.0 * h) for i in k])
    imu = full_body_model.imu_names.index(spec.name)
    times = np.array([s.stamp_s for s in session.imu_samples[imu :: len(full_body_model.imus)]])
    rows = np.searchsorted(times, session.marker_truth.times[k] - 1e-9)
    samples = session.imu_samples[imu :: len(full_body_model.imus)]
    accel = np.array([samples[i].linear_acceleration_m_s2 for i in rows])
    gyro = np.array([samples[i].angular_velocity_rad_s for i in rows])
    assert np.abs(accel - accel_fd).max() < 0.05
    assert np.abs(gyro - gyro_fd).max() < 0.005
    rigid = MeasurementModel(full_body_model)
    rigid_gyro = []
    for i in k:
        rigid.update(session.marker_truth.z[i], session.marker_truth.zd[i], session.marker_truth.zdd[i])
        rigid_gyro.append(rigid.gyro()[imu])
    assert np.abs(np.array(rigid_gyro) - gyro_fd).max() > 0.05  # the strap's own rotation is seen


@pytest.fixture(scope="module")
def misplaced(full_body_model: BodyModel, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A subject with 10 mm placement error and ±5 % segment lengths (no soft tissue), gait after a
    3 s stand, and the models made by ``scale`` from the stand."""
    config = SimulationConfig(
        duration_s=5.0,
        still_s=mismatch.STILL_S,
        seed=2,
        marker_placement_m=0.010,
        segment_scale_fraction=0.05,
        include_cluster_markers=False,
    )
    session = simulate_session(full_body_model, config)
    out = tmp_path_factory.mktemp("scaled")
    return {
        "session": session,
        "scaled": mismatch.scaled_model(session, out / "landmarks"),
        "reference": mismatch.scaled_model(session, out / "reference", {}),
    }


def test_scale_recovers_segment_lengths(full_body_model: BodyModel, tmp_path: Path) -> None:
    """Joint-centre distances from the stand of three subjects (10 mm placement error, ±5 %):
    each closer to the subject's than the nominal model's, on average by a quarter or more
    (10 mm on the landmarks leaves ~7 mm on the joint centres)."""
    scaled, nominal = [], []
    for seed in (1, 2, 3):
        config = SimulationConfig(
            duration_s=3.1,
            still_s=3.0,
            seed=seed,
            marker_placement_m=0.010,
            segment_scale_fraction=0.05,
            include_cluster_markers=False,
        )
        session = simulate_session(full_body_model, config)
        assert session.subject is not None
        scaled.append(mismatch.length_error_mm(mismatch.scaled_model(session, tmp_path / str(seed)), session.subject))
        nominal.append(mismatch.length_error_mm(full_body_model, session.subject))
    assert all(s < n for s, n in zip(scaled, nominal, strict=True)), (scaled, nominal)
    assert np.mean(scaled) < 0.75 * np.mean(nominal), (scaled, nominal)


def test_scale_places_the_markers_on_the_subject(full_body_model: BodyModel, misplaced: dict) -> None:
    """IK residual on the subject's bone-fixed markers during gait: the nominal model's misplaced
    markers leave ~1 cm, the scaled models' a fraction of it."""
    session = misplaced["session"]
    nominal_ik_mm = mismatch.ik_residual_mm(full_body_model, session, frames=4)
    assert nominal_ik_mm > 5.0
    for model in (misplaced["scaled"], misplaced["reference"]):
        assert mismatch.ik_residual_mm(model, session, frames=4) < 0.3 * nominal_ik_mm


def _static_joint_angles_deg(model: BodyModel, session: SimulatedSession) -> np.ndarray:
    means = mismatch.static_marker_means(session)
    indices = np.array([i for i, m in enumerate(model.markers) if m.label in means])
    positions = np.array([means[model.markers[i].label] for i in indices])
    z = solve_ik(model, MeasurementModel(model), indices, positions).z
    joints = np.array([g == GROUP_JOINT for g in model.coordinate_groups])
    return np.degrees(z[joints] - session.marker_truth.z[0][joints])


def test_reference_pose_removes_the_landmark_frame_offsets(misplaced: dict) -> None:
    """Landmark frames built from misplaced markers bend the static joint angles by degrees;
    placing the markers in the reference posture's frames gives the subject's (zero) angles."""
    session = misplaced["session"]
    landmark = _static_joint_angles_deg(misplaced["scaled"], session)
    reference = _static_joint_angles_deg(misplaced["reference"], session)
    assert np.abs(landmark).max() > 2.0
    assert np.sqrt(np.mean(reference**2)) < 0.3 and np.abs(reference).max() < 1.0


def test_scale_keeps_the_templates_pelvis_frame(full_body_model: BodyModel, tmp_path: Path) -> None:
    """The project's own marker set on the model itself: the scaled pelvis is the template's, so
    the standing hip and lumbar flexion stay zero (9.5° off when the pelvis was the ASIS-PSIS
    plane, the map's tilt used for the hip centres only)."""
    config = SimulationConfig(duration_s=3.1, still_s=mismatch.STILL_S, seed=2, include_cluster_markers=False)
    session = simulate_session(full_body_model, config)
    angles = dict(
        zip(
            [
                n
                for n, g in zip(full_body_model.coordinate_names, full_body_model.coordinate_groups, strict=True)
                if g == GROUP_JOINT
            ],
            _static_joint_angles_deg(mismatch.scaled_model(session, tmp_path), session),
            strict=True,
        )
    )
    for joint in ("l_hip_flexion", "r_hip_flexion", "lumbar_flexion"):
        assert abs(angles[joint]) < 1.0, (joint, angles[joint])


def test_simulate_cli_flags(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from biomech_ekf.simulation.bag_export import TRUTH_YAML

    args = [
        "simulate",
        "--out",
        str(tmp_path / "bag"),
        "--model",
        str(mismatch.default_model_file()),
        "--duration",
        "0.5",
    ]
    flags = ["--marker-placement-mm", "10", "--segment-scale-pct", "5", "--soft-tissue-mm", "10"]
    assert main([*args, *flags]) == 0
    truth = (tmp_path / "bag" / TRUTH_YAML).read_text(encoding="utf-8")
    assert "segment_scale_fraction: 0.05" in truth and "soft_tissue_m: 0.01" in truth
    assert main([*args[:2], str(tmp_path / "bad"), *args[3:], "--segment-scale-pct", "60"]) == 2
    assert "segment_scale_fraction" in capsys.readouterr().err


def test_config_rejects_bad_mismatch() -> None:
    for field, value in (
        ("soft_tissue_m", -0.001),
        ("marker_placement_m", float("nan")),
        ("segment_scale_fraction", 0.5),
    ):
        with pytest.raises(ConfigError, match=field):
            dataclasses.replace(SimulationConfig(), **{field: value}).validate()


def test_reference_pose_names_joint_coordinates(misplaced: dict, tmp_path: Path) -> None:
    from biomech_ekf.lab_import.records import LabFileError

    for pose in ({"l_knee_flex": 0.1}, {"pelvis_tz": 0.0}):
        with pytest.raises(LabFileError, match="not joint coordinates"):
            mismatch.scaled_model(misplaced["session"], tmp_path, pose)


def test_bench_calibration_finds_the_strapped_imus() -> None:
    """The bench's static calibration (the one every mismatch row runs on) returns the calibrated
    model, its gyro biases and errors against the subject's true IMU poses; with placement error
    and skin artefact but the stand free of artefact, within a few degrees."""
    case = mismatch.MismatchCase("all", 0.010, 0.05, 0.010)
    nominal, session = mismatch.simulate_case(case, mismatch.STILL_S + 0.5)
    calibrated, gyro_bias, errors = mismatch.calibrate(nominal, session)
    assert isinstance(calibrated, BodyModel)
    assert set(gyro_bias) == set(calibrated.imu_names)
    assert np.isfinite([errors.max_deg, errors.max_mm]).all()
    assert errors.max_deg < 20.0  # the nominal model: the landmark frames inherit the misplaced markers


def test_skin_artefact_is_not_raised_into_the_accelerations_of_imu_segments(full_body_model: BodyModel) -> None:
    """10 mm skin artefact (straps 30 % of it): markers disagree with the rigid model, and the
    covariance matching read that as fast motion, raising the jerk density to 10⁴× and putting
    the artefact into z̈ (mismatch bench, full: 571 °/s² against the standard pipeline's 239).
    A coordinate of a segment whose IMU is in use stops at adaptive_max_scale_imu (30×)."""
    from biomech_ekf.bench.baselines import ekf_series
    from biomech_ekf.bench.stress import score_row
    from biomech_ekf.pipeline import PipelineConfig, Variant

    config = SimulationConfig(duration_s=5.0, still_s=1.0, onset_s=0.5, seed=2, soft_tissue_m=0.010)
    session = simulate_session(full_body_model, config)
    truth = session.truth_series()

    def mask(t: np.ndarray) -> np.ndarray:
        return (t >= 1.5) & (t <= 4.5)

    def full(**changes: float) -> tuple[float, float, np.ndarray]:
        cfg = PipelineConfig()
        cfg = dataclasses.replace(cfg, filter=dataclasses.replace(cfg.filter, **changes))
        series, pipeline = ekf_series(
            full_body_model, session.marker_frames, session.imu_samples, Variant.FULL, session.gyro_biases, cfg
        )
        row = score_row(series, truth, full_body_model, mask)
        ekf = pipeline.ekf
        return row["acceleration_deg_s2"], row["angle_deg"], ekf.process_noise_scale[ekf.imu_coordinates]

    acc, angle, scales = full()
    acc_unbounded, angle_unbounded, _ = full(adaptive_process_noise_max_imu=1.0e4)
    assert scales.size and scales.max() <= 30.0
    assert acc < 0.6 * acc_unbounded, (acc, acc_unbounded)
    assert angle <= angle_unbounded + 0.05, (angle, angle_unbounded)
