"""Marker predictions and their Jacobian from one kinematics pass, compiled (numba).

Marker m on the joint frame j(m), at ``p_m`` in that frame, with the frame's placement
``(A_j, r_j)`` and the WORLD-frame Jacobian of all joints (Pinocchio's ``data.J``: column c is
joint c's motion ``(v_c, ω_c)`` at the world origin):

    h_m = r_j + A_j p_m,        ∂h_m/∂z_c = v_c + ω_c × h_m = v_c − h_m × ω_c

on the columns c that move the marker's segment (its support), 0 elsewhere
(:mod:`biomech_ekf.observation.measurement_model`). Compiled: 47 markers × 34 coordinates in
~2 µs, against ~15 µs each for the numpy products they replace (docs/benchmarks.md, section 5).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import types

#: given signatures: compiled (or loaded from numba's cache) at import; inputs of any layout
_IN2, _IN3 = (types.Array(types.float64, dims, "A", readonly=True) for dims in (2, 3))
_SLOTS = types.Array(types.int64, 1, "A", readonly=True)


@numba.njit(types.float64[:, ::1](_IN3, _SLOTS, _IN2), cache=True, nogil=True)
def marker_positions(
    placements: np.ndarray, slot: np.ndarray, point_in_joint: np.ndarray
) -> np.ndarray:  # pragma: no cover - compiled (tested through MeasurementModel)
    """``h_m = r_j + A_j p_m`` (k, 3) from the joints' homogeneous placements (J, 4, 4), each
    marker's joint ``slot`` (k,) among them and ``p_m`` (k, 3)."""
    count = slot.size
    positions = np.empty((count, 3))
    for k in range(count):
        T = placements[slot[k]]
        p0, p1, p2 = point_in_joint[k, 0], point_in_joint[k, 1], point_in_joint[k, 2]
        for a in range(3):
            positions[k, a] = T[a, 3] + (T[a, 0] * p0 + T[a, 1] * p1 + T[a, 2] * p2)
    return positions


@numba.njit(types.float64[:, :, ::1](_IN2, _IN2, _IN2), cache=True, nogil=True)
def marker_jacobian(
    positions: np.ndarray, world_jacobian: np.ndarray, support: np.ndarray
) -> np.ndarray:  # pragma: no cover - compiled (tested through MeasurementModel)
    """``∂h_m/∂z`` (k, 3, n): ``v_c − h_m × ω_c`` where ``support[m, c]`` is 1, else 0."""
    count, n = positions.shape[0], world_jacobian.shape[1]
    jacobian = np.zeros((count, 3, n))
    for k in range(count):
        h0, h1, h2 = positions[k, 0], positions[k, 1], positions[k, 2]
        for c in range(n):
            if support[k, c] != 0.0:
                w0, w1, w2 = world_jacobian[3, c], world_jacobian[4, c], world_jacobian[5, c]
                jacobian[k, 0, c] = world_jacobian[0, c] - (h1 * w2 - h2 * w1)
                jacobian[k, 1, c] = world_jacobian[1, c] - (h2 * w0 - h0 * w2)
                jacobian[k, 2, c] = world_jacobian[2, c] - (h0 * w1 - h1 * w0)
    return jacobian
