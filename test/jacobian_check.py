"""Central-difference check of every measurement Jacobian block at one state (chart tests)."""

from __future__ import annotations

import numpy as np

from biomech_ekf.observation.measurement_model import MeasurementModel

EPS = 1e-6


def _stacked(mm: MeasurementModel, z: np.ndarray, zd: np.ndarray, zdd: np.ndarray) -> np.ndarray:
    """Every placed marker's position and every IMU's (gyro, accelerometer), stacked."""
    mm.update(z, zd, zdd, imu_derivatives=True)
    h, *_ = mm.imu_jacobians(np.arange(len(mm.model.imus)), with_accel=True)
    return np.concatenate([mm.marker_positions().ravel(), h.ravel()])


def assert_jacobians_match_central_differences(mm: MeasurementModel, state: list[np.ndarray]) -> None:
    """∂h/∂z, ∂h/∂ż, ∂h/∂z̈ of markers and IMUs against central differences, to 1e-6 relative."""
    n = mm.n
    mm.update(*state, imu_derivatives=True)
    _, H_z, H_zd, H_zdd = mm.imu_jacobians(np.arange(len(mm.model.imus)), with_accel=True)
    H_marker = mm.marker_jacobian().reshape(-1, n)
    k = H_marker.shape[0]
    analytic = [
        np.vstack([H_marker, H_z.reshape(-1, n)]),
        np.vstack([np.zeros((k, n)), H_zd.reshape(-1, n)]),
        np.vstack([np.zeros((k, n)), H_zdd.reshape(-1, n)]),
    ]
    for which in range(3):
        columns = []
        for j in range(n):
            plus = [s.copy() for s in state]
            minus = [s.copy() for s in state]
            plus[which][j] += EPS
            minus[which][j] -= EPS
            columns.append((_stacked(mm, *plus) - _stacked(mm, *minus)) / (2 * EPS))
        numeric = np.array(columns).T
        error = np.abs(numeric - analytic[which]).max() / max(1.0, float(np.abs(numeric).max()))
        assert error < 1e-6, f"block {which}: max relative error {error:.2e}"
