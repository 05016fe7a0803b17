"""IMU calibration on simulated sessions with known (deliberately wrong in the model) IMU poses."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml

from biomech_ekf.calibration import (
    StaticConfig,
    WindowCollector,
    calibrate_bag,
    calibrate_functional,
    calibrate_static,
    collect_window,
    combine,
    load_calibration,
    save_calibration,
)
from biomech_ekf.calibration.functional import solve_wahba
from biomech_ekf.errors import CalibrationError
from biomech_ekf.geometry import fit_rigid, quaternion_xyzw, rigid_fit_rotation_std, rotation_angle_deg, rotation_log
from biomech_ekf.measurements import ImuSample, MarkerFrame
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline.pipeline import Pipeline, PipelineConfig, Variant
from biomech_ekf.simulation import SimulationConfig, simulate_session

ROOT = Path(__file__).resolve().parents[1]
RIGID = ROOT / "config" / "models" / "rigid_body" / "rigid_body.yaml"
IMU = "body_imu"
STATIC = (0.0, 2.4)  # the simulator holds the start pose for still_s = 2.5 s
MOVING = (2.5, 8.0)

# True IMU placements, far from the model's nominal one: rotations up to 180° about assorted
# axes, offsets up to 10 cm.
PLACEMENTS = {
    "x180": ((1.0, 0.0, 0.0), 180.0, (0.10, 0.0, 0.0)),
    "xyz120": ((1.0, 1.0, 1.0), 120.0, (-0.05, 0.08, 0.03)),
    "skew175": ((0.3, -1.0, 2.0), 175.0, (0.06, -0.07, 0.04)),
    "y90": ((0.0, 1.0, 0.0), 90.0, (0.0, -0.03, -0.10)),
}


def _rotation(axis, degrees) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    return pin.exp3(axis / np.linalg.norm(axis) * np.radians(degrees))


@pytest.fixture(scope="module")
def model() -> BodyModel:
    return BodyModel.load(RIGID)


def _true_model(model: BodyModel, key: str) -> BodyModel:
    axis, degrees, offset = PLACEMENTS[key]
    spec = replace(
        model.imus[0],
        position_m=np.array(offset, dtype=float),
        orientation_xyzw=quaternion_xyzw(_rotation(axis, degrees)),
    )
    return model.with_imus((spec,))


_SESSIONS: dict = {}


def _session(model: BodyModel, key: str, seed: int = 1):
    if (key, seed) not in _SESSIONS:
        truth = _true_model(model, key)
        _SESSIONS[key, seed] = (truth, simulate_session(truth, SimulationConfig(duration_s=8.0, seed=seed)))
    return _SESSIONS[key, seed]


def _errors(entry, truth: BodyModel, session) -> tuple[float, float, float]:
    spec = truth.imus[0]
    return (
        rotation_angle_deg(entry.rotation.T @ spec.rotation),
        float(np.linalg.norm(entry.position_m - spec.position_m)),
        float(np.linalg.norm(entry.gyro_bias_rad_s - session.gyro_biases[spec.name])),
    )


# ---------------------------------------------------------------------- static, with clusters
@pytest.mark.parametrize("key", sorted(PLACEMENTS))
def test_static_cluster_calibration_recovers_the_true_pose(model: BodyModel, key: str) -> None:
    truth, session = _session(model, key)
    window = collect_window(session.measurements, *STATIC)
    result = calibrate_static(model, window.marker_frames, window.imu_samples)
    entry = result.imus[0]
    angle, position, bias = _errors(entry, truth, session)
    assert entry.method == "static-cluster"
    assert angle <= 1.0
    assert position <= 0.005
    assert bias <= 0.005
    assert entry.gravity_angle_deg < 1.0
    assert not entry.warnings


def test_moving_subject_is_refused_with_the_numbers(model: BodyModel) -> None:
    _, session = _session(model, "x180")
    window = collect_window(session.measurements, 1.5, 4.5)
    with pytest.raises(
        CalibrationError,
        match=r"'body' markers moved \d+\.\d mm during the window \(limit 5\.0 mm, beyond their \d\.\d mm noise\)",
    ):
        calibrate_static(model, window.marker_frames, window.imu_samples)
    with pytest.raises(CalibrationError, match=r"IMU 'body_imu' gyro spread \d+\.\d+ rad/s"):
        calibrate_static(model, window.marker_frames, window.imu_samples)


def test_missing_cluster_marker_is_named(model: BodyModel) -> None:
    _, session = _session(model, "x180")
    window = collect_window(session.measurements, *STATIC)
    frames = []
    for frame in window.marker_frames:
        keep = [i for i, label in enumerate(frame.labels) if label != "body_imu_c2"]
        frames.append(replace(frame, labels=tuple(frame.labels[i] for i in keep), positions_m=frame.positions_m[keep]))
    with pytest.raises(CalibrationError, match=r"IMU 'body_imu': cluster marker 'body_imu_c2' in 0 %"):
        calibrate_static(model, frames, window.imu_samples)


def test_silent_imu_is_named(model: BodyModel) -> None:
    _, session = _session(model, "x180")
    window = collect_window(session.measurements, *STATIC)
    with pytest.raises(CalibrationError, match=r"IMU 'body_imu' \(frame_id 'body_imu'\) sent nothing"):
        calibrate_static(model, window.marker_frames, [])


def test_short_window_and_unknown_labels(model: BodyModel) -> None:
    _, session = _session(model, "x180")
    window = collect_window(session.measurements, 0.0, 0.3)  # below StaticConfig.min_duration_s
    with pytest.raises(CalibrationError, match=r"too short: its marker frames span 0\.30 s"):
        calibrate_static(model, window.marker_frames, window.imu_samples)
    window = collect_window(session.measurements, *STATIC)
    renamed = [replace(f, labels=tuple(f"X{label}" for label in f.labels)) for f in window.marker_frames]
    with pytest.raises(CalibrationError, match="is a marker of model 'rigid_body'"):
        calibrate_static(model, renamed, window.imu_samples)
    extra = [
        replace(f, labels=(*f.labels, "stray"), positions_m=np.vstack([f.positions_m, [[1.0, 2.0, 3.0]]]))
        for f in window.marker_frames
    ]
    result = calibrate_static(model, extra, window.imu_samples)
    assert any("'stray'" in w for w in result.warnings)


def test_gravity_check_refuses_a_wrong_cluster_geometry(model: BodyModel) -> None:
    _, session = _session(model, "x180")
    window = collect_window(session.measurements, *STATIC)
    # The cluster geometry given in a frame rotated by 90° from the IMU frame: the fitted pose is
    # consistent with the markers but the accelerometer disagrees.
    spec = model.imus[0]
    turned = {k: _rotation((1, 0, 0), 90.0) @ v for k, v in spec.cluster_m.items()}
    wrong = model.with_imus((replace(spec, cluster_m=turned),))
    with pytest.raises(CalibrationError, match=r"IMU 'body_imu': the mean accelerometer points 90\.\d° away"):
        calibrate_static(wrong, window.marker_frames, window.imu_samples)


# ---------------------------------------------------------------------- static, without clusters
def _without_cluster(model: BodyModel) -> BodyModel:
    return model.with_imus((replace(model.imus[0], cluster_m={}),))


def test_static_gravity_plus_segment_heading(model: BodyModel) -> None:
    truth, session = _session(model, "y90")
    window = collect_window(session.measurements, *STATIC)
    bare = _without_cluster(model)
    result = calibrate_static(bare, window.marker_frames, window.imu_samples)
    entry = result.imus[0]
    assert entry.method == "static-gravity+segment-heading"
    assert not entry.position_calibrated
    assert any("heading" in flag for flag in entry.ill_conditioned)
    # Gravity is matched: the calibrated and the true IMU agree on the segment's up direction.
    R_seg = result.segment_rotations["body"]
    up_true = (R_seg @ truth.imus[0].rotation).T @ [0, 0, 1]
    up_cal = (R_seg @ entry.rotation).T @ [0, 0, 1]
    assert np.degrees(np.arccos(np.clip(up_true @ up_cal, -1, 1))) < 1.0
    assert entry.gravity_angle_deg < 0.5


def test_static_from_the_imu_orientation(model: BodyModel) -> None:
    truth, session = _session(model, "skew175")
    window = collect_window(session.measurements, *STATIC)
    # The IMU reports its orientation in a reference frame aligned with the mocap world.
    data = truth.create_data()
    pin.framesForwardKinematics(truth.pin_model, data, truth.q_from_z(session.imu_truth.z[0]))
    world = data.oMf[truth.segments["body"]].rotation @ truth.imus[0].rotation
    q = quaternion_xyzw(world)
    samples = [replace(s, orientation_xyzw=q) for s in window.imu_samples]
    bare = _without_cluster(model)
    result = calibrate_static(bare, window.marker_frames, samples, StaticConfig(heading="message"))
    entry = result.imus[0]
    assert entry.method == "static-imu-orientation"
    assert rotation_angle_deg(entry.rotation.T @ truth.imus[0].rotation) < 1.0
    # Without orientation in the messages it falls back to gravity + segment heading, saying so.
    result = calibrate_static(bare, window.marker_frames, window.imu_samples, StaticConfig(heading="message"))
    assert result.imus[0].method == "static-gravity+segment-heading"
    assert any("no orientation" in w for w in result.imus[0].warnings)


# ---------------------------------------------------------------------- functional
@pytest.mark.parametrize("key", ["xyz120", "skew175"])
def test_functional_calibration_recovers_the_true_pose(model: BodyModel, key: str) -> None:
    truth, session = _session(model, key)
    bare = _without_cluster(model)
    static = calibrate_static(bare, *_window_lists(session, STATIC))
    moving = collect_window(session.measurements, *MOVING)
    result = calibrate_functional(bare, moving.marker_frames, moving.imu_samples, gyro_bias_rad_s=static.gyro_bias)
    entry = result.imus[0]
    angle, position, bias = _errors(entry, truth, session)
    assert angle <= 2.0
    assert position <= 0.01
    assert bias <= 0.005
    assert not entry.ill_conditioned
    assert entry.residuals["gyro_rms_rad_s"] < 0.2
    assert entry.residuals["wahba_s2_s1"] > 0.1
    # Bias estimated jointly when no static window is given.
    free = calibrate_functional(bare, moving.marker_frames, moving.imu_samples).imus[0]
    assert free.method == "functional+bias"
    assert _errors(free, truth, session)[2] <= 0.005
    # Combined with the static result: functional pose, static bias, gravity angle recomputed.
    calib = combine(bare, static, result)
    combined = calib.imu(IMU)
    assert combined.method == "functional"
    assert combined.gravity_angle_deg < 2.0
    np.testing.assert_allclose(combined.gyro_bias_rad_s, static.gyro_bias[IMU])


def _window_lists(session, span):
    window = collect_window(session.measurements, *span)
    return window.marker_frames, window.imu_samples


class _SpinAboutZ:
    """A rigid-body motion turning about the world vertical only (a one-axis movement)."""

    still_s = 0.0

    def __init__(self, model: BodyModel) -> None:
        self.index = model.coordinate_index("root_rz")
        self.n = model.n

    def __call__(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        z, zd, zdd = (np.zeros((t.size, self.n)) for _ in range(3))
        w = 2.0 * np.pi * 0.7
        z[:, self.index] = 1.0 * np.sin(w * t)
        zd[:, self.index] = w * np.cos(w * t)
        zdd[:, self.index] = -(w**2) * np.sin(w * t)
        z[:, 2] = 1.0
        return z, zd, zdd


def test_functional_single_axis_movement_is_refused(model: BodyModel) -> None:
    truth = _true_model(model, "xyz120")
    session = simulate_session(truth, SimulationConfig(duration_s=4.0, seed=3), motion=_SpinAboutZ(truth))
    frames, samples = _window_lists(session, (0.0, 4.0))
    with pytest.raises(CalibrationError, match=r"rotated about one axis only, \([-+]0\.00, [-+]0\.00, [-+]1\.00\)"):
        calibrate_functional(model, frames, samples, gyro_bias_rad_s=session.gyro_biases)


def test_solve_wahba_and_fit_rigid_exact() -> None:
    rng = np.random.default_rng(0)
    R = _rotation((0.2, 0.5, -1.0), 170.0)
    measured = rng.normal(size=(50, 3))
    bias = np.array([0.01, -0.02, 0.03])
    reference = (measured - bias) @ R.T
    R_hat, b_hat, _ = solve_wahba(reference, measured, None)
    assert rotation_angle_deg(R_hat.T @ R) < 1e-6
    np.testing.assert_allclose(b_hat, bias, atol=1e-9)
    local = rng.normal(size=(4, 3)) * 0.05
    R_fit, t_fit, rms = fit_rigid(local, local @ R.T + [1.0, 2.0, 3.0])
    assert rotation_angle_deg(R_fit.T @ R) < 1e-6 and rms < 1e-12
    np.testing.assert_allclose(t_fit, [1.0, 2.0, 3.0], atol=1e-12)


# ---------------------------------------------------------------------- file
def test_calibration_file_round_trip(model: BodyModel, tmp_path: Path) -> None:
    _, session = _session(model, "xyz120")
    calib = combine(model, calibrate_static(model, *_window_lists(session, STATIC)))
    path = save_calibration(calib, tmp_path / "sub" / "calibration.yaml")
    loaded = load_calibration(path, model)
    assert loaded.model_name == calib.model_name == "rigid_body"
    assert loaded.created_iso == calib.created_iso
    a, b = calib.imu(IMU), loaded.imu(IMU)
    np.testing.assert_allclose(b.position_m, a.position_m, atol=1e-12)
    np.testing.assert_allclose(b.orientation_xyzw, a.orientation_xyzw, atol=1e-12)
    np.testing.assert_allclose(b.gyro_bias_rad_s, a.gyro_bias_rad_s, atol=1e-12)
    assert (b.method, b.residuals.keys(), b.gravity_angle_deg) == (a.method, a.residuals.keys(), a.gravity_angle_deg)
    assert loaded.window_start_s == calib.window_start_s and loaded.window_end_s == calib.window_end_s
    specs = loaded.imu_specs(model)
    assert specs[0].name == IMU and specs[0].frame_id == model.imus[0].frame_id
    assert set(loaded.gyro_bias) == {IMU}
    assert "body_imu on body [static-cluster]" in loaded.summary()


def test_calibration_file_that_does_not_match_the_model_is_refused(model: BodyModel, tmp_path: Path) -> None:
    _, session = _session(model, "xyz120")
    path = save_calibration(
        combine(model, calibrate_static(model, *_window_lists(session, STATIC))), tmp_path / "c.yaml"
    )
    doc = yaml.safe_load(path.read_text())
    ghost = dict(doc, imus={"ghost_imu": doc["imus"][IMU]})
    (tmp_path / "ghost.yaml").write_text(yaml.safe_dump(ghost))
    with pytest.raises(CalibrationError, match=r"ghost\.yaml: IMU 'ghost_imu' is not in model 'rigid_body'"):
        load_calibration(tmp_path / "ghost.yaml", model)
    moved = dict(doc, imus={IMU: dict(doc["imus"][IMU], segment="pelvis")})
    (tmp_path / "moved.yaml").write_text(yaml.safe_dump(moved))
    with pytest.raises(CalibrationError, match=r"moved\.yaml: IMU 'body_imu' is on segment 'pelvis' in the file"):
        load_calibration(tmp_path / "moved.yaml", model)
    (tmp_path / "other.yaml").write_text("a: 1\n")
    with pytest.raises(CalibrationError, match="not a biomech_ekf calibration"):
        load_calibration(tmp_path / "other.yaml", model)
    with pytest.raises(CalibrationError, match="does not exist"):
        load_calibration(tmp_path / "none.yaml", model)


# ---------------------------------------------------------------------- replay
def _replay_errors(model: BodyModel, session, specs, bias) -> tuple[float, float]:
    """RMS orientation (deg) and angular-velocity (rad/s) error of the body, full variant."""
    pipeline = Pipeline(model, PipelineConfig(variant=Variant.FULL), gyro_bias_rad_s=bias)
    pipeline.set_calibration(specs, bias)
    estimates = []
    for m in session.measurements:
        estimates.extend(pipeline.push(m, m.stamp_s))
    estimates.extend(pipeline.flush())
    truth = session.marker_truth
    pm, fid = model.pin_model, model.segments["body"]
    d_est, d_true = model.create_data(), model.create_data()
    angles, rates = [], []
    for e in estimates:
        if e.stamp_s < 0.5:
            continue
        k = int(np.argmin(np.abs(truth.times - e.stamp_s)))
        for data, z, zd in ((d_est, e.position, e.velocity), (d_true, truth.z[k], truth.zd[k])):
            pin.forwardKinematics(pm, data, model.q_from_z(z), zd)
            pin.updateFramePlacements(pm, data)
        angles.append(rotation_angle_deg(d_est.oMf[fid].rotation.T @ d_true.oMf[fid].rotation))
        w_est = pin.getFrameVelocity(pm, d_est, fid, pin.ReferenceFrame.LOCAL).angular
        w_true = pin.getFrameVelocity(pm, d_true, fid, pin.ReferenceFrame.LOCAL).angular
        rates.append(np.linalg.norm(w_est - w_true))
    return float(np.sqrt(np.mean(np.square(angles)))), float(np.sqrt(np.mean(np.square(rates))))


@pytest.mark.parametrize("key", ["x180", "y90", "skew175", "xyz120"])
def test_replay_with_the_computed_calibration_scores_like_the_true_one(model: BodyModel, key: str) -> None:
    truth, session = _session(model, key)
    calib = combine(model, calibrate_static(model, *_window_lists(session, STATIC)))
    computed = _replay_errors(model, session, calib.imu_specs(model), calib.gyro_bias)
    ideal = _replay_errors(model, session, truth.imus, session.gyro_biases)
    nominal = _replay_errors(model, session, model.imus, {})
    # Within 10 %, plus a floor of the calibration's own accuracy (≈ 0.2°): with the true poses the
    # orientation error is ≈ 0.035°, below what any calibration from 1 mm markers can reach.
    for got, best, floor in zip(computed, ideal, (0.1, 0.01), strict=True):
        assert got <= 1.1 * best + floor
    assert nominal[1] > 1.5 * ideal[1]  # the uncalibrated model is visibly worse


# ---------------------------------------------------------------------- windows and bags
def test_window_collector_completes_after_the_duration() -> None:
    collector = WindowCollector(duration_s=1.0)
    frame = MarkerFrame(10.0, ("a",), np.zeros((1, 3)))
    sample = ImuSample(10.5, "imu", np.zeros(3), np.array([0, 0, 9.81]))
    collector.add(frame)
    collector.add(sample)
    assert not collector.complete
    collector.add(replace(frame, stamp_s=11.2))
    assert collector.complete
    window = collector.result()
    assert (window.start_s, window.end_s) == (10.0, 11.0)
    assert len(window.marker_frames) == 1 and len(window.imu_samples) == 1


def test_calibrate_bag_static_and_functional(model: BodyModel, tmp_path: Path) -> None:
    from biomech_ekf.simulation import write_session_bag

    truth, session = _session(model, "xyz120")
    bare = _without_cluster(model)
    bag = write_session_bag(session, truth, tmp_path / "bag")
    out = tmp_path / "calibration.yaml"
    calib = calibrate_bag(bag, bare, static=STATIC, functional=MOVING, out=out)
    entry = load_calibration(out, bare).imu(IMU)
    assert entry.method == "functional"
    angle, position, bias = _errors(entry, truth, session)
    assert angle <= 2.0 and position <= 0.01 and bias <= 0.005
    assert calib.functional_window_s is not None


def test_full_body_static_cluster_calibration(full_body_model: BodyModel) -> None:
    full = full_body_model
    assert all(len(s.cluster_m) >= 3 for s in full.imus), "every shipped full-body IMU has a 3-marker cluster"
    rng = np.random.default_rng(5)
    true_specs = []
    for spec in full.imus:
        axis = rng.normal(size=3)
        R = _rotation(axis, rng.uniform(0.0, 180.0))
        offset = rng.uniform(-0.05, 0.05, 3)
        true_specs.append(replace(spec, position_m=spec.position_m + offset, orientation_xyzw=quaternion_xyzw(R)))
    truth = full.with_imus(tuple(true_specs))
    session = simulate_session(truth, SimulationConfig(duration_s=2.5, seed=2, still_s=2.5))
    result = calibrate_static(full, *_window_lists(session, (0.0, 2.4)))
    ratios = []
    for entry, spec in zip(result.imus, truth.imus, strict=True):
        error_deg = rotation_angle_deg(entry.rotation.T @ spec.rotation)
        assert error_deg <= 1.0, entry.name
        assert np.linalg.norm(entry.position_m - spec.position_m) <= 0.005, entry.name
        assert np.linalg.norm(entry.gyro_bias_rad_s - session.gyro_biases[spec.name]) <= 0.005, entry.name
        ratios.append(error_deg / entry.residuals["cluster_orientation_std_deg"])
    # the reported std is the size of the errors: none far beyond it, and not all far below it
    assert max(ratios) <= 4.0 and np.median(ratios) >= 0.3, np.round(ratios, 2)


def test_the_rigid_fit_rotation_std_is_the_scatter_of_fits_to_noisy_points() -> None:
    """rigid_fit_rotation_std against the fits' scatter over 4000 noise draws (a 3-marker cluster as
    the shipped model's, and a wider 4-marker one)."""
    rng = np.random.default_rng(3)
    for points in (
        np.array([[0.03, 0.0, 0.01], [0.0, 0.03, 0.01], [-0.03, -0.02, 0.01]]),
        np.array([[0.06, 0.0, 0.0], [0.0, 0.05, 0.01], [-0.05, 0.0, 0.02], [0.0, -0.06, 0.0]]),
    ):
        sigma = 1e-4
        noisy = points + sigma * rng.standard_normal((4000, *points.shape))
        rotations, _, _ = fit_rigid(points, noisy)
        turns = rotation_log(rotations)  # (4000, 3) rad, about the truth (the identity)
        largest = float(np.sqrt(np.max(np.linalg.eigvalsh(np.cov(turns.T)))))
        assert rigid_fit_rotation_std(points, sigma) == pytest.approx(largest, rel=0.05)


