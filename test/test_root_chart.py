"""The root chart (biomech_ekf/estimation/root_chart.py): re-centring is exact, the Jacobians hold
in any chart, and a body tumbling through pitch ±90° is tracked where plain Euler angles fail."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from jacobian_check import assert_jacobians_match_central_differences

from biomech_ekf.estimation.ekf import FilterConfig, MotionEKF
from biomech_ekf.estimation.root_chart import RootChart
from biomech_ekf.model.body_model import BodyModel, ModelDescription
from biomech_ekf.observation.measurement_model import MeasurementModel
from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant
from biomech_ekf.simulation import SimulationConfig, simulate_session

_LOCAL = pin.ReferenceFrame.LOCAL


@pytest.fixture(params=["rigid_body_model", "full_body_model"])
def model(request: pytest.FixtureRequest) -> BodyModel:
    return request.getfixturevalue(request.param)


def _chart(model: BodyModel) -> tuple[RootChart, MeasurementModel]:
    mm = MeasurementModel(model, pin_model=RootChart.model_copy(model))
    chart = RootChart.build(model, mm.pin_model)
    assert chart is not None
    return chart, mm


def _random_state(model: BodyModel, rng: np.random.Generator) -> np.ndarray:
    n = model.n
    x = np.concatenate([rng.normal(0, 0.6, n), rng.normal(0, 2.0, n), rng.normal(0, 10.0, n)])
    x[3:6] = [0.7, -0.9, 1.1]  # root rotation well past any re-centring threshold
    return x


def _kinematics(mm: MeasurementModel, x: np.ndarray) -> dict[str, np.ndarray]:
    """World pose and LOCAL spatial velocity/acceleration of every joint, markers, IMU readings."""
    n = mm.n
    mm.update(x[:n], x[n : 2 * n], x[2 * n :], imu_derivatives=True)
    data = mm.data
    joints = range(1, mm.pin_model.njoints)
    # Skip the two massless helper joints of the root rotation chain: their frames belong to the chart.
    chart_helpers = {4, 5}
    kept = [j for j in joints if j not in chart_helpers]
    return {
        "pose": np.array([data.oMi[j].homogeneous for j in kept]),
        "velocity": np.array([data.v[j].vector for j in kept]),
        "acceleration": np.array([data.a[j].vector for j in kept]),
        "markers": mm.marker_positions().copy(),
        "gyro": mm.gyro().copy(),
        "accel": mm.accel().copy(),
    }


def test_the_shipped_models_have_a_chart_on_a_copy_only(
    rigid_body_model: BodyModel, full_body_model: BodyModel
) -> None:
    for model in (rigid_body_model, full_body_model):
        chart, _ = _chart(model)
        assert chart.indices.tolist() == [3, 4, 5]
        assert RootChart.build(model, model.pin_model) is None  # never on the shared model
        assert RootChart.build(model, RootChart.model_copy(model), threshold_deg=0.0) is None
        chart.set_reference(pin.exp3(np.array([0.3, -1.0, 2.0])))
        np.testing.assert_array_equal(model.pin_model.jointPlacements[4].rotation, np.eye(3))


def test_no_chart_without_a_three_prismatic_three_revolute_root() -> None:
    urdf = """<robot name="arm"><link name="world"/><link name="a"/>
      <link name="b"><inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/>
      </inertial></link>
      <joint name="j1" type="revolute"><parent link="world"/><child link="a"/><axis xyz="0 0 1"/>
        <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
      <joint name="j2" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 1 0"/>
        <limit lower="-3" upper="3" effort="1" velocity="1"/></joint></robot>"""
    model = BodyModel(ModelDescription("arm", urdf, {}, {}, "test"))
    assert RootChart.build(model, RootChart.model_copy(model)) is None
    ekf = MotionEKF(model, FilterConfig())
    assert ekf.chart is None


@pytest.mark.parametrize("seed", [0, 1])
def test_recentring_keeps_pose_body_motion_and_imu_readings(model: BodyModel, seed: int) -> None:
    rng = np.random.default_rng(seed)
    chart, mm = _chart(model)
    chart.set_reference(pin.exp3(rng.normal(size=3)))
    x = _random_state(model, rng)
    before = _kinematics(mm, x)
    x_new, _ = chart.recentre(x, np.eye(x.size))
    np.testing.assert_array_equal(x_new[chart.indices], 0.0)
    after = _kinematics(mm, x_new)
    for key, value in before.items():
        np.testing.assert_allclose(after[key], value, rtol=0, atol=1e-9 * max(1.0, np.abs(value).max()), err_msg=key)
    untouched = np.setdiff1d(np.arange(x.size), chart.state_indices)  # translation and joints
    np.testing.assert_array_equal(x_new[untouched], x[untouched])


def test_a_state_from_before_a_recentring_maps_into_the_new_chart_with_its_motion(model: BodyModel) -> None:
    """in_current_chart (frame interpolation across a re-centring): a state of the chart as it was,
    mapped into the chart re-centred at another state, has the same pose, body motion and readings."""
    rng = np.random.default_rng(3)
    chart, mm = _chart(model)
    old_reference = pin.exp3(rng.normal(size=3))
    chart.set_reference(old_reference)
    x = _random_state(model, rng)
    before = _kinematics(mm, x)
    elsewhere = x.copy()
    elsewhere[chart.indices] += [0.2, -0.3, 0.1]  # re-centred where the chart was a little later
    chart.recentre(elsewhere, np.eye(x.size))
    mapped = x.copy()
    mapped[chart.state_indices] = chart.in_current_chart(x[chart.state_indices], old_reference)
    assert np.abs(mapped[chart.indices]).max() < 0.5  # near the new chart's centre, not in the old chart
    after = _kinematics(mm, mapped)
    for key, value in before.items():
        np.testing.assert_allclose(after[key], value, rtol=0, atol=1e-9 * max(1.0, np.abs(value).max()), err_msg=key)


def test_the_covariance_map_is_the_first_order_map_of_the_state(model: BodyModel) -> None:
    """G (P ← G P Gᵀ): a small perturbation δ of the old state and G δ of the new one give the same
    world motion to second order; G's diagonal blocks are T = J(0)⁻¹ J(a)."""
    rng = np.random.default_rng(4)
    chart, mm = _chart(model)
    chart.set_reference(pin.exp3(rng.normal(size=3)))
    x = _random_state(model, rng)
    new_state, G = chart.transform(x)
    T = np.linalg.solve(chart.jacobian(np.zeros(3)), chart.jacobian(x[chart.indices]))
    for block in range(3):
        np.testing.assert_allclose(G[3 * block : 3 * block + 3, 3 * block : 3 * block + 3], T, atol=1e-7)
    old_reference = chart.reference.copy()
    for _ in range(3):
        delta = rng.normal(size=9) * np.array([1e-5] * 3 + [1e-4] * 3 + [1e-3] * 3)
        perturbed = x.copy()
        perturbed[chart.state_indices] += delta
        chart.set_reference(old_reference)
        before = _kinematics(mm, perturbed)
        mapped = x.copy()
        mapped[chart.state_indices] = new_state + G @ delta
        chart.set_reference(old_reference @ chart.rotation(x[chart.indices]))
        after = _kinematics(mm, mapped)
        for key in ("pose", "velocity", "acceleration"):
            first_order = np.abs(before[key] - _kinematics_at(mm, chart, x, old_reference)[key]).max()
            error = np.abs(after[key] - before[key]).max()
            assert error < 1e-3 * first_order, f"{key}: {error:.2e} vs first-order change {first_order:.2e}"


