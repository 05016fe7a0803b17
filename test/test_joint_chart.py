"""Joint charts (biomech_ekf/estimation/root_chart.py): every 3-DOF joint built as three revolutes
(shoulders, hips, lumbar, neck) in an Euler chart of its own. Re-centring is exact, the Jacobians
hold in any chart, the output is the model's convention, and an arm raised sideways through 90°
abduction (the shoulder's gimbal lock) is tracked where plain Euler angles are not."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from jacobian_check import assert_jacobians_match_central_differences
from scipy.spatial.transform import Rotation

from biomech_ekf.estimation.ekf import FilterConfig, MotionEKF
from biomech_ekf.estimation.root_chart import ChartSet, EulerChart
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.observation.measurement_model import MeasurementModel
from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant
from biomech_ekf.simulation import SimulationConfig, simulate_session
from biomech_ekf.simulation.motion import Motion

BALL_JOINTS = [
    "l_hip_flexion",
    "lumbar_flexion",
    "l_shoulder_flexion",
    "neck_flexion",
    "r_shoulder_flexion",
    "r_hip_flexion",
]


def _charts(model: BodyModel, threshold_deg: float = 45.0) -> tuple[ChartSet, MeasurementModel]:
    mm = MeasurementModel(model, pin_model=EulerChart.model_copy(model))
    return ChartSet.build(model, mm.pin_model, 30.0, threshold_deg), mm


def _helper_joints(charts: ChartSet) -> set[int]:
    """Pinocchio joints of the charts' massless helper links (their frames belong to the chart)."""
    joints = set()
    for chart in charts:
        first = chart._joint
        joints |= {first, first + 1}
    return joints


def _random_state(model: BodyModel, charts: ChartSet, rng: np.random.Generator) -> np.ndarray:
    n = model.n
    x = np.concatenate([rng.normal(0, 0.5, n), rng.normal(0, 2.0, n), rng.normal(0, 10.0, n)])
    for chart in charts:
        x[chart.indices] = rng.uniform(-1.2, 1.2, 3)
        x[chart.indices[1]] = rng.choice([-1.0, 1.0]) * rng.uniform(0.9, 1.2)  # past every threshold
    return x


def _kinematics(mm: MeasurementModel, x: np.ndarray, skip: set[int]) -> dict[str, np.ndarray]:
    """World pose and LOCAL spatial velocity/acceleration of every segment, markers, IMU readings."""
    n = mm.n
    mm.update(x[:n], x[n : 2 * n], x[2 * n :], imu_derivatives=True)
    data = mm.data
    kept = [j for j in range(1, mm.pin_model.njoints) if j not in skip]
    return {
        "pose": np.array([data.oMi[j].homogeneous for j in kept]),
        "velocity": np.array([data.v[j].vector for j in kept]),
        "acceleration": np.array([data.a[j].vector for j in kept]),
        "markers": mm.marker_positions().copy(),
        "gyro": mm.gyro().copy(),
        "accel": mm.accel().copy(),
    }


def test_every_ball_joint_of_the_full_body_model_has_a_chart(full_body_model: BodyModel) -> None:
    model = full_body_model
    charts, _ = _charts(model)
    assert charts.root is not None and charts.root.name == "pelvis_rz" and charts.root is charts.charts[0]
    assert [c.name for c in charts.joints] == BALL_JOINTS  # not the 2-DOF elbows and ankles
    shoulder = charts.by_name["l_shoulder_flexion"]
    assert [model.coordinate_names[i] for i in shoulder.indices] == [
        "l_shoulder_flexion",
        "l_shoulder_abduction",
        "l_shoulder_rotation",
    ]
    assert shoulder.continuous_branch and not charts.by_name["l_hip_flexion"].continuous_branch
    assert not ChartSet.build(model, model.pin_model)  # never on the shared model
    assert [c.name for c in ChartSet.build(model, EulerChart.model_copy(model), 30.0, 0.0)] == ["pelvis_rz"]
    ekf = MotionEKF(model, FilterConfig())
    assert ekf.chart is ekf.charts.root and len(ekf.charts) == 7
    assert len(MotionEKF(model, FilterConfig(joint_chart_threshold_deg=0.0)).charts) == 1


