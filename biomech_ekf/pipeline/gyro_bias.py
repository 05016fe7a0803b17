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
``M = Σ_k R(t_k → t₁)ᵀ dt_k`` (the recursion ``M ← Δᵀ M + I dt`` over the steps Δ, composed in
blocks: :func:`_turn_and_transport`). So

    δ = log(Pᵀ G) ≈ M b,        b̂ = (MᵀM + λ I)⁻¹ Mᵀ δ,   λ = (RIDGE · T)²,

(an IMU that turns round an axis all window long scarcely observes the bias across it; the ridge
keeps that direction where it was), and each window moves the IMU's bias by ``gain · Cᵀ b̂`` (C its
realignment, :mod:`imu_check`), the total change from the calibrated bias held within
``max_change_rad_s`` (a clamp, counted).

A window starts at an IMU update and ends at the first IMU update ``window_s`` later: both ends are
the posterior at an update's stamp, each IMU's turn extrapolated to that stamp from its last sample.
The samples are kept as they come; when a window closes, each IMU's turn is integrated at one of the
IMU updates that follow, one IMU per update (0.6–0.7 ms each for 5 s at 200 Hz; all at once it was
4–5 ms in one update), and its bias moves then.
An IMU with a gap of more than MAX_SAMPLE_GAP_S in the window, first heard within it, realigned
within it (:mod:`imu_check`) or with a sample clipped or saturated in it (the rate beyond the range
is unknown: holding or bridging it would read as a bias) is skipped for it (counted). A sample the
filter gated as a spike is held at the previous rate. After a reset or re-initialisation the first
window starts SETTLE_S later: the posterior right after the IK initialisation is still settling
(starting at once, the first window moved exact biases by up to 0.0015 rad/s on the simulated gait;
1 s later, by 0.0003).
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
#: The first window starts this long after the filter's (re-)initialisation (its posterior settles).
SETTLE_S = 1.0
#: Rows (IMU updates) the window's buffer starts with (doubled when full: 5 s at 200 Hz is 1000).
_INITIAL_ROWS = 2048
#: Steps composed together, every block at once, before the blocks are composed in turn.
_BLOCK = 32


def window_due(stamp_s: float, start_s: float, first_s: float, window_s: float) -> bool:
    """An update at ``stamp_s`` ends the window begun at ``start_s`` once it is ``window_s`` long;
    with none begun (``start_s`` NaN) it starts the first, SETTLE_S after ``first_s``, the first
    update since the filter's (re-)initialisation (the bias trackers of this module and accel_bias.py)."""
    if np.isnan(start_s):
        return stamp_s - first_s >= SETTLE_S
    return stamp_s - start_s >= window_s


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


@dataclass(frozen=True)
class BiasEstimate:
    """A closed window's estimate for one IMU (:meth:`GyroBiasTracker.step`)."""

    imu: int | None  # None: no IMU was heard from in the window
    change_rad_s: np.ndarray | None  # (3,), in the IMU's calibrated frame; None: skipped (module docstring)
    last: bool  # the window's last IMU


@dataclass
class _ClosedWindow:
    """A window closed and not yet estimated for every IMU (:meth:`GyroBiasTracker.step`)."""

    start_s: float
    end_s: float
    start_orientation: np.ndarray  # (s, 3, 3): the posterior's IMU orientations at its ends
    end_orientation: np.ndarray
    start_at_s: np.ndarray  # each IMU's turn integrated from here (NaN: first heard within the window)
    start_rate: np.ndarray  # ... with this rate there
    tainted: np.ndarray
    sequences: list[tuple[np.ndarray, np.ndarray]]  # each IMU's (stamps, rates) in the window
    remaining: list[int]  # IMUs heard from in it, still to estimate