@pytest.mark.parametrize("noise_m", [0.003, 0.005], ids=["3mm", "5mm"])
def test_noisy_markers_of_a_still_subject_are_not_motion_but_a_moving_one_is(
    full_body_model: BodyModel, noise_m: float
) -> None:
    """Cameras at 3 or 5 mm: a subject standing still is accepted (a 0.1 s average of 5 mm noise
    wanders by more than the 5 mm limit: the marker's own noise is allowed for), its IMUs found as
    well as that noise allows (0.45° and 0.3 mm per mm of noise); the same subject moving after the
    stand is refused, its noise named."""
    session = simulate_session(
        full_body_model, SimulationConfig(duration_s=5.0, seed=4, still_s=2.5, marker_noise_m=noise_m)
    )
    result = calibrate_static(full_body_model, *_window_lists(session, (0.1, 2.4)))
    for entry, spec in zip(result.imus, full_body_model.imus, strict=True):  # 0.31° and 0.17 mm at 1 mm
        assert rotation_angle_deg(entry.rotation.T @ spec.rotation) <= 450.0 * noise_m, entry.name
        assert np.linalg.norm(entry.position_m - spec.position_m) <= 0.3 * noise_m, entry.name
    noise = rf"{noise_m * 1000 - 0.5:.0f}\.\d|{noise_m * 1000:.0f}\.\d"
    with pytest.raises(
        CalibrationError,
        match=rf"markers moved \d+\.\d mm during the window \(limit 5\.0 mm, beyond their ({noise}) mm noise\)",
    ):
        calibrate_static(full_body_model, *_window_lists(session, (2.5, 4.9)))


