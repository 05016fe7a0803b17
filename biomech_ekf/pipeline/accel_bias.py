"""Accelerometer biases followed against the markers (``accel_bias.window_s``).

A MEMS accelerometer keeps a bias after its factory calibration (0.05–0.2 m/s² is common, and it
moves with temperature), and a static calibration cannot see it: at rest a bias across gravity
reads as a mount tilted by b/g, one along it as a gravity |g| off. The filter has no bias state.
While the markers hold the position a bias costs little; in a marker gap it is integrated twice
(½ b t²: 0.07 m/s² is 3.5 m after 10 s), and the smoothed pass, which knows the position at both
ends of the gap, reads the drift back as a tilt of about b/g over the whole gap (BROAD 15: +0.2–0.3°
about the box's x axis through its 10 s gaps, ``docs/benchmarks.md`` section 6n).

What sees the bias is the *velocity change*. Over a window [t₀, t₁] in which marker frames keep
coming, the filter's posterior velocity of the IMU's point follows the markers (an offset from
the bias is the same at both ends while the bias is), and the specific force integrated over the
same window in the world frame carries the bias:

    v(t₁) − v(t₀) = Σ_k R_k (a_k − b) Δt_k + g T,   so   e = v(t₁) − v(t₀) − Σ_k R_k a_k Δt_k − g T ≈ −M b,

with ``M = Σ_k R_k Δt_k`` and R_k the IMU's orientation at sample k: the posterior's at t₀ carried
on by the gyro (trapezoid rule, as the filter uses it), the mismatch with the posterior's at t₁,
``E = log(R_Kᵀ R(t₁))``, spread linearly over the window (``R_k exp(s_k [E]×)``, s_k the elapsed
share, to first order: ``Σ R_k a_k Δt − Σ s_k R_k [a_k]× Δt · E``). The estimate

    b̂ = −(MᵀM + λ I)⁻¹ Mᵀ e,   λ = (RIDGE · T)²,

moves the IMU's bias by ``gain`` · b̂ (in the frame its samples are read in: ``Cᵀ b̂`` for its
realignment C, :mod:`imu_check`), its size held within ``max_change_m_s2`` (a clamp, counted;
no bias is configured: each starts at 0). ``M`` is T times a rotation when the IMU turns little,
so every direction of b is seen; a window that turns the IMU about sees its average.

A lever arm off by δr adds the change of the point's velocity ``Δ(R [ω]× δr)`` to e: zero on
average over windows, not a bias. A tilt error of the posterior δ adds ``δ × g T``: a tilt the
markers do not fix, which moves with the bias the filter is given, so repeated windows move both
to where they agree (the gain keeps each step small).

A window counts for an IMU that had a sample in it and no gap between its samples beyond
:data:`MAX_SAMPLE_GAP_S`, none clipped or saturated, not realigned in it (:meth:`restart_imu`);
it counts for none when a marker frame was missing for more than ``max_marker_gap_s`` in it (in a
marker gap the posterior velocity is the integrated accelerometer itself). Skipped windows are
counted. The sums grow at every IMU update (one compiled loop over its samples, :func:`_accumulate`);
the window's end only solves a 3 × 3 system per IMU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numba import types

from biomech_ekf.errors import ConfigError
from biomech_ekf.geometry import rotation_exp, rotation_log
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.observation.measurement_model import MeasurementModel
from biomech_ekf.pipeline.gyro_bias import window_due

#: The ridge on the estimate, as a fraction of the window (s²: λ = (RIDGE · T)²).
RIDGE = 0.1
#: The largest gap between two samples of one IMU that is integrated (longer: its window is skipped).
MAX_SAMPLE_GAP_S = 0.1


@dataclass(frozen=True)
class AccelBiasConfig:
    """Tunables of the accelerometer bias tracking (s, m/s²)."""

    window_s: float = 1.0  # stamp time over which velocity changes are compared; 0 = off (configured biases kept)
    gain: float = 0.1  # fraction of each window's estimate applied
    max_change_m_s2: float = 1.0  # largest bias followed, 0.1 g (beyond: held there, counted)
    max_marker_gap_s: float = 0.1  # a window with a longer time without a marker frame is not used

    def __post_init__(self) -> None:
        valid = (
            self.window_s >= 0.0
            and 0.0 < self.gain <= 1.0
            and self.max_change_m_s2 > 0.0
            and self.max_marker_gap_s > 0.0
        )
        if not valid:
            raise ConfigError(
                f"accel_bias: window_s {self.window_s} must be >= 0 s (0 = off), gain {self.gain} in (0, 1], "
                f"max_change_m_s2 {self.max_change_m_s2} > 0 m/s² and max_marker_gap_s {self.max_marker_gap_s} > 0 s."
            )


@dataclass(frozen=True)
class AccelBiasWindow:
    """A closed window's estimates (:meth:`AccelBiasTracker.close_window`)."""

    imus: np.ndarray  # the IMUs the window counted for
    change_m_s2: np.ndarray  # (k, 3) b̂ of each, in the frame of the samples the filter used
    skipped: int  # IMUs heard from in the window that it did not count for (a marker gap aside)
    marker_gap: bool  # the window had a marker gap: it counted for no IMU


