"""Observation model h(x) and its analytic Jacobians, from one Pinocchio kinematics pass.

For a state ``x = [z, ż, z̈]`` (each of size n):

* marker m on segment i at ``p`` (segment frame):  ``h_m = r_i + A_i p``;
  ``∂h_m/∂z_c = v_c + ω_c × h_m`` on the coordinates c that move segment i, with (v_c, ω_c)
  column c of the WORLD-frame Jacobian of all joints (Pinocchio's ``data.J``).
* gyroscope s on segment i:  ``ω_s = A̅_sᵀ W̅_i ż``  = angular part of the IMU frame's LOCAL
  spatial velocity;  ``∂ω_s/∂ż`` = angular rows of its LOCAL frame Jacobian, ``∂ω_s/∂z`` from
  the frame's velocity derivative (what ``getFrameAccelerationDerivatives`` calls ``v_partial_dq``;
  every IMU's at once from the WORLD-frame Jacobians,
  :func:`~biomech_ekf.observation.imu_equations.frame_acceleration_derivatives`).
* accelerometer s:  ``a_s = A̅_sᵀ A_iᵀ (r̈_i + Ä_i r̅_s + g)`` = the IMU origin's classical
  acceleration in the IMU frame minus ``A_sᵀ g_pin`` with Pinocchio's gravity ``(0, 0, -9.81)``
  (a resting IMU reads +9.81 on its up axis, REP 145). With the spatial acceleration
  ``(α_lin, α_ang)`` and velocity ``(v, ω)`` of the IMU frame in LOCAL coordinates,
  ``a_s = α_lin + ω × v − A_sᵀ g_pin``, so

      ∂a/∂z  = ∂α_lin/∂z + [ω]× ∂v/∂z − [v]× ∂ω/∂z − [A_sᵀ g_pin]× J_ω
      ∂a/∂ż  = ∂α_lin/∂ż + [ω]× J_v   − [v]× J_ω
      ∂a/∂z̈  = J_v

  (``J = (J_v, J_ω)`` the IMU frame's LOCAL Jacobian; a local rotation δθ changes
  ``−A_sᵀ g_pin`` by ``−[A_sᵀ g_pin]× δθ``).

Pinocchio's derivatives are taken in the tangent space of q; for every supported joint (revolute,
prismatic, continuous) that tangent is the coordinate z itself, so they are ∂/∂z.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.observation.imu_equations import frame_acceleration_derivatives, imu_predictions_and_jacobian
from biomech_ekf.observation.marker_equations import marker_jacobian, marker_positions


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a × b of two (k, 3) arrays (np.cross costs ~20 µs of overhead per call)."""
    return np.column_stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ]
    )