def _kinematics_at(mm: MeasurementModel, chart: RootChart, x: np.ndarray, reference: np.ndarray) -> dict:
    saved = chart.reference.copy()
    chart.set_reference(reference)
    out = _kinematics(mm, x)
    chart.set_reference(saved)
    return out


def test_jacobians_match_central_differences_with_a_reference_rotation(model: BodyModel) -> None:
    rng = np.random.default_rng(7)
    chart, mm = _chart(model)
    chart.set_reference(pin.exp3(np.array([0.4, 1.3, -0.8])))  # the model's pitch alone would be near 90°
    n = model.n
    state = [rng.normal(0, 0.4, n), rng.normal(0, 2.0, n), rng.normal(0, 10.0, n)]
    assert_jacobians_match_central_differences(mm, state)


def test_output_is_the_model_convention_with_its_rates_and_torques(model: BodyModel) -> None:
    """The output angles rebuild the world pose with the shared (chart-free) model; the output rates
    give the same body motion; τ_out equals RNEA on the shared model at the output coordinates."""
    rng = np.random.default_rng(11)
    chart, mm = _chart(model)
    chart.set_reference(pin.exp3(np.array([0.2, 0.9, -0.3])))
    n = model.n
    x = _random_state(model, rng)
    z, zd, zdd = x[:n], x[n : 2 * n], x[2 * n :]
    chart_data = mm.pin_model.createData()
    tau_chart = pin.rnea(mm.pin_model, chart_data, model.q_from_z(z), zd, zdd).copy()
    out = chart.output(z, zd, zdd, tau_chart, np.eye(n) * 1e-4)
    assert not out.singular and abs(out.position[4]) <= math.pi / 2
    shared = model.pin_model
    data = shared.createData()
    q_out = model.q_from_z(out.position)
    pin.forwardKinematics(shared, data, q_out, out.velocity, out.acceleration)
    pin.forwardKinematics(mm.pin_model, chart_data, model.q_from_z(z), zd, zdd)
    for j in range(6, shared.njoints):
        np.testing.assert_allclose(data.oMi[j].homogeneous, chart_data.oMi[j].homogeneous, atol=1e-12)
        np.testing.assert_allclose(data.v[j].vector, chart_data.v[j].vector, atol=1e-9)
        np.testing.assert_allclose(data.a[j].vector, chart_data.a[j].vector, atol=1e-8)
    tau_out = pin.rnea(shared, data, q_out, out.velocity, out.acceleration)
    np.testing.assert_allclose(out.effort, tau_out, atol=1e-8 * max(1.0, np.abs(tau_out).max()))
    assert float(out.effort @ out.velocity) == pytest.approx(float(tau_chart @ zd), rel=1e-9)  # same power