class AccelBiasTracker:
    """Integrates each IMU's specific force over windows and compares it with the filter's
    velocity change of the IMU's point (module docstring)."""

    def __init__(self, model: BodyModel, pin_model, config: AccelBiasConfig) -> None:
        self.config = config
        # Own kinematics data on the filter's model copy (its chart placements move with it).
        self._kinematics = MeasurementModel(model, pin_model=pin_model)
        self._gravity = np.asarray(pin_model.gravity.linear, dtype=float).copy()
        n = len(model.imus)
        self._start_s = np.nan  # the window's start (NaN: none yet)
        self._first_s = np.nan  # the first IMU update since the (re-)initialisation
        self._start_velocity = np.zeros((n, 3))  # v(t₀) of each IMU's point (world)
        self._orientation = np.tile(np.eye(3), (n, 1, 1))  # R: the posterior's at t₀ carried on by the gyro
        self._last_s = np.full(n, np.nan)  # each IMU's last sample in the window (NaN: none yet)
        self._last_gyro = np.zeros((n, 3))
        self._last_accel = np.zeros((n, 3))
        self._force = np.zeros((n, 3))  # Σ R a Δt
        self._transport = np.zeros((n, 3, 3))  # M = Σ R Δt
        self._spread = np.zeros((n, 3, 3))  # Σ (t − t₀) R [a]× Δt
        self._tainted = np.zeros(n, dtype=bool)
        self._last_marker_s = np.nan
        self._marker_gap = False

    _STATE = (
        "_start_s",
        "_first_s",
        "_start_velocity",
        "_orientation",
        "_last_s",
        "_last_gyro",
        "_last_accel",
        "_force",
        "_transport",
        "_spread",
        "_tainted",
        "_last_marker_s",
        "_marker_gap",
    )

    def state(self) -> tuple:
        """A copy of what the tracker holds (smooth_lagged_data goes back to it: :meth:`restore`)."""
        values = (getattr(self, name) for name in self._STATE)
        return tuple(np.copy(value) if isinstance(value, np.ndarray) else value for value in values)

    def restore(self, state: tuple) -> None:
        """Go back to a :meth:`state`."""
        for name, value in zip(self._STATE, state, strict=True):
            setattr(self, name, np.copy(value) if isinstance(value, np.ndarray) else value)

    def restart(self) -> None:
        """The filter was reset or re-initialised: the next IMU update starts a window, gyro_bias.SETTLE_S later."""
        self._start_s = np.nan
        self._first_s = np.nan
        self._last_marker_s = np.nan

    def restart_imu(self, imu: int) -> None:
        """An IMU's samples are rotated (a realignment) or re-stamped (a new clock offset) from now on: its
        window so far is not used."""
        self._tainted[imu] = True

    def taint(self, imus: np.ndarray | list[int]) -> None:
        """These IMUs had a sample clipped or saturated: their window is not used."""
        self._tainted[imus] = True

    def marker_frame(self, stamp_s: float) -> None:
        """A marker frame the filter was updated with (at least one marker used)."""
        if np.isfinite(self._start_s):
            since = self._start_s if np.isnan(self._last_marker_s) else max(self._last_marker_s, self._start_s)
            self._marker_gap |= stamp_s - since > self.config.max_marker_gap_s
        self._last_marker_s = stamp_s

    def add(self, stamps_s: np.ndarray, imus: np.ndarray, gyro_rad_s: np.ndarray, accel_m_s2: np.ndarray) -> None:
        """Samples the filter took (calibrated frames; gyro bias-corrected), each at its stamp: carry
        each IMU's orientation to it and add its interval to the sums (trapezoid rule, :func:`_accumulate`)."""
        if np.isnan(self._start_s):
            return
        _accumulate(
            self._orientation,
            self._force,
            self._transport,
            self._spread,
            self._last_s,
            self._last_gyro,
            self._last_accel,
            self._tainted,
            self._start_s,
            np.asarray(stamps_s, dtype=float),
            np.asarray(imus, dtype=np.int64),
            np.asarray(gyro_rad_s, dtype=float),
            np.asarray(accel_m_s2, dtype=float),
            MAX_SAMPLE_GAP_S,
        )

    def window_due(self, stamp_s: float) -> bool:
        """True when an update at ``stamp_s`` ends a window (gyro_bias.py's :func:`window_due`)."""
        if np.isnan(self._first_s):
            self._first_s = stamp_s
        return window_due(stamp_s, self._start_s, self._first_s, self.config.window_s)

    def close_window(self, stamp_s: float, z: np.ndarray, zd: np.ndarray) -> AccelBiasWindow | None:
        """At an IMU update at ``stamp_s`` with the filter's posterior (z, ż): the estimates of the
        window it ends (None for the first), and a new window started."""
        self._kinematics.update(z, zd, np.zeros_like(zd))
        orientation, velocity = self._kinematics.imu_world_motion()
        result = None
        if np.isfinite(self._start_s):
            result = self._estimate(stamp_s, orientation, velocity)
        self._start_s = stamp_s
        self._start_velocity = velocity
        self._orientation = orientation.copy()
        # a sample at this stamp is the new window's first trapezoid end; the others start held back to t₀
        self._last_s[self._last_s != stamp_s] = np.nan
        self._force[:] = 0.0
        self._transport[:] = 0.0
        self._spread[:] = 0.0
        self._tainted[:] = False
        self._marker_gap = False
        return result

    def _estimate(self, stamp_s: float, orientation: np.ndarray, velocity: np.ndarray) -> AccelBiasWindow:
        heard = np.flatnonzero(np.isfinite(self._last_s))
        since = self._start_s if np.isnan(self._last_marker_s) else max(self._last_marker_s, self._start_s)
        marker_gap = self._marker_gap or stamp_s - since > self.config.max_marker_gap_s
        if marker_gap:
            return AccelBiasWindow(heard[:0], np.zeros((0, 3)), 0, True)
        tail_s = stamp_s - self._last_s[heard]
        usable = ~self._tainted[heard] & (tail_s <= MAX_SAMPLE_GAP_S)
        used = heard[usable]
        if used.size == 0:
            return AccelBiasWindow(used, np.zeros((0, 3)), int(heard.size), False)
        # each IMU's last sample held to the window's end (rectangle)
        tail = tail_s[usable][:, None]
        held = self._orientation[used]
        force = self._force[used] + tail * np.einsum("kij,kj->ki", held, self._last_accel[used])
        transport = self._transport[used] + tail[:, :, None] * held
        held = held @ rotation_exp(self._last_gyro[used] * tail)
        duration_s = stamp_s - self._start_s
        mismatch = rotation_log(held.transpose(0, 2, 1) @ orientation[used])  # E (IMU frame)
        force -= np.einsum("kij,kj->ki", self._spread[used], mismatch) / duration_s
        error = velocity[used] - self._start_velocity[used] - force - self._gravity * duration_s
        normal = transport.transpose(0, 2, 1) @ transport + (RIDGE * duration_s) ** 2 * np.eye(3)
        change = -np.linalg.solve(normal, np.einsum("kji,kj->ki", transport, error)[:, :, None])[:, :, 0]
        return AccelBiasWindow(used, change, int(heard.size - used.size), False)