# ---------------------------------------------------------------------- node
def _calibration_node(ros, **params):
    import ros_harness

    from biomech_ekf.nodes.calibration_node import CalibrationNode

    node = CalibrationNode(parameter_overrides=ros_harness.overrides(params), context=ros.context)
    return ros.add(node, spin=False)


def test_calibration_node_writes_the_file_and_answers(model: BodyModel, ros, tmp_path: Path) -> None:
    import ros_harness

    from biomech_ekf.simulation import write_session_bag

    truth, session = _session(model, "xyz120")
    bag = write_session_bag(session, truth, tmp_path / "bag")
    out = tmp_path / "node_calibration.yaml"
    node = _calibration_node(ros, model_file=str(RIGID), output_file=str(out), duration_s=2.0)
    ros_harness.feed_bag(node, bag, ["/markers", "/imu/body_imu"])
    node._on_timer()
    success, message = node._outcome
    assert success, message
    assert "body_imu on body [static-cluster]" in message
    entry = load_calibration(out, model).imu(IMU)
    angle, position, bias = _errors(entry, truth, session)
    assert angle <= 1.0 and position <= 0.005 and bias <= 0.005


def test_calibration_node_service_refuses_a_moving_subject(model: BodyModel, ros, tmp_path: Path) -> None:
    import threading

    from rclpy.executors import MultiThreadedExecutor
    from std_srvs.srv import Trigger

    _, session = _session(model, "xyz120")
    node = _calibration_node(ros, model_file=str(RIGID), output_file=str(tmp_path / "x.yaml"), service_duration_s=2.0)
    client_node = ros.node("calibration_client")
    client = client_node.create_client(Trigger, "/calibration_node/calibrate")
    executor = MultiThreadedExecutor(num_threads=3, context=ros.context)
    executor.add_node(node)
    executor.add_node(client_node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        assert client.wait_for_service(timeout_sec=5.0)
        future = client.call_async(Trigger.Request())
        deadline = time.monotonic() + 5.0
        while node._collector is None and time.monotonic() < deadline:
            time.sleep(0.01)
        for m in session.measurements:
            if m.stamp_s >= 2.0:  # the movement starts at 2.5 s
                node.add(m)
        deadline = time.monotonic() + 10.0
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        response = future.result()
    finally:
        executor.shutdown(timeout_sec=2.0)
        thread.join(timeout=2.0)
    assert response is not None and not response.success
    assert "moved" in response.message and "mm" in response.message
    assert not (tmp_path / "x.yaml").exists()