def test_output_at_gimbal_lock_is_finite_and_counted(rigid_body_model: BodyModel) -> None:
    model = rigid_body_model
    chart, _ = _chart(model)
    chart.set_reference(pin.utils.rotate("z", 0.4) @ pin.utils.rotate("y", math.pi / 2))  # pitch exactly 90°
    n = model.n
    zd = np.array([0.1, 0.0, 0.0, 1.0, 2.0, -3.0])
    out = chart.output(np.zeros(n), zd, np.full(n, 5.0), np.ones(n), np.eye(n) * 1e-4)
    assert out.singular and chart.singular_outputs == 1
    for value in (out.position, out.velocity, out.acceleration, out.effort, out.position_std):
        assert np.isfinite(value).all()
    assert out.position[4] == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(chart.rotation(out.position[3:]), chart.reference, atol=1e-12)


def test_snapshot_restore_initialise_and_reset_carry_the_reference(rigid_body_model: BodyModel) -> None:
    model = rigid_body_model
    ekf = MotionEKF(model, FilterConfig())
    assert ekf.chart is not None and ekf.measurement_model.pin_model is not model.pin_model
    z = np.array([0.1, 0.2, 1.0, 0.3, 1.2, -0.4])
    ekf.initialise(0.0, z)
    np.testing.assert_array_equal(ekf.chart.reference, np.eye(3))
    ekf.predict(0.01)  # |ry| = 69° > 30°: re-centred
    assert ekf.chart.recentred == 1
    np.testing.assert_allclose(ekf.chart.reference, ekf.chart.rotation(z[3:]), atol=1e-6)
    snapshot = ekf.snapshot()
    ekf.reset()
    np.testing.assert_array_equal(ekf.chart.reference, np.eye(3))
    ekf.restore(snapshot)
    np.testing.assert_array_equal(ekf.chart.reference, snapshot.chart.reference)
    np.testing.assert_array_equal(ekf.measurement_model.pin_model.jointPlacements[4].rotation, snapshot.chart.reference)