def test_the_reference_is_composed_with_the_joint_placement(full_body_model: BodyModel) -> None:
    """R_ref in the rotation of the chain's first joint placement, after the URDF's; its translation
    from the parent unchanged; the shared model untouched."""
    model = full_body_model
    charts, mm = _charts(model)
    joint = model.pin_model.getJointId("l_shoulder_flexion")
    base = model.pin_model.jointPlacements[joint]
    reference = pin.exp3(np.array([0.3, -1.0, 2.0]))
    charts.by_name["l_shoulder_flexion"].set_reference(reference)
    placement = mm.pin_model.jointPlacements[joint]
    np.testing.assert_array_equal(placement.translation, base.translation)
    np.testing.assert_allclose(placement.rotation, base.rotation @ reference, atol=1e-15)
    assert np.linalg.norm(base.translation) > 0.1  # the shoulder is offset from the torso frame
    np.testing.assert_array_equal(model.pin_model.jointPlacements[joint].rotation, np.eye(3))


@pytest.mark.parametrize("name", ["l_shoulder_flexion", "r_shoulder_flexion", "l_hip_flexion", "lumbar_flexion"])
def test_recentring_a_joint_chart_keeps_every_marker_segment_motion_and_imu_reading(
    full_body_model: BodyModel, name: str
) -> None:
    model = full_body_model
    rng = np.random.default_rng(len(name))
    charts, mm = _charts(model)
    for chart in charts:  # every chart away from the identity, the re-centred one among them
        chart.set_reference(pin.exp3(rng.normal(size=3)))
    chart = charts.by_name[name]
    x = _random_state(model, charts, rng)
    skip = {chart._joint, chart._joint + 1}
    before = _kinematics(mm, x, skip)
    assert chart.needs_recentring(x) and charts.due(x)
    x_new, P_new = chart.recentre(x, np.eye(x.size))
    np.testing.assert_array_equal(x_new[chart.indices], 0.0)
    after = _kinematics(mm, x_new, skip)
    for key, value in before.items():
        np.testing.assert_allclose(after[key], value, rtol=0, atol=1e-9 * max(1.0, np.abs(value).max()), err_msg=key)
    untouched = np.setdiff1d(np.arange(x.size), chart.state_indices)  # every other coordinate
    np.testing.assert_array_equal(x_new[untouched], x[untouched])
    assert np.allclose(P_new, P_new.T) and np.linalg.eigvalsh(P_new).min() > 0.0
    # G's diagonal blocks: T = J(0)⁻¹ J(a) (velocity, acceleration and position alike)
    _, G = chart.transform(x)
    T = np.linalg.solve(chart.jacobian(np.zeros(3)), chart.jacobian(x[chart.indices]))
    for block in range(3):
        np.testing.assert_allclose(G[3 * block : 3 * block + 3, 3 * block : 3 * block + 3], T, atol=1e-7)


def test_jacobians_match_central_differences_with_a_shoulder_reference(full_body_model: BodyModel) -> None:
    model = full_body_model
    rng = np.random.default_rng(7)
    charts, mm = _charts(model)
    # the arm raised sideways by 90° in the reference: the model's own abduction would be at its pole
    charts.by_name["l_shoulder_flexion"].set_reference(pin.utils.rotate("x", math.pi / 2) @ pin.utils.rotate("y", 0.3))
    charts.by_name["r_hip_flexion"].set_reference(pin.exp3(np.array([0.2, -0.4, 0.6])))
    n = model.n
    state = [rng.normal(0, 0.3, n), rng.normal(0, 2.0, n), rng.normal(0, 10.0, n)]
    assert_jacobians_match_central_differences(mm, state)