_F1, _F2, _F3 = (types.Array(types.float64, dims, "C") for dims in (1, 2, 3))
_IN1, _IN2 = (types.Array(types.float64, dims, "A", readonly=True) for dims in (1, 2))


@numba.njit(
    types.void(
        _F3,
        _F2,
        _F3,
        _F3,
        _F1,
        _F2,
        _F2,
        types.Array(types.boolean, 1, "C"),
        types.float64,
        _IN1,
        types.Array(types.int64, 1, "A", readonly=True),
        _IN2,
        _IN2,
        types.float64,
    ),
    cache=True,
    nogil=True,
)
def _accumulate(
    orientation: np.ndarray,
    force: np.ndarray,
    transport: np.ndarray,
    spread: np.ndarray,
    last_s: np.ndarray,
    last_gyro: np.ndarray,
    last_accel: np.ndarray,
    tainted: np.ndarray,
    start_s: float,
    stamps_s: np.ndarray,
    imus: np.ndarray,
    gyro: np.ndarray,
    accel: np.ndarray,
    max_gap_s: float,
) -> None:  # pragma: no cover - compiled
    """In place, per sample k of IMU s at t_k since its previous sample t₋ (t₀ for its first, which is
    then held back to t₀; a sample not later is skipped): ``R ← R exp([½ (ω₋ + ω)]× Δt)`` (Rodrigues),
    ``Σ R a Δt``, ``Σ R Δt`` and ``Σ (t − t₀) R [a]× Δt`` by the trapezoid rule; a Δt above
    ``max_gap_s`` taints the IMU's window. One loop over the samples: the numpy form of these ~40
    small-array steps cost ~0.1 ms per 13-IMU update."""
    after = np.empty((3, 3))
    turn = np.empty((3, 3))
    for i in range(imus.size):
        s = imus[i]
        t = stamps_s[i]
        first = math.isnan(last_s[s])
        since = start_s if first else last_s[s]
        if not t > since:
            continue
        dt = t - since
        if dt > max_gap_s:
            tainted[s] = True
        g0 = gyro[i] if first else last_gyro[s]
        a0 = accel[i] if first else last_accel[s]
        w0 = 0.5 * (g0[0] + gyro[i, 0]) * dt
        w1 = 0.5 * (g0[1] + gyro[i, 1]) * dt
        w2 = 0.5 * (g0[2] + gyro[i, 2]) * dt
        angle = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        if angle < 1e-12:
            sa, ca = 1.0, 0.5
        else:
            sa, ca = math.sin(angle) / angle, (1.0 - math.cos(angle)) / (angle * angle)
        # exp([w]×) = I + sin θ/θ [w]× + (1 − cos θ)/θ² [w]×²
        turn[0, 0] = 1.0 - ca * (w1 * w1 + w2 * w2)
        turn[1, 1] = 1.0 - ca * (w0 * w0 + w2 * w2)
        turn[2, 2] = 1.0 - ca * (w0 * w0 + w1 * w1)
        turn[0, 1] = -sa * w2 + ca * w0 * w1
        turn[1, 0] = sa * w2 + ca * w0 * w1
        turn[0, 2] = sa * w1 + ca * w0 * w2
        turn[2, 0] = -sa * w1 + ca * w0 * w2
        turn[1, 2] = -sa * w0 + ca * w1 * w2
        turn[2, 1] = sa * w0 + ca * w1 * w2
        before = orientation[s]
        for r in range(3):
            for c in range(3):
                after[r, c] = before[r, 0] * turn[0, c] + before[r, 1] * turn[1, c] + before[r, 2] * turn[2, c]
        half = 0.5 * dt
        elapsed0, elapsed1 = since - start_s, t - start_s
        a1 = accel[i]
        for r in range(3):
            force[s, r] += half * (
                before[r, 0] * a0[0]
                + before[r, 1] * a0[1]
                + before[r, 2] * a0[2]
                + after[r, 0] * a1[0]
                + after[r, 1] * a1[1]
                + after[r, 2] * a1[2]
            )
            for c in range(3):
                transport[s, r, c] += half * (before[r, c] + after[r, c])
            # (R [a]×)[r] = R[r] × ... : row r of R times [a]×, [a]× e_c = a × e_c
            spread[s, r, 0] += half * (
                elapsed0 * (before[r, 1] * a0[2] - before[r, 2] * a0[1])
                + elapsed1 * (after[r, 1] * a1[2] - after[r, 2] * a1[1])
            )
            spread[s, r, 1] += half * (
                elapsed0 * (before[r, 2] * a0[0] - before[r, 0] * a0[2])
                + elapsed1 * (after[r, 2] * a1[0] - after[r, 0] * a1[2])
            )
            spread[s, r, 2] += half * (
                elapsed0 * (before[r, 0] * a0[1] - before[r, 1] * a0[0])
                + elapsed1 * (after[r, 0] * a1[1] - after[r, 1] * a1[0])
            )
        for r in range(3):
            for c in range(3):
                orientation[s, r, c] = after[r, c]
        last_s[s] = t
        for c in range(3):
            last_gyro[s, c] = gyro[i, c]
            last_accel[s, c] = accel[i, c]
