"""Simulated sessions: motion, sensors, gaps, force plates, rosbag2 export."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from biomech_ekf.errors import ConfigError
from biomech_ekf.model.body_model import GROUP_JOINT, BodyModel
from biomech_ekf.msgs import typestore as ts
from biomech_ekf.simulation import (
    Motion,
    SimulationConfig,
    plate_wrenches,
    simulate_session,
    smoothstep,
    standing_root_height,
    write_session_bag,
)

MODELS = Path(__file__).resolve().parents[1] / "config" / "models"
RIGID = MODELS / "rigid_body" / "rigid_body.yaml"
FULL_BODY = MODELS / "full_body.yaml"
G = 9.81


@pytest.fixture(scope="module")
def rigid() -> BodyModel:
    return BodyModel.load(RIGID)


def _full_body() -> BodyModel:
    """The shipped full-body model: it must load (a lost file fails, never skips)."""
    return BodyModel.load(FULL_BODY)


def _imu_world_rotation(model: BodyModel, z: np.ndarray, imu: int = 0) -> np.ndarray:
    data = model.create_data()
    pin.framesForwardKinematics(model.pin_model, data, model.q_from_z(z))
    spec = model.imus[imu]
    return data.oMf[model.segments[spec.segment]].rotation @ spec.rotation


# ---------------------------------------------------------------------- motion
def test_smoothstep_is_c2_and_integrates() -> None:
    s = np.array([-0.5, 0.0, 0.25, 0.5, 1.0, 2.0])
    value, first, second, integral = smoothstep(s)
    assert value.tolist()[:2] == [0.0, 0.0] and value[-2:].tolist() == [1.0, 1.0]
    assert first[[0, 1, 4, 5]].tolist() == [0.0] * 4 and second[[0, 1, 4, 5]].tolist() == [0.0] * 4
    assert value[3] == pytest.approx(0.5)
    assert integral[4] == pytest.approx(0.5) and integral[5] == pytest.approx(1.5)
    fine = np.linspace(0.0, 1.0, 20001)
    assert np.trapezoid(smoothstep(fine)[0], fine) == pytest.approx(0.5, abs=1e-8)


def test_still_phase_is_still(rigid: BodyModel) -> None:
    motion = Motion(rigid, still_s=2.5, seed=3)
    t = np.linspace(0.0, 2.5, 251)
    z, zd, zdd = motion(t)
    assert np.all(z == motion.z0[None])
    assert np.all(zd == 0.0) and np.all(zdd == 0.0)
    _, zd_after, _ = motion(4.0)
    assert np.abs(zd_after).max() > 0.1


@pytest.mark.parametrize("seed", [0, 7])
def test_derivatives_match_finite_differences(rigid: BodyModel, seed: int) -> None:
    motion = Motion(rigid, seed=seed)
    t = np.concatenate([np.linspace(2.4, 3.6, 61), np.linspace(4.0, 12.0, 41)])
    h = 1e-5
    z_p, zd_p, _ = motion(t + h)
    z_m, zd_m, _ = motion(t - h)
    _, zd, zdd = motion(t)
    assert np.abs((z_p - z_m) / (2 * h) - zd).max() < 1e-6 * max(1.0, np.abs(zd).max())
    assert np.abs((zd_p - zd_m) / (2 * h) - zdd).max() < 1e-5 * max(1.0, np.abs(zdd).max())


def test_rigid_body_motion_excites_all_axes_and_respects_limits(rigid: BodyModel) -> None:
    session = simulate_session(rigid, SimulationConfig(duration_s=12.0, gyro_bias=False, gyro_noise_rad_s=0.0))
    moving = session.imu_truth.times > 4.0
    gyro = np.array([s.angular_velocity_rad_s for s in session.imu_samples])[moving]
    rms = np.sqrt(np.mean(gyro**2, axis=0))
    assert np.all(rms > 0.5), rms  # rad/s about every IMU axis
    z = session.marker_truth.z
    assert np.all(z >= rigid.lower_limits) and np.all(z <= rigid.upper_limits)
    rotations = z[:, 3:]
    assert np.all(np.ptp(rotations, axis=0) > np.radians(25.0))
    motion = Motion(rigid, seed=1)
    assert motion.style == "generic"


def test_same_seed_same_session(rigid: BodyModel) -> None:
    config = SimulationConfig(duration_s=1.0, seed=5)
    a, b = simulate_session(rigid, config), simulate_session(rigid, config)
    np.testing.assert_array_equal(a.marker_frames[50].positions_m, b.marker_frames[50].positions_m)
    np.testing.assert_array_equal(a.gyro_biases["body_imu"], b.gyro_biases["body_imu"])
    c = simulate_session(rigid, SimulationConfig(duration_s=1.0, seed=6))
    assert not np.array_equal(a.gyro_biases["body_imu"], c.gyro_biases["body_imu"])


# ---------------------------------------------------------------------- sensors
def test_imu_at_rest_reads_gravity_up_and_gyro_bias(rigid: BodyModel) -> None:
    config = SimulationConfig(duration_s=2.5, start_pose={"root_rx": 0.7, "root_ry": -0.4, "root_rz": 1.0}, seed=2)
    session = simulate_session(rigid, config)
    assert session.still_window == (0.0, 2.5)
    accel = np.array([s.linear_acceleration_m_s2 for s in session.imu_samples])
    gyro = np.array([s.angular_velocity_rad_s for s in session.imu_samples])
    count = len(accel)
    rotation = _imu_world_rotation(rigid, session.imu_truth.z[0])
    up_in_imu = rotation.T @ np.array([0.0, 0.0, 1.0])
    assert abs(up_in_imu[2]) < 0.95  # the pose really is tilted
    tol = 5 * config.accel_noise_m_s2 / np.sqrt(count)
    np.testing.assert_allclose(accel.mean(axis=0), G * up_in_imu, atol=tol)
    np.testing.assert_allclose(rotation @ accel.mean(axis=0), [0, 0, G], atol=3 * tol)
    bias = session.gyro_biases["body_imu"]
    assert 0.5 * config.gyro_bias_rad_s <= np.linalg.norm(bias) <= config.gyro_bias_rad_s
    np.testing.assert_allclose(gyro.mean(axis=0), bias, atol=5 * config.gyro_noise_rad_s / np.sqrt(count))
    assert np.std(gyro, axis=0) == pytest.approx([config.gyro_noise_rad_s] * 3, rel=0.15)
    assert np.std(accel, axis=0) == pytest.approx([config.accel_noise_m_s2] * 3, rel=0.15)
    stamps = np.array([s.stamp_s for s in session.imu_samples])
    np.testing.assert_allclose(np.diff(stamps), 1.0 / config.imu_rate_hz)


def test_accelerometer_axis_errors_change_the_accelerometer_readings_only(rigid: BodyModel) -> None:
    """``accel_axis_error``: each accelerometer reads ``(I + E) a`` (one E per IMU, entries of that
    std); the markers, gyros and every other random stream stay as without it."""
    base = SimulationConfig(duration_s=2.0, still_s=0.3, onset_s=0.3, seed=3, accel_noise_m_s2=0.0)
    exact = simulate_session(rigid, base)
    skewed = simulate_session(rigid, dataclasses.replace(base, accel_axis_error=0.02))
    np.testing.assert_array_equal(exact.marker_frames[40].positions_m, skewed.marker_frames[40].positions_m)
    true_accel = np.array([s.linear_acceleration_m_s2 for s in exact.imu_samples])
    read = np.array([s.linear_acceleration_m_s2 for s in skewed.imu_samples])
    np.testing.assert_array_equal(
        [s.angular_velocity_rad_s for s in exact.imu_samples], [s.angular_velocity_rad_s for s in skewed.imu_samples]
    )
    gain_t, *_ = np.linalg.lstsq(true_accel, read, rcond=None)  # read = true (I + E)ᵀ
    np.testing.assert_allclose(read, true_accel @ gain_t, atol=1e-9)  # exactly linear
    error = gain_t.T - np.eye(3)
    assert 0.003 < np.abs(error).max() < 0.1, error  # a few % off, off the diagonal too
    assert np.abs(error[~np.eye(3, dtype=bool)]).max() > 0.003
    with pytest.raises(ConfigError, match="accel_axis_error"):
        simulate_session(rigid, dataclasses.replace(base, accel_axis_error=-0.01))


def test_marker_noise_dropout_and_time_offset(rigid: BodyModel) -> None:
    config = SimulationConfig(duration_s=5.0, dropout_probability=0.05, imu_time_offset_s=0.0021)
    session = simulate_session(rigid, config)
    measured = np.array([f.positions_m for f in session.marker_frames])
    error = measured - session.marker_truth_m
    visible = np.isfinite(error[..., 0])
    assert visible.mean() == pytest.approx(0.95, abs=0.015)
    assert np.std(error[visible]) == pytest.approx(config.marker_noise_m, rel=0.1)
    assert abs(np.mean(error[visible])) < 1e-4
    assert session.marker_labels[:4] == rigid.marker_labels
    assert "body_imu_c1" in session.marker_labels  # IMU cluster markers are simulated too
    assert session.imu_samples[0].stamp_s == pytest.approx(0.0021)
    assert session.marker_frames[1].stamp_s == pytest.approx(0.01)
    stamps = [m.stamp_s for m in session.measurements]
    assert stamps == sorted(stamps)


def test_scheduled_gaps_are_nan_exactly_in_their_interval(rigid: BodyModel) -> None:
    config = SimulationConfig(
        duration_s=6.0,
        dropout_probability=0.0,
        gaps=(("body", 3.0, 0.5), (["RB1", "RB2"], 4.2, 0.33), ("half", 5.0, 0.2)),
    )
    session = simulate_session(rigid, config)
    times = session.marker_truth.times
    positions = np.array([f.positions_m for f in session.marker_frames])
    expected = np.zeros(positions.shape[:2], dtype=bool)
    assert len(session.gaps) == 3
    assert session.gaps[0][0] == frozenset(session.marker_labels)  # markers + IMU cluster
    assert session.gaps[1] == (frozenset({"RB1", "RB2"}), 4.2, pytest.approx(4.53))
    assert len(session.gaps[2][0]) == 2
    for labels, start, end in session.gaps:
        rows = (times >= start) & (times < end)
        assert rows.sum() == pytest.approx((end - start) * config.marker_rate_hz, abs=1)
        for label in labels:
            expected[rows, session.marker_labels.index(label)] = True
    np.testing.assert_array_equal(np.isnan(positions[..., 0]), expected)
    with pytest.raises(ConfigError, match="neither a segment"):
        simulate_session(rigid, SimulationConfig(duration_s=0.1, gaps=(("nose", 0.0, 1.0),)))


# ---------------------------------------------------------------------- dynamics
def _root(model: BodyModel) -> np.ndarray:
    return np.array([i for i, g in enumerate(model.coordinate_groups) if g != GROUP_JOINT])


def test_plate_wrench_cancels_root_residual_rigid_body(rigid: BodyModel) -> None:
    config = SimulationConfig(duration_s=5.0, force_plates=True, force_plate_segments={"plate": "body"})
    session = simulate_session(rigid, config)
    assert np.abs(session.marker_truth.tau).max() < 1e-8  # all 6 coordinates are the root
    mass = sum(i.mass for i in rigid.pin_model.inertias)
    still = session.wrench_times < 2.5
    np.testing.assert_allclose(session.wrenches["plate"][still, :3], [[0, 0, mass * G]] * still.sum())
    assert {w.frame_id for w in session.wrench_samples} == {"world"}


def test_force_plates_cancel_root_residual_full_body() -> None:
    model = _full_body()
    config = SimulationConfig(duration_s=5.5, force_plates=True, dropout_probability=0.0)
    session = simulate_session(model, config)
    root = _root(model)
    joints = np.setdiff1d(np.arange(model.n), root)
    scale = np.abs(session.marker_truth.tau[:, joints]).max()
    assert np.abs(session.marker_truth.tau[:, root]).max() < 1e-8 * max(1.0, scale)
    assert np.abs(session.imu_truth.tau[:, root]).max() < 1e-8 * max(1.0, scale)
    assert set(session.wrenches) == {"left", "right"}
    mass = sum(i.mass for i in model.pin_model.inertias)
    vertical = session.wrenches["left"][:, 2] + session.wrenches["right"][:, 2]
    still = session.wrench_times < config.still_s
    np.testing.assert_allclose(vertical[still], mass * G, rtol=1e-9)
    np.testing.assert_allclose(session.wrenches["left"][still, 2], 0.5 * mass * G, rtol=1e-9)
    # single support: one foot carries everything
    phase = session.motion.gait_phase(session.wrench_times)
    swing_left = (session.wrench_times > 4.0) & (phase > 0.65) & (phase < 0.95)
    assert swing_left.any()
    assert np.abs(session.wrenches["left"][swing_left]).max() == 0.0
    # torques without plates carry the residual at the root
    tau_free, _ = plate_wrenches(model, session.motion, session.wrench_times[:3], plates={})
    assert np.abs(tau_free[:, root]).max() > 0.5 * mass * G


def test_full_body_gait_motion() -> None:
    model = _full_body()
    motion = Motion(model, seed=0)
    assert motion.style == "gait"
    assert standing_root_height(model, motion.z0) == pytest.approx(0.0, abs=1e-9)  # feet on z = 0
    h = 1e-5
    t_fd = np.linspace(2.3, 6.0, 38)
    _, zd_fd, zdd_fd = motion(t_fd)
    z_p, zd_p, _ = motion(t_fd + h)
    z_m, zd_m, _ = motion(t_fd - h)
    assert np.abs((z_p - z_m) / (2 * h) - zd_fd).max() < 1e-6 * np.abs(zd_fd).max()
    assert np.abs((zd_p - zd_m) / (2 * h) - zdd_fd).max() < 1e-5 * np.abs(zdd_fd).max()
    for name, low, high in [("l_hip_flexion", -10, 30), ("r_knee_flexion", 0, 65), ("l_ankle_dorsiflexion", -15, 15)]:
        values = np.degrees(motion(np.linspace(5.0, 5.0 + motion.stride_s, 200))[0][:, model.coordinate_index(name)])
        assert low - 1 <= values.min() and values.max() <= high + 1 and np.ptp(values) > 0.6 * (high - low)
    t = np.linspace(0.0, 10.0, 2001)
    z, zd, _ = motion(t)
    assert np.all(z >= model.lower_limits - 1e-12) and np.all(z <= model.upper_limits + 1e-12)
    moving = t > 5.0
    x = model.coordinate_groups.index("root_translation")
    assert np.mean(zd[moving, x]) == pytest.approx(1.0, rel=0.05)


# ---------------------------------------------------------------------- bag
def test_bag_round_trip(rigid: BodyModel, tmp_path: Path) -> None:
    config = SimulationConfig(
        duration_s=1.5,
        still_s=0.5,
        force_plates=True,
        force_plate_segments={"plate": "body"},
        gaps=(("body", 1.0, 0.1),),
    )
    session = simulate_session(rigid, config)
    bag = write_session_bag(session, rigid, tmp_path / "sim", transport_delay_s=0.002)
    frames = len(session.marker_truth.times)
    visible_frames = sum(np.isfinite(f.positions_m).any() for f in session.marker_frames)
    assert visible_frames == frames - 10
    expected = {
        "/markers": (ts.MARKER_ARRAY, visible_frames),
        "/imu/body_imu": (ts.IMU, len(session.imu_truth.times)),
        "/force_plate/plate": (ts.WRENCH_STAMPED, frames),
        "/truth/joint_states": (ts.JOINT_STATE, frames),
        "/truth/joint_state_full": (ts.JOINT_TRAJECTORY, frames),
    }
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        found = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        assert found == expected
        first: dict[str, tuple[int, object]] = {}
        for conn, log_ns, raw in reader.messages():
            if conn.topic not in first:
                first[conn.topic] = (log_ns, reader.deserialize(raw, conn.msgtype))
    log_ns, markers = first["/markers"]
    assert [m.ns for m in markers.markers] == [
        lb
        for lb, p in zip(session.marker_labels, session.marker_frames[0].positions_m, strict=True)
        if np.isfinite(p).all()
    ]
    assert markers.markers[0].header.frame_id == "world"
    assert log_ns == 2_000_000  # stamp 0 + transport delay
    _, imu = first["/imu/body_imu"]
    assert imu.header.frame_id == "body_imu" and imu.orientation_covariance[0] == -1.0
    assert imu.angular_velocity_covariance[0] == pytest.approx(config.gyro_noise_rad_s**2)
    assert imu.linear_acceleration_covariance[4] == pytest.approx(config.accel_noise_m_s2**2)
    _, full = first["/truth/joint_state_full"]
    assert list(full.joint_names) == list(rigid.coordinate_names)
    assert len(full.points) == 1 and len(full.points[0].accelerations) == rigid.n
    truth = yaml.safe_load((bag / "truth.yaml").read_text())
    assert truth["imus"]["body_imu"]["segment"] == "body"
    np.testing.assert_allclose(truth["imus"]["body_imu"]["gyro_bias_rad_s"], session.gyro_biases["body_imu"])
    assert truth["still_window"] == {"start_s": 0.0, "end_s": 0.5}
    assert truth["gaps"][0]["start_s"] == 1.0 and "RB1" in truth["gaps"][0]["labels"]


def test_full_body_imus_read_gravity_at_rest() -> None:
    model = _full_body()
    config = SimulationConfig(duration_s=0.5, gyro_bias=False, gyro_noise_rad_s=0.0, accel_noise_m_s2=0.0)
    session = simulate_session(model, config)
    z0 = session.imu_truth.z[0]
    for index, name in enumerate(model.imu_names):
        sample = session.imu_samples[index]
        assert sample.frame_id == model.imus[index].frame_id
        rotation = _imu_world_rotation(model, z0, index)
        np.testing.assert_allclose(rotation @ sample.linear_acceleration_m_s2, [0, 0, G], atol=1e-9, err_msg=name)
        np.testing.assert_allclose(sample.angular_velocity_rad_s, 0.0, atol=1e-12)