def _check_output_against_the_shared_model(
    model: BodyModel, mm: MeasurementModel, x: np.ndarray, out, tau_chart
) -> None:
    """The output rebuilds every segment's world pose, velocity and acceleration with the shared
    (chart-free) model, and its generalised forces are RNEA there (the same power)."""
    n = model.n
    z, zd, zdd = x[:n], x[n : 2 * n], x[2 * n :]
    shared, data = model.pin_model, model.pin_model.createData()
    chart_data = mm.pin_model.createData()
    q_out = model.q_from_z(out.position)
    pin.forwardKinematics(shared, data, q_out, out.velocity, out.acceleration)
    pin.forwardKinematics(mm.pin_model, chart_data, model.q_from_z(z), zd, zdd)
    for segment, frame in model.segments.items():
        j = shared.frames[frame].parentJoint
        np.testing.assert_allclose(data.oMi[j].homogeneous, chart_data.oMi[j].homogeneous, atol=1e-12, err_msg=segment)
        np.testing.assert_allclose(data.v[j].vector, chart_data.v[j].vector, atol=1e-9, err_msg=segment)
        np.testing.assert_allclose(data.a[j].vector, chart_data.a[j].vector, atol=1e-8, err_msg=segment)
    tau_out = pin.rnea(shared, data, q_out, out.velocity, out.acceleration)
    np.testing.assert_allclose(out.effort, tau_out, atol=1e-8 * max(1.0, np.abs(tau_out).max()))
    assert float(out.effort @ out.velocity) == pytest.approx(float(tau_chart @ zd), rel=1e-9)


def test_output_is_the_model_convention_with_rates_and_torques(full_body_model: BodyModel) -> None:
    model = full_body_model
    rng = np.random.default_rng(11)
    charts, mm = _charts(model)
    for chart in charts:
        chart.set_reference(pin.exp3(rng.normal(0.0, 0.4, 3)))
    n = model.n
    x = _random_state(model, charts, rng)
    z, zd, zdd = x[:n], x[n : 2 * n], x[2 * n :]
    tau_chart = pin.rnea(mm.pin_model, mm.pin_model.createData(), model.q_from_z(z), zd, zdd).copy()
    out = charts.output(z, zd, zdd, tau_chart, np.eye(n) * 1e-4)
    assert not out.singular
    _check_output_against_the_shared_model(model, mm, x, out, tau_chart)
    for chart in charts:
        np.testing.assert_array_equal(chart.published, out.position[chart.indices])
        if not chart.continuous_branch:
            assert abs(out.position[chart.indices[1]]) <= math.pi / 2
    # identity everywhere: the state itself
    charts.reset()
    plain = charts.output(z, zd, zdd, tau_chart, np.eye(n) * 1e-4)
    assert plain.position is z and plain.velocity is zd


def test_an_arm_raised_over_the_horizontal_is_published_with_abduction_beyond_90(full_body_model: BodyModel) -> None:
    """The shoulder's abduction range reaches 178°: the arm at 120° abduction is published so, not
    as 60° with flexion and rotation turned by 180°; an arm a little past its rotation limit keeps
    its branch."""
    model = full_body_model
    charts, mm = _charts(model)
    chart = charts.by_name["l_shoulder_flexion"]
    n = model.n
    for truth, expect_abduction in (([0.2, math.radians(120.0), -0.3], math.radians(120.0)), ([-0.5, 1.0, 1.7], 1.0)):
        chart.reset()
        chart.set_reference(chart.rotation(np.array(truth)) @ chart.rotation(np.array([0.0, -0.2, 0.0])))
        x = np.zeros(3 * n)
        x[chart.indices] = [0.0, 0.2, 0.0]
        x[n + chart.indices] = [0.5, -1.0, 2.0]
        tau_chart = pin.rnea(mm.pin_model, mm.pin_model.createData(), model.q_from_z(x[:n]), x[n : 2 * n], x[2 * n :])
        for published in (None, np.array(truth)):
            chart.published = published
            out = charts.output(x[:n], x[n : 2 * n], x[2 * n :], tau_chart.copy(), np.eye(n) * 1e-4, commit=False)
            np.testing.assert_allclose(out.position[chart.indices], truth, atol=1e-9)
            assert out.position[chart.indices[1]] == pytest.approx(expect_abduction, abs=1e-9)
            _check_output_against_the_shared_model(model, mm, x, out, tau_chart)


