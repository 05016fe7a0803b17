"""Gyro biases followed after the static calibration (``gyro_bias.window_s``).

A MEMS gyro's bias moves after it was calibrated (warm-up, temperature: 0.01 rad/s within minutes is
common). The filter has no bias state: a bias error b shifts the segment's fused angular velocity
by b, and the markers pull its orientation back every frame, so the orientation stays a constant
lag off while ż keeps the bias. The gyro's own innovation then stays near zero (a first form that
integrated it, ``b += dt/τ · Cᵀ ν``, left a 0.02 rad/s step 90 % uncorrected after 6 s at any τ),
and the error shows in the angles: stress 1× s1, full variant, a 0.02 rad/s step at 6 s: 0.31°
against 0.08° without it (docs/benchmarks.md, section 6j).

What sees the bias is the *turn*. Over a window [t₀, t₁] the filter's posterior orientation of the
IMU, R(t), follows the markers (its lag offset is the same at both ends while the bias is), and the
bias-corrected gyro integrated over the same window, ``G = Π exp([ω̄_k]× dt_k)`` (ω̄ the trapezoid
mean of two samples), carries the bias error. Moving each step's ``exp([b]× dt)`` to the end of the
product gives ``G ≈ P exp([M b]×)``, ``P = R(t₀)ᵀ R(t₁)``, with the transport
``M = Σ_k R(t_k → t₁)ᵀ dt_k`` (kept as ``M ← Δᵀ M + I dt`` for each step Δ). So

    δ = log(Pᵀ G) ≈ M b,        b̂ = (MᵀM + λ I)⁻¹ Mᵀ δ,   λ = (RIDGE · T)²,

(an IMU that turns round an axis all window long scarcely observes the bias across it; the ridge
keeps that direction where it was), and each window moves the IMU's bias by ``gain · Cᵀ b̂`` (C its
realignment, :mod:`imu_check`), the total change from the calibrated bias held within
``max_change_rad_s`` (a clamp, counted). Samples the filter gated are held at the previous rate.

A window starts at an IMU update and ends at the first IMU update ``window_s`` later: both ends are
the posterior at an update's stamp, each IMU's turn extrapolated to that stamp from its last sample.
An IMU with a gap of more than MAX_SAMPLE_GAP_S in the window, or first heard within it, is skipped
for it (counted). A reset or
re-initialisation of the filter starts a new window.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from biomech_ekf.errors import ConfigError
from biomech_ekf.geometry import rotation_exp, rotation_log
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.observation.measurement_model import MeasurementModel

#: The ridge on the bias estimate, as a fraction of the window (rad² s²: λ = (RIDGE · T)²).
RIDGE = 0.25
#: The largest gap between two samples of one IMU that is integrated (longer: the window is skipped).
MAX_SAMPLE_GAP_S = 0.1


@dataclass(frozen=True)
class GyroBiasConfig:
    """Tunables of the bias tracking (s, rad/s)."""

    window_s: float = 5.0  # stamp time over which the turns are compared; 0 = off (the calibrated biases kept)
    gain: float = 0.3  # fraction of each window's estimate applied
    max_change_rad_s: float = 0.1  # largest change of a bias from its calibrated value (beyond: clamped, counted)

    def __post_init__(self) -> None:
        if not (self.window_s >= 0.0 and 0.0 < self.gain <= 1.0 and self.max_change_rad_s > 0.0):
            raise ConfigError(
                f"gyro_bias: window_s {self.window_s} must be >= 0 s (0 = off), gain {self.gain} in (0, 1] "
                f"and max_change_rad_s {self.max_change_rad_s} > 0 rad/s."
            )


@dataclass
class BiasWindowReport:
    """What one window did: the IMUs it moved and the change applied to each (rad/s, raw frame)."""

    imus: np.ndarray
    change_rad_s: np.ndarray  # (k, 3)
    skipped: int  # IMUs not heard from over the window
    clamped: int  # IMUs whose bias reached max_change_rad_s


class GyroBiasTracker:
    """Compares each IMU's integrated gyro with the filter's turn of it over windows (module docstring)."""

    def __init__(self, model: BodyModel, pin_model, config: GyroBiasConfig) -> None:
        self.config = config
        self.model = model
        # Own kinematics data on the filter's model copy (its chart placements move with it).
        self._kinematics = MeasurementModel(model, pin_model=pin_model)
        n = len(model.imus)
        self._turn = np.tile(np.eye(3), (n, 1, 1))
        self._transport = np.zeros((n, 3, 3))
        self._covered_s = np.zeros(n)
        self._last_s = np.full(n, np.nan)
        self._last_rate = np.zeros((n, 3))
        self._start_s = np.nan
        self._start_orientation = np.zeros((n, 3, 3))

    def restart(self) -> None:
        """The filter was reset or re-initialised: the next IMU update starts a window."""
        self._start_s = np.nan
        self._last_s[:] = np.nan

    def add(self, stamps_s: np.ndarray, imus: np.ndarray, gyro_rad_s: np.ndarray, gated: np.ndarray) -> None:
        """Bias-corrected gyro samples the filter took (calibrated frames), each at its stamp;
        ``gated``: a mask of those the filter rejected (held at the previous rate)."""
        rate = np.where(gated[:, None], self._last_rate[imus], gyro_rad_s)
        self._integrate(imus, stamps_s, rate)

    def _integrate(self, imus: np.ndarray, stamps_s: np.ndarray, rate: np.ndarray) -> None:
        elapsed = stamps_s - self._last_s[imus]
        heard = np.isfinite(elapsed) & (elapsed > 0.0) & (elapsed <= MAX_SAMPLE_GAP_S)
        dt = np.where(heard, elapsed, 0.0)
        step = rotation_exp(0.5 * (rate + self._last_rate[imus]) * dt[:, None])
        self._turn[imus] = self._turn[imus] @ step
        self._transport[imus] = np.transpose(step, (0, 2, 1)) @ self._transport[imus] + np.eye(3) * dt[:, None, None]
        self._covered_s[imus] += dt
        later = ~(elapsed <= 0.0)  # a repeated or earlier stamp leaves the IMU where it was
        self._last_s[imus[later]] = stamps_s[later]
        self._last_rate[imus[later]] = rate[later]

    def window_due(self, stamp_s: float) -> bool:
        """True when an update at ``stamp_s`` ends a window (or starts the first)."""
        return bool(np.isnan(self._start_s) or stamp_s - self._start_s >= self.config.window_s)

    def close_window(self, stamp_s: float, z: np.ndarray) -> BiasWindowReport | None:
        """At an IMU update at ``stamp_s`` with the filter's posterior ``z``: the bias estimate of
        the window it ends (None for the first), and a new window started."""
        self._kinematics.update_positions(z)
        orientation = self._kinematics.imu_orientations()
        report = None
        if np.isfinite(self._start_s):
            known = np.flatnonzero(np.isfinite(self._last_s))  # each IMU heard from, to the stamp
            self._integrate(known, np.full(known.size, stamp_s), self._last_rate[known])
            window_s = stamp_s - self._start_s
            heard = self._covered_s >= window_s - 1e-9  # every instant integrated: no gap, no late start
            imus = np.flatnonzero(heard)
            turn = np.transpose(self._start_orientation[imus], (0, 2, 1)) @ orientation[imus]  # P
            delta = rotation_log(np.transpose(turn, (0, 2, 1)) @ self._turn[imus])  # log(Pᵀ G)
            M = self._transport[imus]
            normal = np.transpose(M, (0, 2, 1)) @ M + (RIDGE * window_s) ** 2 * np.eye(3)
            estimate = np.linalg.solve(normal, np.einsum("kji,kj->ki", M, delta)[..., None])[..., 0]
            report = BiasWindowReport(imus, self.config.gain * estimate, int((~heard).sum()), 0)
        self._start_s = stamp_s
        self._start_orientation = orientation
        self._turn[:] = np.eye(3)
        self._transport[:] = 0.0
        self._covered_s[:] = 0.0
        return report
