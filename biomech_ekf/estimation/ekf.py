"""The extended Kalman filter over ``x = [z, ż, z̈]`` with marker, gyroscope and accelerometer updates.

Prediction: :class:`~biomech_ekf.estimation.plant.ConstantAccelerationPlant` (white jerk).

Marker update (markers depend on z only, ``H = [H_z, 0, 0]``), with diagonal ``R`` and
``C = P[:, :n]``, by the Woodbury / push-through identity every matrix stays n×n::

    Λ = H_zᵀ R⁻¹ H_z,   b = H_zᵀ R⁻¹ y,   M = I + Λ P_zz
    x⁺ = x + C M⁻¹ b,   P⁺ = P − C M⁻¹ Λ Cᵀ

IMU update (gyros depend on z, ż; accelerometers on z, ż, z̈): the standard form with
``S = H P Hᵀ + R`` of size 3 or 6 per IMU in the update.

Every update gates each marker (or IMU sample) on its normalised innovation squared
``ν = yᵀ S_i⁻¹ y`` against a χ² threshold, and counts what it rejects. A marker gated for
``relock_frames`` frames in a row is accepted again, so that a segment whose estimate drifted
during a gap re-locks instead of being shut out for good.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import solve_triangular

from biomech_ekf.estimation.plant import ConstantAccelerationPlant
from biomech_ekf.model.body_model import (
    GROUP_JOINT,
    GROUP_ROOT_ROTATION,
    GROUP_ROOT_TRANSLATION,
    BodyModel,
)
from biomech_ekf.observation.measurement_model import MeasurementModel


@dataclass
class FilterConfig:
    """Every tunable of the filter; units in the names. Documented in config/fusion.yaml."""

    marker_std_m: float = 0.002
    gyro_std_rad_s: float = 0.01
    accel_std_m_s2: float = 0.15
    marker_std_overrides_m: dict[str, float] = field(default_factory=dict)
    gyro_std_overrides_rad_s: dict[str, float] = field(default_factory=dict)
    accel_std_overrides_m_s2: dict[str, float] = field(default_factory=dict)
    use_message_covariance: bool = True
    jerk_psd_root_translation: float = 3.0e1  # (m/s³)²/Hz
    jerk_psd_root_rotation: float = 3.0e2  # (rad/s³)²/Hz
    jerk_psd_joint: float = 1.0e3  # (rad/s³)²/Hz, or (m/s³)²/Hz for prismatic joints
    adaptive_process_noise_max: float = 1.0e3  # largest adaptive factor on the jerk densities (1 = off)
    gate_chi2_marker: float = 16.27  # χ²(3) at 99.9 %
    gate_chi2_imu: float = 22.46  # χ²(6) at 99.9 %: one IMU sample with accelerometer
    gate_chi2_gyro: float = 16.27  # χ²(3) at 99.9 %: one gyro-only IMU sample (gyro variant)
    relock_frames: int = 20  # a marker (IMU) gated this many frames (samples) in a row is accepted again
    gate_open_above_m: float = 0.05  # markers predicted with a larger std are not gated
    marker_iterations: int = 6  # iterated EKF: relinearise while the correction is large
    marker_iteration_tolerance: float = 0.02  # rad or m: below this the linearisation error is < 0.1 mm at 0.5 m
    initial_velocity_std: float = 1.0  # rad/s or m/s
    initial_acceleration_std: float = 10.0  # rad/s² or m/s²
    initial_position_std: float = 0.05  # rad or m, around the IK solution

    def jerk_psd(self, model: BodyModel) -> np.ndarray:
        """q_c per coordinate from its group."""
        by_group = {
            GROUP_ROOT_TRANSLATION: self.jerk_psd_root_translation,
            GROUP_ROOT_ROTATION: self.jerk_psd_root_rotation,
            GROUP_JOINT: self.jerk_psd_joint,
        }
        return np.array([by_group[g] for g in model.coordinate_groups])


@dataclass(frozen=True)
class FilterSnapshot:
    """State, covariance, filter time and gating streaks at one instant."""

    x: np.ndarray
    P: np.ndarray
    time_s: float | None
    gated_streak: np.ndarray
    imu_gated_streak: np.ndarray
    process_noise_scale: float


@dataclass
class UpdateReport:
    """What one update did: used and gated measurement counts, and the NIS of each."""

    used: int = 0
    gated: list[int] = field(default_factory=list)  # indices (markers or IMUs) that were gated
    nis: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rejected_numerics: bool = False
    relaxed: bool = False  # most markers failed the gate, so none was gated (see update_markers)


class MotionEKF:
    """State, covariance and the predict / update steps. Knows nothing of ROS or time sources."""

    def __init__(
        self, model: BodyModel, config: FilterConfig, measurement_model: MeasurementModel | None = None
    ) -> None:
        self.model = model
        self.config = config
        self.n = model.n
        self.measurement_model = measurement_model or MeasurementModel(model)
        self._base_jerk_psd = config.jerk_psd(model)
        self.plant = ConstantAccelerationPlant(self._base_jerk_psd)
        self.process_noise_scale = 1.0  # adaptive factor on the jerk densities (see _adapt_process_noise)
        self.x = np.zeros(3 * self.n)
        self.P = np.eye(3 * self.n)
        self.time_s: float | None = None
        self._gated_streak = np.zeros(len(model.markers), dtype=int)
        self._imu_gated_streak = np.zeros(len(model.imus), dtype=int)
        self._lower, self._upper = model.lower_limits, model.upper_limits

    @property
    def initialised(self) -> bool:
        return self.time_s is not None

    def initialise(self, time_s: float, z: np.ndarray) -> None:
        """Start at pose z with zero velocity and acceleration and a wide covariance."""
        n, cfg = self.n, self.config
        self.x = np.concatenate([z, np.zeros(2 * n)])
        std = np.concatenate(
            [
                np.full(n, cfg.initial_position_std),
                np.full(n, cfg.initial_velocity_std),
                np.full(n, cfg.initial_acceleration_std),
            ]
        )
        self.P = np.diag(std * std)
        self.time_s = float(time_s)
        self.process_noise_scale = 1.0
        self.plant.jerk_psd = self._base_jerk_psd
        self._gated_streak[:] = 0
        self._imu_gated_streak[:] = 0

    def reset(self) -> None:
        """Forget the state: the next initialisation starts afresh."""
        self.time_s = None

    def snapshot(self) -> FilterSnapshot:
        """Everything a later :meth:`restore` needs to continue from here."""
        return FilterSnapshot(
            self.x.copy(),
            self.P.copy(),
            self.time_s,
            self._gated_streak.copy(),
            self._imu_gated_streak.copy(),
            self.process_noise_scale,
        )

    def restore(self, snapshot: FilterSnapshot) -> None:
        """Continue from a snapshot (smooth_lagged_data re-filters from one)."""
        self.x, self.P, self.time_s = snapshot.x.copy(), snapshot.P.copy(), snapshot.time_s
        self._gated_streak[:] = snapshot.gated_streak
        self._imu_gated_streak[:] = snapshot.imu_gated_streak
        self.process_noise_scale = snapshot.process_noise_scale
        self.plant.jerk_psd = self._base_jerk_psd * snapshot.process_noise_scale

    # ------------------------------------------------------------------ predict
    def predict(self, time_s: float) -> None:
        """Propagate state and covariance to ``time_s`` (must not be before the filter time)."""
        if self.time_s is None:
            raise RuntimeError("predict before initialise")
        dt = float(time_s) - self.time_s
        if dt < 0.0:
            raise ValueError(f"measurement at {time_s:.6f} s is {-dt:.6f} s older than the filter time")
        if dt > 0.0:
            self.x = self._within_limits(self.plant.predict_state(self.x, dt))
            self.P = self.plant.predict_covariance(self.P, dt)
            self.time_s = float(time_s)

    def _within_limits(self, x: np.ndarray) -> np.ndarray:
        """Project z onto the URDF joint limits; a coordinate held at a limit stops there.

        Without this, a coordinate no sensor observes (markers-only, during a gap) would be
        extrapolated with constant acceleration without bound.
        """
        n = self.n
        z = x[:n]
        beyond = (z < self._lower) | (z > self._upper)
        if beyond.any():
            x = x.copy()
            x[:n] = np.clip(z, self._lower, self._upper)
            x[n:][np.tile(beyond, 2)] = 0.0
        return x

    @property
    def z(self) -> np.ndarray:
        return self.x[: self.n]

    @property
    def zd(self) -> np.ndarray:
        return self.x[self.n : 2 * self.n]

    @property
    def zdd(self) -> np.ndarray:
        return self.x[2 * self.n :]

    # ------------------------------------------------------------------ markers
    def update_markers(self, marker_indices: np.ndarray, positions_m: np.ndarray, std_m: np.ndarray) -> UpdateReport:
        """Update with visible markers (indices into ``model.markers``; all must be placed).

        ``positions_m`` (k, 3) measured in the world frame, ``std_m`` (k,) their noise.
        """
        report = UpdateReport()
        if marker_indices.size == 0:
            return report
        n = self.n
        mm = self.measurement_model
        mm.update(self.z, self.zd, self.zdd)
        rows = mm.placed_row[marker_indices]
        predicted = mm.marker_positions()[rows]
        H = mm.marker_jacobian()[rows]  # (k, 3, n)
        innovation = positions_m - predicted
        variance = std_m * std_m
        P_zz = self.P[:n, :n]
        HP = (H.reshape(-1, n) @ P_zz).reshape(-1, 3, n)
        S = HP @ H.transpose(0, 2, 1)  # per-marker 3×3 innovation covariances
        S[:, [0, 1, 2], [0, 1, 2]] += variance[:, None]
        nis = np.einsum("ki,ki->k", innovation, np.linalg.solve(S, innovation[..., None])[..., 0])
        report.nis = nis
        self._adapt_process_noise(float(np.median(nis)) / 3.0)
        # A marker the filter cannot place to within gate_open_above_m (after a gap, say) cannot be
        # gated on a linearisation: its innovation is mostly the curvature the linear model lacks.
        unlocated = np.trace(S, axis1=1, axis2=2) - 3.0 * variance > self.config.gate_open_above_m**2
        passed = (nis <= self.config.gate_chi2_marker) | unlocated
        if passed.size >= 3 and passed.sum() <= 0.5 * passed.size:
            # Most markers disagree with the prediction: the motion outran the plant (a fast
            # movement, too little process noise), not a crowd of ghost markers. Gate none.
            passed[:] = True
            report.relaxed = True
        streak = self._gated_streak
        relock = ~passed & (streak[marker_indices] >= self.config.relock_frames)
        accepted = passed | relock
        streak[marker_indices] = np.where(accepted, 0, streak[marker_indices] + 1)
        report.gated = marker_indices[~accepted].tolist()
        if not accepted.any():
            return report
        used_indices = marker_indices[accepted]
        used_rows = rows[accepted]
        measured = positions_m[accepted]
        weight = np.repeat(1.0 / variance[accepted], 3)  # per row of the stacked H
        H = H[accepted].reshape(-1, n)
        C = self.P[:, :n]
        prior_z = self.z.copy()
        offset = np.zeros(n)  # z_i − z⁻ of the current linearisation point
        for iteration in range(self.config.marker_iterations):
            if iteration:
                mm.update(prior_z + offset, self.zd, self.zdd)
                predicted_i = mm.marker_positions()[used_rows]
                H = mm.marker_jacobian()[used_rows].reshape(-1, n)
                residual = (measured - predicted_i).ravel() + H @ offset
            else:
                residual = innovation[accepted].ravel()
            Hw = H * weight[:, None]
            information = Hw.T @ H  # Λ = H_zᵀ R⁻¹ H_z
            b = Hw.T @ residual
            M = np.eye(n) + information @ P_zz
            solved = np.linalg.solve(M, np.column_stack([information, b]))
            dx = C @ solved[:, n]
            step = np.abs(dx[:n] - offset).max()
            offset = dx[:n]
            if step < self.config.marker_iteration_tolerance:
                break
        self._apply(dx, C @ solved[:, :n] @ C.T, report)
        report.used = int(used_indices.size)
        return report

    def _adapt_process_noise(self, median_nis_per_dof: float) -> None:
        """Scale the jerk densities up while the measurements keep disagreeing with the prediction.

        Called with the median normalised innovation ν/d of every marker (d = 3) and IMU (d = 3 or
        6) update. With the right noise it is ≈ 0.8 (the median of χ²(d)/d). Above 2 the motion is faster
        than the plant allows (a hand-held object, a jump): q_c grows by 20 % a frame, up to
        ``adaptive_process_noise_max`` × the configured values; below 1 it decays by 5 % a frame
        back to them. 1 turns the adaptation off.
        """
        limit = self.config.adaptive_process_noise_max
        if limit <= 1.0:
            return
        scale = self.process_noise_scale
        if median_nis_per_dof > 2.0:
            scale = min(scale * 1.2, limit)
        elif median_nis_per_dof < 1.0:
            scale = max(scale / 1.05, 1.0)
        if scale != self.process_noise_scale:
            self.process_noise_scale = scale
            self.plant.jerk_psd = self._base_jerk_psd * scale

    # ------------------------------------------------------------------ IMUs
    def update_imus(
        self,
        imu_indices: np.ndarray,
        gyro_rad_s: np.ndarray,
        accel_m_s2: np.ndarray | None,
        noise_covariance: np.ndarray,
    ) -> UpdateReport:
        """Update with IMU samples sharing one stamp.

        ``gyro_rad_s`` (s, 3) bias-corrected; ``accel_m_s2`` (s, 3) or None (gyro variant);
        ``noise_covariance`` (s, d, d) with d = 3 (gyro) or 6 (gyro then accelerometer).
        """
        report = UpdateReport()
        count = imu_indices.size
        if count == 0:
            return report
        n = self.n
        with_accel = accel_m_s2 is not None
        d = 6 if with_accel else 3
        mm = self.measurement_model
        mm.update(self.z, self.zd, self.zdd, imu_derivatives=True)
        h, H_z, H_zd, H_zdd = mm.imu_jacobians(imu_indices, with_accel)
        measured = np.hstack([gyro_rad_s, accel_m_s2]) if with_accel else gyro_rad_s
        innovation = (measured - h).reshape(-1)
        width = 3 * n if with_accel else 2 * n  # gyros do not touch z̈
        H = np.empty((count * d, width))
        H[:, :n] = H_z.reshape(-1, n)
        H[:, n : 2 * n] = H_zd.reshape(-1, n)
        if with_accel:
            H[:, 2 * n :] = H_zdd.reshape(-1, n)
        HP = H @ self.P[:width, :]  # (m, 3n)
        S = HP[:, :width] @ H.T
        blocks = np.arange(count)[:, None] * d + np.arange(d)
        S[blocks[:, :, None], blocks[:, None, :]] += noise_covariance
        S_blocks = S.reshape(count, d, count, d)[np.arange(count), :, np.arange(count), :]
        y_blocks = innovation.reshape(count, d)
        nis = np.einsum("ki,ki->k", y_blocks, np.linalg.solve(S_blocks, y_blocks[..., None])[..., 0])
        report.nis = nis
        self._adapt_process_noise(float(np.median(nis)) / d)
        threshold = self.config.gate_chi2_imu if with_accel else self.config.gate_chi2_gyro
        passed = nis <= threshold
        streak = self._imu_gated_streak
        accepted = passed | (streak[imu_indices] >= self.config.relock_frames)
        streak[imu_indices] = np.where(accepted, 0, streak[imu_indices] + 1)
        report.gated = imu_indices[~accepted].tolist()
        if not accepted.any():
            return report
        if not accepted.all():
            keep = blocks[accepted].ravel()
            HP, S, innovation = HP[keep], S[np.ix_(keep, keep)], innovation[keep]
        # K = P Hᵀ S⁻¹ with S = L Lᵀ:  W = L⁻¹ H P,  ΔP = Wᵀ W,  Δx = Wᵀ L⁻¹ y
        try:
            L = np.linalg.cholesky(S)
        except np.linalg.LinAlgError:
            report.rejected_numerics = True
            return report
        W = solve_triangular(L, np.column_stack([HP, innovation]), lower=True, check_finite=False)
        self._apply(W[:, :-1].T @ W[:, -1], W[:, :-1].T @ W[:, :-1], report)
        report.used = int(accepted.sum())
        return report

    # ------------------------------------------------------------------ numerics
    def _apply(self, dx: np.ndarray, dP: np.ndarray, report: UpdateReport) -> None:
        """x += dx, P -= dP, symmetrised; a step that would give NaN or a non-positive variance is refused."""
        x = self._within_limits(self.x + dx)
        P = self.P - dP
        P = 0.5 * (P + P.T)
        # A NaN or inf anywhere makes the sum non-finite: one reduction instead of an elementwise check.
        if not (math.isfinite(float(x.sum() + P.sum())) and P.diagonal().min() > 0.0):
            report.rejected_numerics = True
            return
        self.x, self.P = x, P