def test_output_at_the_shoulder_pole_is_finite_and_counted(full_body_model: BodyModel) -> None:
    model = full_body_model
    charts, _ = _charts(model)
    chart = charts.by_name["r_shoulder_flexion"]
    chart.set_reference(chart.rotation(np.array([0.4, math.pi / 2, -0.2])))  # abduction exactly 90°
    n = model.n
    zd = np.zeros(n)
    zd[chart.indices] = [1.0, 2.0, -3.0]
    out = charts.output(np.zeros(n), zd, np.full(n, 5.0), np.ones(n), np.eye(n) * 1e-4)
    assert out.singular and chart.singular_outputs == 1 and charts.singular_outputs == 1
    for value in (out.position, out.velocity, out.acceleration, out.effort, out.position_std):
        assert np.isfinite(value).all()
    assert out.position[chart.indices[1]] == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(chart.rotation(out.position[chart.indices]), chart.reference, atol=1e-12)


def test_soft_limits_apply_to_a_charted_joint_only_while_its_reference_is_the_identity(
    full_body_model: BodyModel,
) -> None:
    model = full_body_model
    ekf = MotionEKF(model, FilterConfig())
    shoulder = ekf.charts.by_name["l_shoulder_flexion"]
    z = np.zeros(model.n)
    rotation = shoulder.indices[2]
    z[rotation] = model.upper_limits[rotation] + 0.2  # past the URDF limit, |abduction| < threshold
    ekf.initialise(0.0, z)
    ekf._informed_s[:] = 1.0  # nothing observed for a second
    x, P = ekf.x.copy(), ekf.P.copy()
    assert ekf._soft_limits() == 1 and ekf.z[rotation] < z[rotation] - 0.05
    ekf.x, ekf.P = x.copy(), P.copy()
    shoulder.set_reference(pin.utils.rotate("x", 1.0))  # the chart moved: its angles are not the URDF's
    assert ekf._soft_limits() == 0 and ekf.z[rotation] == z[rotation]


def test_snapshot_restore_and_reset_carry_every_joint_reference(full_body_model: BodyModel) -> None:
    model = full_body_model
    ekf = MotionEKF(model, FilterConfig())
    shoulder = ekf.charts.by_name["l_shoulder_flexion"]
    z = np.zeros(model.n)
    z[shoulder.indices] = [0.1, 1.3, -0.2]  # abduction 74° > 60°: re-centred at the first step
    ekf.initialise(0.0, z)
    ekf.predict(0.01)
    assert shoulder.recentred == 1 and ekf.recentred_chart is shoulder
    assert [c.identity for c in ekf.charts] == [c is not shoulder for c in ekf.charts]
    np.testing.assert_allclose(shoulder.reference, shoulder.rotation(z[shoulder.indices]), atol=1e-6)
    snapshot = ekf.snapshot()
    assert set(snapshot.joint_charts) == set(BALL_JOINTS)
    ekf.reset()
    assert all(c.identity for c in ekf.charts)
    ekf.restore(snapshot)
    np.testing.assert_array_equal(shoulder.reference, snapshot.joint_charts["l_shoulder_flexion"].reference)
    placement = ekf.measurement_model.pin_model.jointPlacements[shoulder._joint]
    np.testing.assert_allclose(
        placement.rotation, model.pin_model.jointPlacements[shoulder._joint].rotation @ shoulder.reference
    )


