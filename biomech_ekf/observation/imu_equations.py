"""The IMU predictions and their Jacobian from Pinocchio's frame derivatives, compiled (numba).

Per IMU s, from its LOCAL frame Jacobian ``J = (J_v, J_ω)`` and the derivatives Pinocchio's
``getFrameAccelerationDerivatives`` returns (``∂v/∂z``, ``∂α/∂z``, ``∂α/∂ż``; rows linear then
angular), with the frame velocity ``(v, ω) = J ż`` and the spatial linear acceleration
``α_lin = J_v z̈ + ½ (∂α_lin/∂ż) ż`` (the bias acceleration is quadratic in ż):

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

_IN = {dims: types.Array(types.float64, dims, "A", readonly=True) for dims in (1, 2, 4)}
_COLUMNS = types.Array(types.int64, 1, "A", readonly=True)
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