# ---------------------------------------------------------------------- tumbling through gimbal lock
class Tumble:
    """A rigid body turning at ~``rate`` rad/s about a body axis ``tilt`` off its y axis: its
    Z-Y-X pitch passes within ~0.6° of ±90° every half turn, where the Euler rates reach
    hundreds of rad/s. Truth Euler angles and rates from Pinocchio's RPY functions."""

    still_s = 0.0

    def __init__(self, rate: float = 5.0, tilt: tuple[float, float, float] = (0.01, 1.0, 0.005)) -> None:
        self.axis = np.array(tilt) / np.linalg.norm(tilt)
        self.rate = rate
        self.start = pin.utils.rotate("z", 0.3)

    def __call__(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        angle = self.rate * t + 0.4 * np.sin(1.7 * t)
        speed = self.rate + 0.68 * np.cos(1.7 * t)
        spin_up = -1.156 * np.sin(1.7 * t)
        z, zd, zdd = np.zeros((t.size, 6)), np.zeros((t.size, 6)), np.zeros((t.size, 6))
        z[:, 0], zd[:, 0], zdd[:, 0] = 0.1 * np.sin(1.3 * t), 0.13 * np.cos(1.3 * t), -0.169 * np.sin(1.3 * t)
        z[:, 2] = 1.0
        rpy = np.array([pin.rpy.matrixToRpy(self.start @ pin.exp3(a * self.axis)) for a in angle])
        rpy[:, [0, 2]] = np.unwrap(rpy[:, [0, 2]], axis=0)
        for k in range(t.size):
            J = pin.rpy.computeRpyJacobian(rpy[k], _LOCAL)
            rates = np.linalg.solve(J, speed[k] * self.axis)
            Jd = pin.rpy.computeRpyJacobianTimeDerivative(rpy[k], rates, _LOCAL)
            accelerations = np.linalg.solve(J, spin_up[k] * self.axis - Jd @ rates)
            z[k, 3:], zd[k, 3:], zdd[k, 3:] = rpy[k, ::-1], rates[::-1], accelerations[::-1]  # (rz, ry, rx)
        return z, zd, zdd


def _orientation(model: BodyModel, data: pin.Data, z: np.ndarray) -> np.ndarray:
    pin.forwardKinematics(model.pin_model, data, model.q_from_z(z))
    return data.oMi[6].rotation.copy()


@pytest.fixture(scope="module")
def tumbling(rigid_body_model: BodyModel) -> dict:
    model = rigid_body_model
    session = simulate_session(
        model, SimulationConfig(duration_s=5.0, seed=2, dropout_probability=0.0), motion=Tumble()
    )
    runs = {}
    for threshold in (30.0, 0.0):
        config = PipelineConfig(variant=Variant.FULL, filter=FilterConfig(root_chart_threshold_deg=threshold))
        pipeline = Pipeline(model, config, gyro_bias_rad_s=session.gyro_biases)
        estimates = []
        for measurement in session.measurements:
            estimates += pipeline.push(measurement, measurement.stamp_s)
        estimates += pipeline.flush()
        data = model.create_data()
        row = {round(float(t), 6): k for k, t in enumerate(session.marker_truth.times)}
        error = np.array(
            [
                np.degrees(
                    np.linalg.norm(
                        pin.log3(
                            _orientation(model, data, e.position).T
                            @ _orientation(model, data, session.marker_truth.z[row[round(e.stamp_s, 6)]])
                        )
                    )
                )
                for e in estimates
            ]
        )
        runs[threshold] = {"pipeline": pipeline, "estimates": estimates, "error_deg": error}
    return {"session": session, "runs": runs}


def test_a_body_tumbling_through_pitch_90_is_tracked_better_with_the_chart(tumbling: dict) -> None:
    truth = tumbling["session"].marker_truth
    assert np.degrees(np.abs(truth.z[:, 4]).max()) > 89.0 and np.abs(truth.zd[:, 3:]).max() > 200.0
    chart, plain = tumbling["runs"][30.0], tumbling["runs"][0.0]
    assert len(chart["estimates"]) == truth.times.size
    assert chart["pipeline"].stats.resets == 0
    assert chart["pipeline"].ekf.chart.recentred > 20
    assert chart["error_deg"].max() < 1.0  # the first frames included (IK start at rest while it turns)
    assert chart["error_deg"][10:].max() < 0.5
    # Plain Euler angles near their pole: the adaptive process noise keeps them on track, but
    # only with errors several times the chart's (and, before it, with re-initialisations).
    assert plain["error_deg"][10:].max() > 2.0 * chart["error_deg"][10:].max()


def test_published_angles_are_finite_and_continuous(tumbling: dict) -> None:
    estimates = tumbling["runs"][30.0]["estimates"]
    truth = tumbling["session"].marker_truth
    for e in estimates:
        for value in (e.position, e.velocity, e.acceleration, e.effort, e.position_std):
            assert np.isfinite(value).all()
    angles = np.array([e.position[3:] for e in estimates])
    assert np.abs(angles[:, 1]).max() <= math.pi / 2
    steps = np.abs(np.diff(angles, axis=0))
    assert steps[:, [0, 2]].max() < math.pi  # unwrapped: no 2π jumps (near the pole rz, rx swing fast)
    upright = np.abs(np.cos(angles[1:, 1])) > 0.5
    assert steps[upright].max() < 0.1  # away from the pole: smooth (5 rad/s at 100 Hz)
    settled = (truth.times > 0.3) & (np.abs(np.cos(angles[:, 1])) > 0.5)
    velocity = np.array([e.velocity for e in estimates])
    rms = np.sqrt(np.mean((velocity[settled, 3:] - truth.zd[settled, 3:]) ** 2, axis=0))
    assert rms.max() < 0.1, rms  # rad/s: Euler rates in the model's convention