# ---------------------------------------------------------------------- an arm raised sideways
class ArmRaise:
    """The full-body model moving a little everywhere (the generic style at 0.3× amplitude) while
    the left arm is raised sideways from 20° to 150° abduction and back at 0.4 Hz, with a small
    forward-backward swing and an axial rotation in the arm's own frame: a smooth motion in SO(3)
    that passes ~6° from the shoulder's gimbal lock (90° abduction) twice a cycle, where its
    flexion and rotation turn by ~180° within a few frames (truth Euler rates of ~80 rad/s).

    Truth: the relative rotation ``R = Rx(θ) Ry(φ) Rz(ψ)`` of the upper arm in the torso frame,
    its angular velocity analytic, its acceleration by a 4th-order difference of it; the model's
    angles (scipy's intrinsic Y-X-Z angles, the chain being ``Ry(−b₁) Rx(b₂) Rz(−b₃)``) continuous
    sample to sample, their rates ``J(b)⁻¹ ω`` and accelerations ``J(b)⁻¹ (α − J̇ ḃ)``."""

    still_s = 0.0

    def __init__(self, model: BodyModel) -> None:
        self.base = Motion(model, style="generic", still_s=0.0, onset_s=0.3, speed_m_s=0.0, amplitude_scale=0.3, seed=0)
        self.indices = [model.coordinate_index(f"l_shoulder_{m}") for m in ("flexion", "abduction", "rotation")]
        self.axes = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # the left shoulder's k₁, k₂, k₃
        self.w = 2.0 * math.pi * 0.4

    def relative(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        w = self.w
        theta, theta_d = (
            math.radians(20.0) + math.radians(65.0) * (1.0 - math.cos(w * t)),
            math.radians(65.0) * w * math.sin(w * t),
        )
        phi, phi_d = 0.12 * math.sin(1.9 * t), 0.228 * math.cos(1.9 * t)
        psi, psi_d = 0.3 * math.sin(1.3 * t + 0.5), 0.39 * math.cos(1.3 * t + 0.5)
        Ry, Rz = pin.utils.rotate("y", phi), pin.utils.rotate("z", psi)
        R = pin.utils.rotate("x", theta) @ Ry @ Rz
        omega = (
            Rz.T @ Ry.T @ np.array([theta_d, 0.0, 0.0])
            + Rz.T @ np.array([0.0, phi_d, 0.0])
            + np.array([0.0, 0.0, psi_d])
        )
        return R, omega

    def _alpha(self, t: float, h: float = 1e-4) -> np.ndarray:
        w = [self.relative(t + k * h)[1] for k in (-2, -1, 1, 2)]
        return (w[0] - 8.0 * w[1] + 8.0 * w[2] - w[3]) / (12.0 * h)

    def _jacobian(self, b: np.ndarray) -> np.ndarray:
        k1, k2, k3 = self.axes
        E2, E3 = pin.exp3(b[1] * k2), pin.exp3(b[2] * k3)
        return np.column_stack([E3.T @ E2.T @ k1, E3.T @ k2, k3])

    def __call__(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        z, zd, zdd = (np.array(v) for v in self.base(t))
        previous = None
        for k, tk in enumerate(t):
            R, omega = self.relative(float(tk))
            y, x, zz = Rotation.from_matrix(R).as_euler("YXZ")
            b = np.array([-y, x, -zz])
            if previous is not None:  # the solution nearer the previous sample, unwrapped
                candidates = [b, np.array([b[0] + math.pi, math.pi - b[1], b[2] + math.pi])]
                for c in candidates:
                    c[[0, 2]] = previous[[0, 2]] + (c[[0, 2]] - previous[[0, 2]] + math.pi) % (2.0 * math.pi) - math.pi
                b = min(candidates, key=lambda c: float(np.abs(c - previous).sum()))
            previous = b
            J = self._jacobian(b)
            bd = np.linalg.solve(J, omega)
            Jd = (self._jacobian(b + 1e-6 * bd) - self._jacobian(b - 1e-6 * bd)) / 2e-6
            z[k, self.indices], zd[k, self.indices] = b, bd
            zdd[k, self.indices] = np.linalg.solve(J, self._alpha(float(tk)) - Jd @ bd)
        return z, zd, zdd


def _upper_arm(model: BodyModel, data: pin.Data, z: np.ndarray, zd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The left upper arm's rotation in the torso frame and its angular velocity (LOCAL)."""
    pm = model.pin_model
    pin.forwardKinematics(pm, data, model.q_from_z(z), zd)
    torso, arm = pm.getJointId("lumbar_rotation"), pm.getJointId("l_shoulder_rotation")
    return data.oMi[torso].rotation.T @ data.oMi[arm].rotation, data.v[arm].angular.copy()


@pytest.fixture(scope="module")
def arm_raise(full_body_model: BodyModel) -> dict:
    model = full_body_model
    motion = ArmRaise(model)
    session = simulate_session(model, SimulationConfig(duration_s=6.0, seed=4, dropout_probability=0.0), motion=motion)
    truth = session.marker_truth
    row = {round(float(t), 6): k for k, t in enumerate(truth.times)}
    data = model.create_data()
    runs = {}
    for name, filter_config in (("charts", FilterConfig()), ("plain", FilterConfig(joint_chart_threshold_deg=0.0))):
        config = PipelineConfig(variant=Variant.FULL, filter=filter_config)
        pipeline = Pipeline(model, config, gyro_bias_rad_s=session.gyro_biases)
        estimates = []
        for measurement in session.measurements:
            estimates += pipeline.push(measurement, measurement.stamp_s)
        estimates += pipeline.flush()
        error, omega_error = [], []
        for e in estimates:
            k = row[round(e.stamp_s, 6)]
            R, omega = _upper_arm(model, data, e.position, e.velocity)
            R_true, omega_true = _upper_arm(model, data, truth.z[k], truth.zd[k])
            error.append(np.degrees(np.linalg.norm(pin.log3(R.T @ R_true))))
            omega_error.append(np.linalg.norm(omega - omega_true))
        runs[name] = {
            "pipeline": pipeline,
            "estimates": estimates,
            "error_deg": np.array(error),
            "omega_error": np.array(omega_error),
        }
    return {"session": session, "motion": motion, "runs": runs}


def test_an_arm_raised_sideways_through_90_is_tracked_better_with_the_joint_charts(arm_raise: dict) -> None:
    truth = arm_raise["session"].marker_truth
    shoulder = arm_raise["motion"].indices
    abduction = np.degrees(truth.z[:, shoulder[1]])
    assert abduction.max() > 80.0 and np.abs(truth.zd[:, shoulder]).max() > 50.0  # close to the pole, fast there
    charted, plain = arm_raise["runs"]["charts"], arm_raise["runs"]["plain"]
    assert len(charted["estimates"]) == truth.times.size
    stats = charted["pipeline"].stats
    assert stats.resets == 0 and not stats.divergences
    assert stats.joint_chart_recentrings >= 4  # the left shoulder, about once per pass by the pole (five)
    assert charted["pipeline"].ekf.charts.by_name["l_shoulder_flexion"].recentred == stats.joint_chart_recentrings
    assert charted["error_deg"][10:].max() < 1.0  # after the first 0.1 s (IK at t = 0, the body moving)
    assert charted["error_deg"][30:].max() < 0.5
    assert np.sqrt(np.mean(charted["omega_error"][30:] ** 2)) < 0.02  # rad/s, the published rates
    # Plain Euler angles cross their pole where the arm passes beside it: errors many times the chart's.
    assert plain["error_deg"][30:].max() > 5.0 * charted["error_deg"][30:].max()
    assert plain["error_deg"][30:].max() > 1.5


def test_published_shoulder_angles_are_finite_continuous_and_in_the_urdf_range(arm_raise: dict) -> None:
    estimates = arm_raise["runs"]["charts"]["estimates"]
    shoulder = arm_raise["motion"].indices
    for e in estimates:
        for value in (e.position, e.velocity, e.acceleration, e.effort, e.position_std):
            assert np.isfinite(value).all()
    angles = np.array([e.position[shoulder] for e in estimates])
    assert np.degrees(angles[:, 1]).max() > 140.0  # abduction past 90° as the URDF range has it
    model = arm_raise["runs"]["charts"]["pipeline"].model
    lower, upper = model.lower_limits[shoulder], model.upper_limits[shoulder]
    excess = np.maximum(lower - angles, angles - upper).max(axis=1)
    # beyond the URDF range only while flexion and rotation swing by the pole, and less than the
    # 30° after which the other branch is taken
    beyond = excess > 0.0
    assert (np.abs(np.cos(angles[beyond, 1])) < 0.2).all() and excess.max() < math.radians(30.0)
    steps = np.abs(np.diff(angles, axis=0))
    assert steps.max() < math.pi  # no 2π jumps (near the pole flexion and rotation swing fast)
    away = np.abs(np.cos(angles[1:, 1])) > 0.5
    assert steps[away].max() < 0.1  # away from the pole: smooth (≤ 3 rad/s at 100 Hz)