class MeasurementModel:
    """Predicted measurements and Jacobians for one :class:`BodyModel`.

    Call :meth:`update` once per filter step with the state; then read any of the predictions
    and Jacobians, which all come from that one kinematics pass.
    """

    def __init__(self, model: BodyModel, pin_model: pin.Model | None = None) -> None:
        """``pin_model``: a copy of ``model.pin_model`` to compute on (the filter's, whose root
        chart moves a joint placement; see :mod:`biomech_ekf.estimation.root_chart`)."""
        self.model = model
        self.pin_model = model.pin_model if pin_model is None else pin_model
        self.data = self.pin_model.createData()
        self.n = model.n
        pm = self.pin_model
        # Markers: index into model.markers of those with a known position, their parent joint
        # and their position expressed in the parent joint frame.
        self.placed_marker_indices = np.array(
            [i for i, m in enumerate(model.markers) if m.position_m is not None], dtype=int
        )
        joint_of_marker = []
        point_in_joint = []
        for i in self.placed_marker_indices:
            spec = model.markers[i]
            frame = pm.frames[model.segments[spec.segment]]
            joint_of_marker.append(frame.parentJoint)
            point_in_joint.append(frame.placement.act(np.asarray(spec.position_m, dtype=float)))
        self._marker_joints = [int(j) for j in np.unique(np.array(joint_of_marker, dtype=int))]
        slot = {j: k for k, j in enumerate(self._marker_joints)}
        self._marker_slot = np.array([slot[j] for j in joint_of_marker], dtype=int)
        self._marker_point_in_joint = np.array(point_in_joint).reshape(-1, 3)
        # Per placed marker: 1 on the tangent columns of the joints that move its segment.
        self._marker_support = np.array([_support_columns(pm, joint) for joint in joint_of_marker], dtype=float)
        self._marker_support = self._marker_support.reshape(len(joint_of_marker), self.n)
        # Marker index (in model.markers) -> row among placed markers, or -1.
        self.placed_row = np.full(len(model.markers), -1, dtype=int)
        self.placed_row[self.placed_marker_indices] = np.arange(self.placed_marker_indices.size)
        # IMUs: parent joint and the IMU placement in the joint frame.
        self._imu_joint = []
        self._imu_placement = []
        for imu in model.imus:
            frame = pm.frames[model.segments[imu.segment]]
            self._imu_joint.append(frame.parentJoint)
            self._imu_placement.append(frame.placement * imu.placement)
        self._imu_rotation = np.array([m.rotation for m in self._imu_placement]).reshape(-1, 3, 3)
        self._imu_in_joint = np.array([m.homogeneous for m in self._imu_placement]).reshape(-1, 4, 4)
        self._imu_joint_array = np.array(self._imu_joint, dtype=np.int64)
        # For the IMU frames' derivatives: each tangent column's joint, the joints' parents, and per
        # IMU the columns that move it.
        self._parents = np.array(pm.parents, dtype=np.int64)
        self._column_joint = np.zeros(self.n, dtype=np.int64)
        for joint in range(1, pm.njoints):
            self._column_joint[pm.joints[joint].idx_v : pm.joints[joint].idx_v + pm.joints[joint].nv] = joint
        self._imu_support = np.array([_support_columns(pm, joint) for joint in self._imu_joint], dtype=bool)
        self._imu_support = self._imu_support.reshape(len(self._imu_joint), self.n)
        self._imu_offset = np.array([m.translation for m in self._imu_placement]).reshape(-1, 3)
        self._gravity = np.asarray(pm.gravity.linear, dtype=float).copy()
        self._world_translation_columns = _world_translation_columns(pm)
        self._derivatives_ready = False
        self._jacobians_ready = False
        self._marker_cache: np.ndarray | None = None

    # ------------------------------------------------------------------ kinematics
    def update(self, z: np.ndarray, zd: np.ndarray, zdd: np.ndarray, imu_derivatives: bool = False) -> None:
        """One kinematics pass at state (z, ż, z̈).

        With ``imu_derivatives`` the pass also prepares the velocity/acceleration derivatives
        the IMU Jacobians need (``computeForwardKinematicsDerivatives``, which fills the joint
        Jacobians ``data.J`` on the way); otherwise only placements, velocities, accelerations and
        joint Jacobians are computed.
        """
        q = self.model.q_from_z(z)
        self._zd, self._zdd = zd, zdd
        pm, data = self.pin_model, self.data
        if imu_derivatives:
            pin.computeForwardKinematicsDerivatives(pm, data, q, zd, zdd)
        else:
            pin.forwardKinematics(pm, data, q, zd, zdd)
            pin.computeJointJacobians(pm, data, q)
        self._derivatives_ready = imu_derivatives
        self._jacobians_ready = True
        self._marker_cache = None

    def update_geometry(self, z: np.ndarray) -> None:
        """Placements and joint Jacobians at z (no velocities): enough for the marker predictions
        and :meth:`marker_jacobian`, in one Pinocchio pass."""
        pin.computeJointJacobians(self.pin_model, self.data, self.model.q_from_z(z))
        self._derivatives_ready = False
        self._jacobians_ready = True
        self._marker_cache = None

    def update_positions(self, z: np.ndarray) -> None:
        """Placements only at z (zeroth-order kinematics): enough for :meth:`marker_positions`;
        the Jacobians need :meth:`update` again."""
        pin.forwardKinematics(self.pin_model, self.data, self.model.q_from_z(z))
        self._derivatives_ready = self._jacobians_ready = False
        self._marker_cache = None

    def _placements(self, joints: list[int]) -> np.ndarray:
        """(J, 4, 4) homogeneous placements oMi of ``joints`` (one conversion per joint: reading
        ``.rotation`` and ``.translation`` apart costs twice as much)."""
        oMi = self.data.oMi
        return np.array([oMi[j].homogeneous for j in joints]).reshape(-1, 4, 4)

    # ------------------------------------------------------------------ markers
    def marker_positions(self) -> np.ndarray:
        """h_m = r_i + A_i p for every placed marker: (k, 3), metres in the world frame.

        Computed once per kinematics pass (:mod:`~biomech_ekf.observation.marker_equations`) and
        shared with :meth:`marker_jacobian`."""
        if self._marker_cache is None:
            self._marker_cache = marker_positions(
                self._placements(self._marker_joints), self._marker_slot, self._marker_point_in_joint
            )
        return self._marker_cache

    def marker_jacobian(self) -> np.ndarray:
        """∂h_m/∂z for every placed marker: (k, 3, n). Requires :meth:`update` or :meth:`update_geometry`.

        From the WORLD-frame Jacobian of all joints that these computed (``data.J``: column
        c is joint c's motion (v_c, ω_c) at the world origin): ``∂h_m/∂z_c = v_c + ω_c × h_m`` on
        the columns that move the marker's segment, 0 elsewhere (one array read, no look-up per
        joint; :func:`~biomech_ekf.observation.marker_equations.marker_jacobian`)."""
        if not self._jacobians_ready:
            raise RuntimeError(
                "marker_jacobian needs update() or update_geometry() first (update_positions computes no Jacobian)"
            )
        return marker_jacobian(self.marker_positions(), self.data.J, self._marker_support)

    # ------------------------------------------------------------------ IMUs
    def _imu_motion(self, indices: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """LOCAL velocity (v, ω) and spatial linear acceleration of the IMU frames, and A_sᵀ g_pin.

        With the IMU placement (R, p) in its joint frame and the joint's LOCAL motion (v_j, ω_j):
        ``ω = Rᵀ ω_j``, ``v = Rᵀ (v_j + ω_j × p)``, likewise for the acceleration.
        """
        data = self.data
        joints = [self._imu_joint[s] for s in indices]
        velocity = np.array([data.v[j].vector for j in joints]).reshape(-1, 6)
        acceleration = np.array([data.a[j].vector for j in joints]).reshape(-1, 6)
        rotation = self._imu_rotation[indices]  # R (joint ← IMU)
        offset = self._imu_offset[indices]
        joint_rotation = self._placements(joints)[:, :3, :3]
        omega = np.einsum("kji,kj->ki", rotation, velocity[:, 3:])
        linear = np.einsum("kji,kj->ki", rotation, velocity[:, :3] + cross(velocity[:, 3:], offset))
        linear_acceleration = np.einsum(
            "kji,kj->ki", rotation, acceleration[:, :3] + cross(acceleration[:, 3:], offset)
        )
        world_rotation = joint_rotation @ rotation
        gravity_local = np.einsum("kji,j->ki", world_rotation, self._gravity)
        return linear, omega, linear_acceleration, gravity_local

    def imu_orientations(self) -> np.ndarray:
        """A_i A̅_s of every IMU (IMU → world), (s, 3, 3), after any kinematics pass."""
        return self._placements(self._imu_joint)[:, :3, :3] @ self._imu_rotation

    def imu_world_motion(self) -> tuple[np.ndarray, np.ndarray]:
        """Every IMU's orientation ``A_i A̅_s`` (IMU → world, (s, 3, 3)) and its point's velocity in the
        world frame ((s, 3), m/s), after :meth:`update`."""
        linear = self._imu_motion(self._indices(None))[0]
        orientation = self.imu_orientations()
        return orientation, np.einsum("kij,kj->ki", orientation, linear)

    def rest_specific_force(self, imus: np.ndarray, stack: np.ndarray | None = None) -> np.ndarray:
        """``−A_sᵀ g`` (s, 3), m/s²: what each accelerometer reads at rest in the current pose.

        From ``stack`` (:meth:`imu_jacobian_stack`'s H of these IMUs, with accelerometers) where the
        root's X, Y, Z prismatic joints lead the tree: its z̈ root-translation columns are ``A_sᵀ``
        (one read); otherwise from the placements."""
        if stack is not None and self._world_translation_columns.size == 3:
            return -(stack[:, 3:6, 2 * self.n + self._world_translation_columns] @ self._gravity)
        return -self._gravity_local(self._indices(imus))

    def _gravity_local(self, indices: list[int]) -> np.ndarray:
        """``A_sᵀ g_pin`` (s, 3) of the given IMUs from their placements."""
        rotation = self._placements([self._imu_joint[s] for s in indices])[:, :3, :3] @ self._imu_rotation[indices]
        return np.einsum("kji,j->ki", rotation, self._gravity)

    def _indices(self, imus: np.ndarray | None) -> list[int]:
        return list(range(len(self.model.imus))) if imus is None else [int(i) for i in imus]

    def gyro(self, imus: np.ndarray | None = None) -> np.ndarray:
        """ω_s = A̅_sᵀ W̅_i ż for the given IMU indices (default all): (s, 3), rad/s."""
        return self._imu_motion(self._indices(imus))[1]

    def accel(self, imus: np.ndarray | None = None) -> np.ndarray:
        """a_s = A̅_sᵀ A_iᵀ (r̈_i + Ä_i r̅_s + g): (s, 3), m/s², specific force in the IMU frame."""
        linear, omega, linear_acceleration, gravity_local = self._imu_motion(self._indices(imus))
        return linear_acceleration + cross(omega, linear) - gravity_local

    def imu_jacobians(
        self, imus: np.ndarray, with_accel: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """Predictions and Jacobians of the given IMUs, stacked per IMU.

        Returns ``(h, H_z, H_zd, H_zdd)`` with ``h`` (s, d), ``H_*`` (s, d, n), d = 3 (gyro)
        or 6 (gyro then accelerometer); ``H_zdd`` is None without accelerometers. The three
        blocks are views into one (s, d, 2n or 3n) array, :meth:`imu_jacobian_stack`.
        Requires :meth:`update` with ``imu_derivatives=True``.
        """
        h, stacked = self.imu_jacobian_stack(imus, with_accel)
        n = self.n
        return h, stacked[..., :n], stacked[..., n : 2 * n], stacked[..., 2 * n :] if with_accel else None

    def imu_jacobian_stack(self, imus: np.ndarray, with_accel: bool) -> tuple[np.ndarray, np.ndarray]:
        """``(h, H)``: predictions (s, d) and ``H = [∂h/∂z, ∂h/∂ż(, ∂h/∂z̈)]`` (s, d, 2n or 3n) of
        the module docstring's equations, from two compiled passes over the kinematics of
        :meth:`update` (:func:`~biomech_ekf.observation.imu_equations.frame_acceleration_derivatives`,
        then :func:`~biomech_ekf.observation.imu_equations.imu_predictions_and_jacobian`; the
        update's H, written once)."""
        if not self._derivatives_ready:
            raise RuntimeError("imu_jacobians needs update(..., imu_derivatives=True) first")
        rows = np.asarray(imus, dtype=np.int64)
        joints = self._imu_joint_array[rows]
        derivatives = frame_acceleration_derivatives(  # per IMU: ∂v/∂z, ∂α/∂z, ∂α/∂ż, J (rows linear then angular)
            self.data.J,
            self.data.dJ,
            self._zd,
            self._zdd,
            self._placements(joints.tolist()),
            self._imu_in_joint[rows],
            joints,
            self._imu_support[rows],
            self._column_joint,
            self._parents,
        )
        if with_accel and self._world_translation_columns.size != 3:
            gravity_local = np.ascontiguousarray(self._gravity_local(rows.tolist()))
        else:  # A_sᵀ g_pin from the Jacobian's root-translation columns (or no accelerometer)
            gravity_local = _NO_GRAVITY
        return imu_predictions_and_jacobian(
            derivatives, self._zd, self._zdd, self._world_translation_columns, self._gravity, gravity_local, with_accel
        )


_NO_GRAVITY = np.empty((0, 3))


def _support_columns(pm: pin.Model, joint: int) -> np.ndarray:
    """(nv,) bool: the tangent columns of the joints that move ``joint`` (its support, itself included)."""
    columns = np.zeros(pm.nv, dtype=bool)
    for support in pm.supports[joint].tolist()[1:]:
        columns[pm.joints[support].idx_v : pm.joints[support].idx_v + pm.joints[support].nv] = True
    return columns


_NO_COLUMNS = np.empty(0, dtype=np.int64)


def _world_translation_columns(pm: pin.Model) -> np.ndarray:
    """The tangent columns of prismatic X, Y, Z joints that lead the tree from the universe with
    unrotated placements (the root's translation), in axis order; empty when the model has none.

    Every link moves with them, so the LOCAL linear Jacobian of any frame in their columns is
    ``A_fᵀ [e_x e_y e_z] = A_fᵀ``."""
    kinds = ("JointModelPX", "JointModelPY", "JointModelPZ")
    if pm.njoints < 4:
        return _NO_COLUMNS
    for joint, kind in enumerate(kinds, start=1):
        if (
            pm.joints[joint].shortname() != kind
            or pm.parents[joint] != joint - 1
            or not np.array_equal(pm.jointPlacements[joint].rotation, np.eye(3))
        ):
            return _NO_COLUMNS
    if any(pm.parents[j] < 3 for j in range(4, pm.njoints)):  # something beside the chain
        return _NO_COLUMNS
    return np.array([pm.joints[j].idx_v for j in (1, 2, 3)], dtype=np.int64)