class GyroBiasTracker:
    """Compares each IMU's integrated gyro with the filter's turn of it over windows (module docstring).

    The samples of a window are only kept as they come (a row of arrays per IMU update); when the
    window closes, each IMU's turn is integrated at a later IMU update, one IMU per update
    (:meth:`step`), so no update carries a whole window's work."""

    def __init__(self, model: BodyModel, pin_model, config: GyroBiasConfig) -> None:
        self.config = config
        # Own kinematics data on the filter's model copy (its chart placements move with it).
        self._kinematics = MeasurementModel(model, pin_model=pin_model)
        n = len(model.imus)
        self._n = n
        # the window's samples, one row per IMU update: stamps (NaN: no sample of that IMU), rates (NaN:
        # gated, held at the previous rate)
        self._rows = 0
        self._stamps = np.full((_INITIAL_ROWS, n), np.nan)
        self._rates = np.zeros((_INITIAL_ROWS, n, 3))
        self._last_s = np.full(n, np.nan)  # each IMU's turn is integrated to here (the last window's end)
        self._last_rate = np.zeros((n, 3))  # ... with this rate there
        self._start_s = np.nan
        self._start_orientation = np.zeros((n, 3, 3))
        self._first_s = np.nan  # the first IMU update since the (re-)initialisation
        self._tainted = np.zeros(n, dtype=bool)  # a clipped or saturated sample in this window
        self._closed: _ClosedWindow | None = None

    def restart(self) -> None:
        """The filter was reset or re-initialised: the next IMU update starts a window."""
        self._start_s = np.nan
        self._first_s = np.nan
        self._last_s[:] = np.nan
        self._closed = None
        self._clear()

    def restart_imu(self, imu: int) -> None:
        """An IMU's samples are rotated (a realignment) or re-stamped (a new clock offset) from now on: its
        window so far is not used."""
        self._last_s[imu] = np.nan

    def taint(self, imus: np.ndarray | list[int]) -> None:
        """These IMUs had a sample clipped or saturated (its true rate unknown, beyond the range):
        their window is not used."""
        self._tainted[imus] = True

    def _clear(self) -> None:
        self._stamps[: self._rows] = np.nan
        self._rows = 0

    def add(
        self, stamps_s: np.ndarray, imus: np.ndarray, gyro_rad_s: np.ndarray, gated: list[int], refused: bool
    ) -> None:
        """Bias-corrected gyro samples the filter took (calibrated frames), each at its stamp;
        ``gated``: the IMUs whose samples it rejected, ``refused``: the update was refused (both
        held at the IMU's previous rate)."""
        if self._rows == self._stamps.shape[0]:  # twice the room
            self._stamps = np.vstack([self._stamps, np.full_like(self._stamps, np.nan)])
            self._rates = np.concatenate([self._rates, np.zeros_like(self._rates)])
        row = self._rows
        self._stamps[row, imus] = stamps_s
        self._rates[row, imus] = gyro_rad_s
        if refused:
            self._rates[row, imus] = np.nan
        elif gated:
            self._rates[row, gated] = np.nan
        self._rows += 1

    def window_due(self, stamp_s: float) -> bool:
        """True when an update at ``stamp_s`` ends a window (:func:`window_due`)."""
        if np.isnan(self._first_s):
            self._first_s = stamp_s
        return window_due(stamp_s, self._start_s, self._first_s, self.config.window_s)

    def close_window(self, stamp_s: float, z: np.ndarray) -> None:
        """At an IMU update at ``stamp_s`` with the filter's posterior ``z``: the window it ends
        is kept for :meth:`step` (none for the first), and a new window started."""
        self._kinematics.update_positions(z)
        orientation = self._kinematics.imu_orientations()
        sequences = self._sequences()
        if np.isfinite(self._start_s):
            heard = [imu for imu, (stamps, _) in enumerate(sequences) if stamps.size]
            self._closed = _ClosedWindow(
                self._start_s,
                stamp_s,
                self._start_orientation,
                orientation,
                self._last_s.copy(),
                self._last_rate.copy(),
                self._tainted.copy(),
                sequences,
                heard,
            )
        for imu, (stamps, rates) in enumerate(sequences):
            if stamps.size:  # each IMU heard from goes on from the window's end with its last rate
                self._last_s[imu] = stamp_s
                self._last_rate[imu] = rates[-1]
        self._clear()
        self._tainted[:] = False
        self._start_s = stamp_s
        self._start_orientation = orientation

    def step(self) -> BiasEstimate | None:
        """The next IMU's estimate of the last closed window (None when there is none left)."""
        closed = self._closed
        if closed is None:
            return None
        if not closed.remaining:  # no IMU heard from in it
            self._closed = None
            return BiasEstimate(None, None, True)
        imu = closed.remaining.pop(0)
        if not closed.remaining:
            self._closed = None
        return BiasEstimate(imu, _estimate(closed, imu, self.config.gain), not closed.remaining)

    def _sequences(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Each IMU's (stamps, rates) of the window in order, a gated sample's rate the one before it."""
        stamps_all, rates_all = self._stamps[: self._rows], self._rates[: self._rows]
        sequences = []
        for imu in range(self._n):
            mine = np.flatnonzero(np.isfinite(stamps_all[:, imu]))
            stamps = stamps_all[mine, imu]
            if np.any(np.diff(stamps) < 0.0):  # updates come in stamp order; a window's own stamps may not
                order = np.argsort(stamps, kind="stable")
                mine, stamps = mine[order], stamps[order]
            own = rates_all[mine, imu]
            held = np.isnan(own[:, 0])
            if held.any():  # forward fill from the IMU's rate before the window
                valid = np.where(held, -1, np.arange(own.shape[0]))
                last = np.maximum.accumulate(valid)
                own = np.where(last[:, None] >= 0, own[np.maximum(last, 0)], self._last_rate[imu])
            sequences.append((stamps, own))
        return sequences


def _estimate(window: _ClosedWindow, imu: int, gain: float) -> np.ndarray | None:
    """gain · b̂, b̂ = (MᵀM + λ I)⁻¹ Mᵀ log(Pᵀ G), of one IMU over a closed window (module docstring);
    None when the IMU has no whole window (first heard within it, a gap in it, or a rate beyond the
    range)."""
    stamps, rates = window.sequences[imu]
    times = np.concatenate([[window.start_at_s[imu]], stamps, [window.end_s]])
    steps = np.maximum(np.diff(times), 0.0)  # a repeated stamp adds nothing
    if not np.isfinite(times[0]) or steps.max() > MAX_SAMPLE_GAP_S or window.tainted[imu]:
        return None
    every = np.vstack([window.start_rate[imu], rates, rates[-1]])
    length = -(-steps.size // _BLOCK) * _BLOCK  # padded to whole blocks, at the front: the identity
    dt = np.zeros((1, length))
    mean_rate = np.zeros((1, length, 3))
    dt[0, length - steps.size :] = steps
    mean_rate[0, length - steps.size :] = 0.5 * (every[:-1] + every[1:])
    G, M = _turn_and_transport(mean_rate, dt)
    turn = window.start_orientation[imu].T @ window.end_orientation[imu]  # P
    delta = rotation_log((turn.T @ G[0])[None])[0]  # log(Pᵀ G)
    window_s = window.end_s - window.start_s
    normal = M[0].T @ M[0] + (RIDGE * window_s) ** 2 * np.eye(3)
    return gain * np.linalg.solve(normal, M[0].T @ delta)


def _turn_and_transport(mean_rate: np.ndarray, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """G = Δ₁ ⋯ Δ_K and M = Σ_k (Δ_{k+1} ⋯ Δ_K)ᵀ dt_k of each IMU, Δ_k = exp([ω̄_k dt_k]×):
    (m, K, 3) rates and (m, K) steps, K a multiple of _BLOCK → ((m, 3, 3), (m, 3, 3)).

    In blocks of _BLOCK steps: each block's product P_b and transport M_b from its end, every block
    at once; then M = Σ_b (P_{b+1} ⋯ P_B)ᵀ M_b and G = P_1 ⋯ P_B from the last block (_BLOCK + K/_BLOCK
    batched products instead of K)."""
    m, K = dt.shape
    blocks = K // _BLOCK
    steps = rotation_exp((mean_rate * dt[..., None]).reshape(-1, 3)).reshape(m, blocks, _BLOCK, 3, 3)
    dt = dt.reshape(m, blocks, _BLOCK)
    product = np.tile(np.eye(3), (m, blocks, 1, 1))
    transport = np.zeros((m, blocks, 3, 3))
    for i in range(_BLOCK - 1, -1, -1):
        transport += np.swapaxes(product, -1, -2) * dt[:, :, i, None, None]
        product = steps[:, :, i] @ product
    G = np.tile(np.eye(3), (m, 1, 1))
    M = np.zeros((m, 3, 3))
    for b in range(blocks - 1, -1, -1):
        M += np.swapaxes(G, -1, -2) @ transport[:, b]
        G = product[:, b] @ G
    return G, M
