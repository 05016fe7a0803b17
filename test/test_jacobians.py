"""Every observation Jacobian block against central finite differences, on random states."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.observation.imu_equations import frame_acceleration_derivatives
from biomech_ekf.observation.measurement_model import MeasurementModel

EPS = 1e-6


def _stacked(mm: MeasurementModel, z: np.ndarray, zd: np.ndarray, zdd: np.ndarray) -> np.ndarray:
    """All predictions flattened: markers, then per IMU gyro and accelerometer."""
    mm.update(z, zd, zdd, imu_derivatives=True)
    imus = np.arange(len(mm.model.imus))
    h, *_ = mm.imu_jacobians(imus, with_accel=True)
    return np.concatenate([mm.marker_positions().ravel(), h.ravel()])


def _numeric(mm: MeasurementModel, state: list[np.ndarray], which: int) -> np.ndarray:
    n = state[0].size
    columns = []
    for j in range(n):
        plus = [s.copy() for s in state]
        minus = [s.copy() for s in state]
        plus[which][j] += EPS
        minus[which][j] -= EPS
        columns.append((_stacked(mm, *plus) - _stacked(mm, *minus)) / (2 * EPS))
    return np.array(columns).T


@pytest.fixture(params=["rigid_body_model", "full_body_model"])
def model(request: pytest.FixtureRequest) -> BodyModel:
    return request.getfixturevalue(request.param)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_jacobian_block_matches_central_differences(model: BodyModel, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = model.n
    state = [rng.normal(0, 0.6, n), rng.normal(0, 2.0, n), rng.normal(0, 10.0, n)]
    mm = MeasurementModel(model)
    mm.update(*state, imu_derivatives=True)
    imus = np.arange(len(model.imus))
    _, H_z, H_zd, H_zdd = mm.imu_jacobians(imus, with_accel=True)
    H_marker = mm.marker_jacobian().reshape(-1, n)
    k = H_marker.shape[0]
    analytic = {
        0: np.vstack([H_marker, H_z.reshape(-1, n)]),
        1: np.vstack([np.zeros((k, n)), H_zd.reshape(-1, n)]),
        2: np.vstack([np.zeros((k, n)), H_zdd.reshape(-1, n)]),
    }
    for which, name in enumerate(["z", "ż", "z̈"]):
        numeric = _numeric(mm, state, which)
        scale = max(1.0, float(np.abs(numeric).max()))
        blocks = {"markers": slice(0, k), "gyro+accel": slice(k, None)}
        for block, rows in blocks.items():
            error = np.abs(numeric[rows] - analytic[which][rows]).max() / scale
            assert error < 1e-6, f"∂({block})/∂{name}: max relative error {error:.2e}"


def test_gyro_only_jacobians_equal_the_gyro_rows_of_the_full_ones(full_body_model: BodyModel) -> None:
    rng = np.random.default_rng(5)
    n = full_body_model.n
    mm = MeasurementModel(full_body_model)
    mm.update(rng.normal(size=n), rng.normal(size=n), rng.normal(size=n), imu_derivatives=True)
    imus = np.array([0, 3, 5])
    h3, z3, zd3, zdd3 = mm.imu_jacobians(imus, with_accel=False)
    h6, z6, zd6, _ = mm.imu_jacobians(imus, with_accel=True)
    assert zdd3 is None
    np.testing.assert_allclose(h3, h6[:, :3])
    np.testing.assert_allclose(z3, z6[:, :3])
    np.testing.assert_allclose(zd3, zd6[:, :3])
    np.testing.assert_allclose(h3, mm.gyro(imus))
    np.testing.assert_allclose(h6[:, 3:], mm.accel(imus))


def test_resting_imu_reads_gravity_on_its_up_axis(rigid_body_model: BodyModel) -> None:
    """REP 145: specific force +9.81 m/s² along the IMU axis that points up."""
    mm = MeasurementModel(rigid_body_model)
    n = rigid_body_model.n
    mm.update(np.zeros(n), np.zeros(n), np.zeros(n))
    up_in_imu = rigid_body_model.imus[0].rotation.T @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(mm.accel()[0], 9.81 * up_in_imu, atol=1e-12)
    np.testing.assert_allclose(mm.gyro()[0], 0.0, atol=1e-15)


def test_marker_positions_follow_the_segment_pose(rigid_body_model: BodyModel) -> None:
    """h_m = r + A p for a pure translation and a pure yaw of the rigid body."""
    mm = MeasurementModel(rigid_body_model)
    z = np.zeros(6)
    z[:3] = [1.0, -2.0, 0.5]
    z[3] = np.pi / 2  # yaw about world z
    mm.update(z, np.zeros(6), np.zeros(6))
    local = np.array([m.position_m for m in rigid_body_model.markers])
    yaw = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(mm.marker_positions(), local @ yaw.T + z[:3], atol=1e-12)


def test_positions_only_pass_gives_the_same_markers_and_no_stale_jacobian(full_body_model: BodyModel) -> None:
    """update_positions (what an estimate needs) = update's marker positions; the Jacobians it did
    not compute are refused rather than read stale."""
    rng = np.random.default_rng(5)
    n = full_body_model.n
    mm = MeasurementModel(full_body_model)
    z = 0.3 * rng.standard_normal(n)
    mm.update(z, rng.standard_normal(n), rng.standard_normal(n))
    full = mm.marker_positions().copy()
    mm.update(np.zeros(n), np.zeros(n), np.zeros(n))  # elsewhere, Jacobians ready
    mm.update_positions(z)
    np.testing.assert_array_equal(mm.marker_positions(), full)
    with pytest.raises(RuntimeError, match="update"):
        mm.marker_jacobian()


def test_gravity_from_the_root_translation_columns_equals_the_one_from_the_placements(
    full_body_model: BodyModel,
) -> None:
    """The shortcut (the root's X, Y, Z prismatic columns of the LOCAL Jacobian are A_sᵀ) and the
    general path (joint placements) give the same predictions and Jacobians."""
    rng = np.random.default_rng(7)
    n = full_body_model.n
    state = [rng.normal(0, 0.6, n), rng.normal(0, 2.0, n), rng.normal(0, 10.0, n)]
    imus = np.arange(len(full_body_model.imus))
    shortcut, general = MeasurementModel(full_body_model), MeasurementModel(full_body_model)
    assert shortcut._world_translation_columns.size == 3
    general._world_translation_columns = np.empty(0, dtype=np.int64)
    for mm in (shortcut, general):
        mm.update(*state, imu_derivatives=True)
    for a, b in zip(shortcut.imu_jacobian_stack(imus, True), general.imu_jacobian_stack(imus, True), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_frames_derivatives_in_one_pass_equal_pinocchios_per_frame(model: BodyModel, seed: int) -> None:
    """frame_acceleration_derivatives (every IMU frame from data.J and data.dJ) against Pinocchio's
    getFrameAccelerationDerivatives (LOCAL) frame by frame, each of its four blocks, on random states;
    a chain's own order (the IMUs listed backwards) changes nothing."""
    rng = np.random.default_rng(seed)
    n = model.n
    z, zd, zdd = rng.normal(0, 0.6, n), rng.normal(0, 2.0, n), rng.normal(0, 10.0, n)
    mm = MeasurementModel(model)
    mm.update(z, zd, zdd, imu_derivatives=True)
    imus = np.arange(len(model.imus))[::-1]
    joints = mm._imu_joint_array[imus]
    ours = frame_acceleration_derivatives(
        mm.data.J,
        mm.data.dJ,
        zd,
        zdd,
        mm._placements(joints.tolist()),
        mm._imu_in_joint[imus],
        joints,
        mm._imu_support[imus],
        mm._column_joint,
        mm._parents,
    )
    for row, s in enumerate(imus):
        blocks = pin.getFrameAccelerationDerivatives(
            mm.pin_model, mm.data, mm._imu_joint[s], mm._imu_placement[s], pin.ReferenceFrame.LOCAL
        )
        for k, (name, theirs) in enumerate(zip(("∂v/∂z", "∂α/∂z", "∂α/∂ż", "J"), blocks, strict=True)):
            scale = max(1.0, float(np.abs(theirs).max()))
            error = float(np.abs(ours[row, k] - theirs).max()) / scale
            assert error < 1e-12, f"IMU {s}, {name}: relative error {error:.1e}"
