"""The IMU predictions and their Jacobian from the frames' kinematic derivatives, compiled (numba).

:func:`frame_acceleration_derivatives` gives, for every IMU frame at once, what Pinocchio's
``getFrameAccelerationDerivatives`` (LOCAL) gives for one: its LOCAL frame Jacobian and the
derivatives ``∂v/∂z``, ``∂α/∂z``, ``∂α/∂ż`` of its spatial velocity and acceleration, from the
WORLD-frame arrays one ``computeForwardKinematicsDerivatives`` pass leaves (``data.J``,
``data.dJ``) and the joint placements. Per IMU s, from its LOCAL frame Jacobian ``J = (J_v, J_ω)``
and those derivatives (rows linear then angular), with the frame velocity ``(v, ω) = J ż`` and the
spatial linear acceleration ``α_lin = J_v z̈ + ½ (∂α_lin/∂ż) ż`` (the bias acceleration is quadratic in ż):

    gyro           ω_s = ω                                ∂/∂z = ∂ω/∂z,  ∂/∂ż = J_ω
    accelerometer  a_s = α_lin + ω × v − A_sᵀ g_pin
                   ∂a/∂z  = ∂α_lin/∂z + [ω]× ∂v/∂z − [v]× ∂ω/∂z − [A_sᵀ g_pin]× J_ω
                   ∂a/∂ż  = ∂α_lin/∂ż + [ω]× J_v   − [v]× J_ω
                   ∂a/∂z̈  = J_v

(the derivation: :mod:`biomech_ekf.observation.measurement_model`). One compiled pass over the
IMUs replaces some twenty batched numpy products of 13 × 6 × 34 arrays, each a few µs of call
overhead (full body, 13 IMUs: ~80 µs of a ~160 µs Jacobian; docs/benchmarks.md, section 5).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import types

_IN = {dims: types.Array(types.float64, dims, "A", readonly=True) for dims in (1, 2, 3, 4)}
_COLUMNS = types.Array(types.int64, 1, "A", readonly=True)
_SUPPORT = types.Array(types.boolean, 2, "A", readonly=True)
_DERIVATIVES_SIGNATURE = types.float64[:, :, :, ::1](
    _IN[2], _IN[2], _IN[1], _IN[1], _IN[3], _IN[3], _COLUMNS, _SUPPORT, _COLUMNS, _COLUMNS
)


@numba.njit(inline="always")
def _to_frame(rotation: np.ndarray, translation: np.ndarray, motion: np.ndarray, out: np.ndarray) -> None:
    """``out = oMf⁻¹ m`` for a WORLD motion ``m = (v, ω)``: ``ω' = Rᵀ ω``, ``v' = Rᵀ (v − p × ω)``."""
    v0 = motion[0] - (translation[1] * motion[5] - translation[2] * motion[4])
    v1 = motion[1] - (translation[2] * motion[3] - translation[0] * motion[5])
    v2 = motion[2] - (translation[0] * motion[4] - translation[1] * motion[3])
    for a in range(3):
        out[a] = rotation[0, a] * v0 + rotation[1, a] * v1 + rotation[2, a] * v2
        out[3 + a] = rotation[0, a] * motion[3] + rotation[1, a] * motion[4] + rotation[2, a] * motion[5]


@numba.njit(inline="always")
def _cross_motion(a: np.ndarray, b: np.ndarray, out: np.ndarray, add: bool) -> None:
    """``out (+)= a × b``, the motion cross product ``(a_ω × b_v + a_v × b_ω, a_ω × b_ω)``."""
    l0 = a[4] * b[2] - a[5] * b[1] + a[1] * b[5] - a[2] * b[4]
    l1 = a[5] * b[0] - a[3] * b[2] + a[2] * b[3] - a[0] * b[5]
    l2 = a[3] * b[1] - a[4] * b[0] + a[0] * b[4] - a[1] * b[3]
    w0 = a[4] * b[5] - a[5] * b[4]
    w1 = a[5] * b[3] - a[3] * b[5]
    w2 = a[3] * b[4] - a[4] * b[3]
    if not add:
        out[:] = 0.0
    out[0] += l0
    out[1] += l1
    out[2] += l2
    out[3] += w0
    out[4] += w1
    out[5] += w2


@numba.njit(_DERIVATIVES_SIGNATURE, cache=True, nogil=True)
def frame_acceleration_derivatives(
    J_world: np.ndarray,
    dJ_world: np.ndarray,
    zd: np.ndarray,
    zdd: np.ndarray,
    joint_placements: np.ndarray,
    frame_in_joint: np.ndarray,
    frame_joint: np.ndarray,
    support: np.ndarray,
    column_joint: np.ndarray,
    parents: np.ndarray,
) -> np.ndarray:  # pragma: no cover - compiled (tested against Pinocchio's, test_jacobians.py)
    """Per frame f: ``∂v/∂z, ∂α/∂z, ∂α/∂ż, J`` (f, 4, 6, n), LOCAL, rows linear then angular: the
    four blocks of Pinocchio's ``getFrameAccelerationDerivatives(..., LOCAL)`` for every frame in one
    pass (its backward step, Carpentier & Mansard, "Analytical derivatives of rigid body dynamics
    algorithms", RSS 2018), instead of one call and four array conversions per frame.

    ``J_world``, ``dJ_world`` (6, n): the WORLD-frame joint Jacobian and its time derivative
    (``data.J``, ``data.dJ`` after ``computeForwardKinematicsDerivatives``: column c is coordinate
    c's motion ``S_c`` at the world origin, and ``Ṡ_c``); ``joint_placements`` (f, 4, 4): the world
    placement ``oMi`` of each frame's joint ``frame_joint`` (f,), ``frame_in_joint`` (f, 4, 4): the
    frame's in it (``oMf = oMi iMf``); ``support`` (f, n): the columns that move it;
    ``column_joint`` (n,): the joint of each column; ``parents``: each joint's parent (0: the
    universe; a parent's index is below its child's, as Pinocchio orders joints). With ``X = oMf⁻¹``
    (world motion → frame), the frame's LOCAL velocity ``v_f = X ov_k`` and, for each column c of a
    joint whose parent is p,

        ∂α/∂z̈_c = ∂v/∂ż_c = X S_c                              (the LOCAL Jacobian)
        ∂v/∂z_c  = (X ov_p) × X S_c
        ∂α/∂ż_c  = (X ov_p − v_f) × X S_c + X Ṡ_c
        ∂α/∂z_c  = (X oa_p) × X S_c + (X ov_p − v_f) × ∂v/∂z_c

    (``×`` the motion cross product; ``ov_p = Σ S ż``, ``oa_p = Σ (S z̈ + Ṡ ż)`` over the parent's
    support, its WORLD spatial velocity and acceleration; both 0 where p is the universe).
    """
    n = J_world.shape[1]
    joints = parents.size
    count = frame_joint.size
    ov = np.zeros((joints, 6))  # each joint's own columns first, then down the tree
    oa = np.zeros((joints, 6))
    for c in range(n):
        k = column_joint[c]
        for r in range(6):
            ov[k, r] += J_world[r, c] * zd[c]
            oa[k, r] += J_world[r, c] * zdd[c] + dJ_world[r, c] * zd[c]
    for k in range(1, joints):
        if parents[k] > 0:
            for r in range(6):
                ov[k, r] += ov[parents[k], r]
                oa[k, r] += oa[parents[k], r]
    out = np.zeros((count, 4, 6, n))
    frame_velocity = np.empty(6)
    parent_velocity = np.empty(6)
    parent_acceleration = np.empty(6)
    relative = np.empty(6)
    motion = np.empty(6)
    rate = np.empty(6)
    R = np.empty((3, 3))
    p = np.empty(3)
    for f in range(count):
        Ri, Rl = joint_placements[f, :3, :3], frame_in_joint[f, :3, :3]
        for a in range(3):
            p[a] = joint_placements[f, a, 3]
            for b in range(3):
                R[a, b] = Ri[a, 0] * Rl[0, b] + Ri[a, 1] * Rl[1, b] + Ri[a, 2] * Rl[2, b]
                p[a] += Ri[a, b] * frame_in_joint[f, b, 3]
        _to_frame(R, p, ov[frame_joint[f]], frame_velocity)
        for c in range(n):
            if not support[f, c]:
                continue
            _to_frame(R, p, J_world[:, c], motion)
            _to_frame(R, p, dJ_world[:, c], rate)
            parent = parents[column_joint[c]]
            jacobian, dv_dz, da_dz, da_dzd = out[f, 3, :, c], out[f, 0, :, c], out[f, 1, :, c], out[f, 2, :, c]
            jacobian[:] = motion
            if parent > 0:
                _to_frame(R, p, ov[parent], parent_velocity)
                _to_frame(R, p, oa[parent], parent_acceleration)
                _cross_motion(parent_velocity, motion, dv_dz, False)
            else:
                parent_velocity[:] = 0.0
            for r in range(6):
                relative[r] = parent_velocity[r] - frame_velocity[r]
            _cross_motion(relative, motion, da_dzd, False)
            for r in range(6):
                da_dzd[r] += rate[r]
            if parent > 0:
                _cross_motion(parent_acceleration, motion, da_dz, False)
                _cross_motion(relative, dv_dz, da_dz, True)
    return out


_SIGNATURE = types.Tuple((types.float64[:, ::1], types.float64[:, :, ::1]))(
    _IN[4], _IN[1], _IN[1], _COLUMNS, _IN[1], _IN[2], types.boolean
)


@numba.njit(_SIGNATURE, cache=True, nogil=True)  # compiled (or loaded from cache) at import
def imu_predictions_and_jacobian(
    derivatives: np.ndarray,
    zd: np.ndarray,
    zdd: np.ndarray,
    gravity_columns: np.ndarray,
    gravity: np.ndarray,
    gravity_local: np.ndarray,
    with_accel: bool,
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled (tested through MeasurementModel)
    """``(h, H)``: predictions (s, d) and ``H = [∂h/∂z, ∂h/∂ż(, ∂h/∂z̈)]`` (s, d, 2n or 3n), d = 6
    with accelerometers, else 3 (gyros do not touch z̈).

    ``derivatives`` (s, 4, 6, n): per IMU ``∂v/∂z, ∂α/∂z, ∂α/∂ż, J`` (LOCAL, rows linear then
    angular). ``A_sᵀ g_pin`` is ``J_v[:, gravity_columns] g_pin`` when ``gravity_columns`` holds the
    root's three world-aligned prismatic columns (their LOCAL linear Jacobian is ``A_sᵀ``), else
    ``gravity_local`` (s, 3).
    """
    count, n = derivatives.shape[0], derivatives.shape[3]
    d = 6 if with_accel else 3
    H = np.zeros((count, d, 3 * n if with_accel else 2 * n))
    h = np.empty((count, d))
    velocity = np.empty(6)
    g = np.empty(3)
    for k in range(count):
        dv, da, dadv, J = derivatives[k, 0], derivatives[k, 1], derivatives[k, 2], derivatives[k, 3]
        for r in range(6):
            total = 0.0
            for c in range(n):
                total += J[r, c] * zd[c]
            velocity[r] = total
        for a in range(3):
            h[k, a] = velocity[3 + a]
            for c in range(n):
                H[k, a, c] = dv[3 + a, c]
                H[k, a, n + c] = J[3 + a, c]
        if not with_accel:
            continue
        v0, v1, v2, w0, w1, w2 = velocity[0], velocity[1], velocity[2], velocity[3], velocity[4], velocity[5]
        for a in range(3):
            if gravity_columns.size == 3:
                g[a] = J[a, gravity_columns[0]] * gravity[0] + J[a, gravity_columns[1]] * gravity[1]
                g[a] += J[a, gravity_columns[2]] * gravity[2]
            else:
                g[a] = gravity_local[k, a]
        g0, g1, g2 = g[0], g[1], g[2]
        for a in range(3):
            total = 0.0
            for c in range(n):
                total += J[a, c] * zdd[c] + 0.5 * dadv[a, c] * zd[c]
            h[k, 3 + a] = total
        h[k, 3] += w1 * v2 - w2 * v1 - g0
        h[k, 4] += w2 * v0 - w0 * v2 - g1
        h[k, 5] += w0 * v1 - w1 * v0 - g2
        for c in range(n):
            x0, x1, x2 = dv[0, c], dv[1, c], dv[2, c]  # ∂v/∂z_c
            y0, y1, y2 = dv[3, c], dv[4, c], dv[5, c]  # ∂ω/∂z_c
            l0, l1, l2 = J[0, c], J[1, c], J[2, c]  # J_v
            j0, j1, j2 = J[3, c], J[4, c], J[5, c]  # J_ω
            H[k, 3, c] = da[0, c] + (w1 * x2 - w2 * x1) - (v1 * y2 - v2 * y1) - (g1 * j2 - g2 * j1)
            H[k, 4, c] = da[1, c] + (w2 * x0 - w0 * x2) - (v2 * y0 - v0 * y2) - (g2 * j0 - g0 * j2)
            H[k, 5, c] = da[2, c] + (w0 * x1 - w1 * x0) - (v0 * y1 - v1 * y0) - (g0 * j1 - g1 * j0)
            H[k, 3, n + c] = dadv[0, c] + (w1 * l2 - w2 * l1) - (v1 * j2 - v2 * j1)
            H[k, 4, n + c] = dadv[1, c] + (w2 * l0 - w0 * l2) - (v2 * j0 - v0 * j2)
            H[k, 5, n + c] = dadv[2, c] + (w0 * l1 - w1 * l0) - (v0 * j1 - v1 * j0)
            H[k, 3, 2 * n + c] = l0
            H[k, 4, 2 * n + c] = l1
            H[k, 5, 2 * n + c] = l2
    return h, H
