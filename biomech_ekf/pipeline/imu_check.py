"""Which IMU keeps disagreeing with its segment (swapped frame_ids or topics, an IMU on another segment).

The angle an IMU turns through is its segment's whatever the IMU's mounting: with the segment's
orientation R(t) and a fixed mounting A the IMU's is R(t) A, and the rotation between two instants,
``Aᵀ R(t₀)ᵀ R(t₁) A``, has the angle of ``R(t₀)ᵀ R(t₁)`` (a conjugate). So it can be checked
without trusting the calibration, and without the filter (which a wrong IMU drags along): each
segment's orientation is fitted to its visible markers (Kabsch) every ``interval_s``, and the angle
it turned through since the previous fit is compared with the angle of the IMU's bias-corrected
gyro integrated over the same interval (``R ← R exp([ω]× dt)``), both divided by the interval (a
mean rate). Comparing rotations, not mean rate magnitudes, has no bias from a motion that reverses
within the interval nor from the markers' noise on a slow segment, so the interval can be long
enough (0.25 s) that the fit's noise (a few 0.01 rad with 3 mm markers on an arm) stays below
``min_error_rad_s``. A segment counts only while its markers fit it (RMS residual within
``max_fit_rms_m``: the markers track) and while that noise is small: with the markers at r_i
from their centre and a noise σ per coordinate (estimated from the residuals, ``Σ e² / (3k − 6)``),
the fit's orientation covariance is ``σ² J⁻¹``, ``J = Σ (|r_i|² I − r_i r_iᵀ)`` (a rotation δθ
moves marker i by δθ × r_i; nearly collinear markers leave the rotation about their line
uncertain), the turn between two fits has a std of about ``√(2 tr(σ² J⁻¹))``, and over the
interval it must stay within half of ``min_error_rad_s`` (an arm's or a foot's few markers at 3 mm
noise do not: such a segment is not checked rather than taken for a mismatch).

Over each ``window_s`` the mean ``|rate of IMU i − rate of the segment of IMU j|`` is averaged for
every pair. An IMU whose error against its own segment exceeds ``min_error_rad_s`` and ``ratio``
times its error against another IMU's segment measures that segment, not its own: it is reported.
The test is specific: a healthy IMU matches its own segment best however wrong the others are, so
one bad IMU cannot take the healthy ones with it.

Two segments that turn alike (pelvis and torso in gait) turn through nearly the same angle, so the
angle cannot tell their IMUs apart when they are swapped; their mounts differ though (the default
model's pelvis IMU is on the back facing -x, the torso's on the chest facing +x), and a swapped
gyro's rotation lands in the wrong frame. So the rotation itself is compared too, in each IMU's
configured frame: the segment's turn seen by an IMU mounted at A̅_s (IMU → segment) is
``A̅_sᵀ R(t₀)ᵀ R(t₁) A̅_s``, and its geodesic distance to the gyro's integrated turn ``G`` (the
angle of ``Gᵀ A̅_sᵀ R(t₀)ᵀ R(t₁) A̅_s``) is the direction error. A mount off by δ (calibration)
turns the axis of a turn θ by up to δ, a distance of up to ``2 sin(δ/2) θ``: that much, with δ
``mount_tolerance_deg`` and θ the gyro's turn, is not counted (so a fast segment with a slightly
wrong calibration is no mismatch). The same rule then applies to the direction errors as to the
angle errors (``min_error_rad_s``, ``ratio``, per pair: IMU i against IMU j's segment in IMU j's
frame, where a swapped IMU i's gyro, IMU j's, matches), and both IMUs of a pair must be found, each
matching the other: a swap. One IMU alone off in direction is a mount off by more than the
tolerance (uncalibrated, 20–60° off nominal in the stress suite), which its own calibration fixes,
and is not dropped. The segments' fit noise bounds both tests
(the turn noise above is that of the whole rotation vector, whose norm the direction error is).

**A strap that slips** turns the IMU on its segment: its mount is no longer the calibrated A̅_s. The
same turns tell by how much: the segment's turn T = R(t₀)ᵀ R(t₁) (segment frame) and the gyro's G
(IMU frame) have rotation vectors ``log T = A log G`` for the IMU's true mount A. Over
``realign_window_s`` the pairs ``(φ_k = log T_k, v_k = A̅_s log G_k)`` of the intervals in which the
IMU's own segment was fitted give the mount's turn δ (segment frame, ``A = exp([δ]×) A̅_s``) by
Gauss–Newton on ``Σ |φ_k − exp([δ]×) v_k|² + λ |δ|²`` (each step ``(Σ (|v|² I − v vᵀ) + λ I) Δ =
Σ v × r − λ δ`` at the current δ; the ridge λ keeps a direction the turns scarcely excite near the
calibrated mount: a turn of the mount about the axis the segment turns about is hardly seen, and
hardly felt, by the gyro). A δ larger than ``realign_deg`` that explains the pairs (residual at
most half of the calibrated mount's), fitted to the pairs of two windows in a row of which the
first found it too, or that leaves a quarter of that residual in one window, is a
:class:`Realignment`: the pipeline rotates the IMU's samples from then on by ``C = A̅_sᵀ exp([δ]×)
A̅_s`` (IMU frame), and its turns here are those rotated samples' (so a realigned IMU finds δ ≈ 0).

**A gyro whose axes are not where the calibration put them.** The static calibration takes an IMU's
mount from gravity and the segment's markers at rest; a gyro's own axes can sit a degree or two off
its accelerometer's (a MEMS chip's cross-axis alignment; BROAD trial 15: the gyro 1.5° off the optical
body frame, its accelerometer not), and a mount calibrated at rest can be off by tenths of a degree on
a moving segment. Read at face value, such a gyro turns the segment about a slightly wrong axis: an
error proportional to the motion, which no bias and no bridge through a marker gap removes. The same
pairs of turns measure it (:func:`weighted_turn`): each pair weighted by the inverse covariance of its
segment turn (``T̂ᵀ Σ₀ T̂ + Σ₁`` of the two marker fits' ``σ² J⁻¹``, σ not below
:data:`_FIT_NOISE_FLOOR_M`: an arm's few markers leave the turn about its long axis uncertain, and
their residuals underestimate it), the gyro's turns kept in its calibrated frame, the last
:data:`_ALIGN_MEMORY_S` of them. At the end of each ``gyro_align_window_s`` the gyro's turn δ is fitted
to them all, and again without the pairs whose whitened residual exceeds :data:`_ALIGN_OUTLIER_FACTOR`
× the median (a marker blip, a clipped gyro). Where δ differs from the turn applied so far by more
than its noise (χ²(3) 99.9 % on the difference, with δ's covariance C), ``gyro_align_gain`` of the
difference is applied: a :class:`GyroAlignment` rotates the IMU's *gyro* samples from then on
(``D = A̅_sᵀ exp([δ]×) A̅_s`` in all; the accelerometer's keep the calibrated frame), held within
``gyro_align_max_deg`` (counted). The estimate refines as the turns accumulate; one window's alone
over- or undershot by a few tenths of a degree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from biomech_ekf.errors import ConfigError
from biomech_ekf.geometry import rotation_angle, rotation_exp, rotation_information, rotation_log, skew
from biomech_ekf.model.body_model import BodyModel

#: gyro stamps kept before they are folded into the turns without waiting for a fit
_MAX_PENDING_STAMPS = 128
#: a gap between two of an IMU's samples longer than this (s), and than SAMPLE_GAP_INTERVALS of its
#: shortest sample interval, is a gap in its samples (a wireless IMU's lost packets): its turn across
#: it unknown (the trapezoid misses the rotation inside), counted per IMU (``SourceCounters.sample_gaps``)
SAMPLE_GAP_S = 0.04
SAMPLE_GAP_INTERVALS = 3.0


def sample_gap_s(shortest_interval_s: np.ndarray | float) -> np.ndarray | float:
    """The longest step between two samples of an IMU that is not a gap in its samples (s)."""
    return np.maximum(SAMPLE_GAP_S, SAMPLE_GAP_INTERVALS * shortest_interval_s)


#: fewest fitted intervals in a slip window for its estimate
_MIN_MOUNT_PAIRS = 4
#: largest turn over an interval that enters the slip estimate (its rotation vector is exact)
_MAX_MOUNT_TURN_RAD = 2.5
#: a turned mount counts when it leaves at most this share of the calibrated mount's residual over
#: two windows in a row, the first of which found it too, or at most _MOUNT_EXPLAINS_AT_ONCE of it
#: in one window (healthy IMUs: 0.6 and above)
_MOUNT_EXPLAINS = 0.5
_MOUNT_EXPLAINS_AT_ONCE = 0.25
#: fewest fitted intervals in a gyro alignment window for its estimate
_MIN_ALIGN_PAIRS = 8
#: the gyro alignment is fitted to the pairs of this much stamp time at most (s)
_ALIGN_MEMORY_S = 30.0
#: a pair whose whitened residual exceeds this × the pairs' median is left out of the refit
_ALIGN_OUTLIER_FACTOR = 4.0
#: a gyro alignment changes when (δ − δ_applied)ᵀ C⁻¹ (δ − δ_applied) exceeds this (χ²(3) at 99.9 %)
_ALIGN_SIGNIFICANT_CHI2 = 16.27
#: prior std (rad) of a gyro's axes' turn from its calibrated mount: keeps a direction the turns scarcely excite
_ALIGN_PRIOR_RAD = math.radians(5.0)
#: the markers' noise a segment fit's covariance assumes at least (m): a fit of 3 markers estimates its
#: own σ from 3 degrees of freedom
_FIT_NOISE_FLOOR_M = 2e-3


@dataclass(frozen=True)
class ImuCheckConfig:
    """Tunables of the disagreement test (s, rad/s, m)."""

    window_s: float = 1.0  # stamp time over which the errors are averaged; 0 = off
    interval_s: float = 0.25  # time between the markers' segment fits (the rotations' baseline)
    ratio: float = 3.0  # own-segment error over the best other segment's that reports an IMU
    min_error_rad_s: float = 0.5  # own-segment mean error below which an IMU is never reported
    max_fit_rms_m: float = 0.01  # a segment's markers fit it within this: they track
    mount_tolerance_deg: float = 5.0  # calibrated mounts trusted to this: direction error it explains not counted
    realign_deg: float = 8.0  # an IMU found turned by more on its segment (a slipped strap) is realigned; 0 = off
    realign_window_s: float = 1.0  # stamp time over which a slip is estimated (twice in a row before it counts)
    gyro_align_window_s: float = 5.0  # how often (stamp s) a gyro's last turns are fitted to its segment's; 0 = off
    gyro_align_gain: float = 1.0  # fraction of a significant change of a gyro's alignment applied
    gyro_align_max_deg: float = 5.0  # largest turn of a gyro's axes from its calibrated mount (beyond: held, counted)

    def __post_init__(self) -> None:
        valid = (
            self.window_s >= 0.0
            and self.interval_s > 0.0
            and self.ratio > 1.0
            and self.min_error_rad_s > 0.0
            and self.max_fit_rms_m > 0.0
            and 0.0 <= self.mount_tolerance_deg <= 180.0
            and 0.0 <= self.realign_deg <= 90.0
            and self.realign_window_s > self.interval_s
            and (self.gyro_align_window_s == 0.0 or self.gyro_align_window_s > self.interval_s)
            and 0.0 < self.gyro_align_gain <= 1.0
            and 0.0 < self.gyro_align_max_deg <= 90.0
        )
        if not valid:
            raise ConfigError(
                f"imu_check: window_s {self.window_s} must be >= 0 s, interval_s {self.interval_s} > 0 s, "
                f"ratio {self.ratio} > 1, min_error_rad_s {self.min_error_rad_s} > 0, max_fit_rms_m "
                f"{self.max_fit_rms_m} > 0, mount_tolerance_deg {self.mount_tolerance_deg} in [0, 180], realign_deg "
                f"{self.realign_deg} in [0, 90], realign_window_s {self.realign_window_s} > interval_s, "
                f"gyro_align_window_s {self.gyro_align_window_s} 0 or > interval_s, gyro_align_gain "
                f"{self.gyro_align_gain} in (0, 1] and gyro_align_max_deg {self.gyro_align_max_deg} in (0, 90]."
            )


@dataclass(frozen=True)
class Disagreement:
    """An IMU whose measured rates are another IMU's segment's rather than its own."""

    imu: int
    matches: int  # the IMU whose segment's rates it measures
    own_error_rad_s: float  # mean error against its own segment over the window (rad/s)
    matching_error_rad_s: float  # ... against the segment it matches
    direction: bool = False  # False: the turn angles disagree; True: they agree, the rotations do not


@dataclass(frozen=True)
class Realignment:
    """An IMU turned on its segment since its calibration (a slipped strap), and the rotation that
    puts its samples back into its calibrated frame."""

    imu: int
    angle_deg: float  # how far its mount turned (this realignment)
    correction: np.ndarray  # C (IMU frame): the samples to use are C ω, C a
    residual_before_rad: float  # mean |φ − v| of the window's turns with the mount as it was
    residual_after_rad: float  # ... with the mount turned


@dataclass(frozen=True)
class GyroAlignment:
    """A gyro whose axes fit its segment's turns better turned (module docstring): the change to apply now."""

    imu: int
    angle_deg: float  # the gyro's axes' turn from the calibrated mount, this change applied
    correction: np.ndarray  # the change of D (IMU frame): the gyro samples to use are this times those used so far
    clamped: bool = False  # held at gyro_align_max_deg


#: Ridge λ on the mount's turn (rad²): a direction the window's turns excite less than a
#: turn of 0.07 rad does stays near the calibrated mount (gait: the thigh turns about one axis).
_MOUNT_RIDGE_RAD2 = 5e-3
_MOUNT_STEPS = 10


def mount_turn(segment_turns: np.ndarray, imu_turns: np.ndarray) -> tuple[np.ndarray, float, float]:
    """The rotation vector δ (segment frame) minimising ``Σ |φ_k − exp([δ]×) v_k|² + λ |δ|²`` for the
    (k, 3) segment turns φ and the IMU's turns in the segment frame by its calibrated mount v
    (:func:`_turn_fit` with unit weights; λ the ridge); and the mean residual ``|φ − v|`` before and
    ``|φ − exp([δ]×) v|`` after."""
    unit = np.broadcast_to(np.eye(3), (len(segment_turns), 3, 3))
    delta = _turn_fit(segment_turns, imu_turns, unit, _MOUNT_RIDGE_RAD2, 1e-6)
    before = float(np.linalg.norm(segment_turns - imu_turns, axis=1).mean())
    after = float(np.linalg.norm(segment_turns - imu_turns @ rotation_exp(delta[None])[0].T, axis=1).mean())
    return delta, before, after


def _turn_fit(
    segment_turns: np.ndarray, imu_turns: np.ndarray, weights: np.ndarray, ridge: float, tolerance_rad: float
) -> np.ndarray:
    """The rotation vector δ minimising ``Σ r_kᵀ W_k r_k + ridge |δ|²``, ``r_k = φ_k − exp([δ]×) v_k``, by
    Gauss–Newton: ``r`` moves by ``[v']× Δ`` for a left step Δ of ``exp([δ]×)``, ``v' = exp([δ]×) v``;
    added to δ, the iteration stops where the left gradient equals the ridge's pull (its optimum)."""
    delta = np.zeros(3)
    prior = ridge * np.eye(3)
    for _ in range(_MOUNT_STEPS):
        turned = imu_turns @ rotation_exp(delta[None])[0].T
        residual = segment_turns - turned
        jacobian = skew(turned)  # ∂r/∂Δ
        weighted = np.einsum("kji,kjl->kil", jacobian, weights)  # [v']×ᵀ W
        normal = np.einsum("kij,kjl->il", weighted, jacobian) + prior
        step = -np.linalg.solve(normal, np.einsum("kij,kj->i", weighted, residual) + prior @ delta)
        delta = delta + step
        if np.linalg.norm(step) < tolerance_rad:
            break
    return delta


def weighted_turn(
    segment_turns: np.ndarray, imu_turns: np.ndarray, weights: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rotation vector δ (segment frame) minimising ``Σ r_kᵀ W_k r_k + |δ|² / s²``,
    ``r_k = φ_k − exp([δ]×) v_k``, for the (k, 3) segment turns φ, the IMU's turns v by its calibrated
    mount and the (k, 3, 3) inverse covariances W of the φ's errors (:func:`_turn_fit`;
    s = :data:`_ALIGN_PRIOR_RAD`); its covariance ``(Σ [v']×ᵀ W [v']× + I/s²)⁻¹``, × the whitened
    residual per degree of freedom where above 1 (the turns fit worse than the markers' noise says: soft
    tissue, a clock); and each pair's whitened residual ``r_kᵀ W_k r_k``."""
    delta = _turn_fit(segment_turns, imu_turns, weights, 1.0 / _ALIGN_PRIOR_RAD**2, 1e-7)
    turned = imu_turns @ rotation_exp(delta[None])[0].T
    residual = segment_turns - turned
    whitened = np.einsum("ki,kij,kj->k", residual, weights, residual)
    jacobian = skew(turned)
    normal = np.einsum("kji,kjl,klm->im", jacobian, weights, jacobian) + np.eye(3) / _ALIGN_PRIOR_RAD**2
    scale = max(1.0, float(whitened.sum()) / max(3 * len(whitened) - 3, 1))
    return delta, scale * np.linalg.inv(normal), whitened


class ImuDisagreement:
    """The segments' rates from their markers, the IMUs' from their gyros, and the window's errors."""

    def __init__(self, model: BodyModel, config: ImuCheckConfig) -> None:
        self.config = config
        segments = sorted({spec.segment for spec in model.imus})
        self._imu_segment = np.array([segments.index(spec.segment) for spec in model.imus], dtype=int)
        members = [
            [k for k, m in enumerate(model.markers) if m.segment == s and m.position_m is not None] for s in segments
        ]
        width = max((len(m) for m in members), default=0)
        self._marker = np.full((len(segments), width), -1, dtype=int)  # model marker index, -1 = padding
        self._local = np.zeros((len(segments), width, 3))  # the markers in their segment's frame
        for s, indices in enumerate(members):
            self._marker[s, : len(indices)] = indices
            self._local[s, : len(indices)] = [model.markers[k].position_m for k in indices]
        self._marker_count = len(model.markers)
        self._mount = np.array([spec.rotation for spec in model.imus]).reshape(-1, 3, 3)  # A̅_s: IMU → segment
        self._mount_slack = 2.0 * math.sin(math.radians(config.mount_tolerance_deg) / 2.0)
        count = len(model.imus)
        self._imu_turn = np.tile(np.eye(3), (count, 1, 1))  # each IMU's rotation since the last fit
        self._imu_stamp_s = np.full(count, math.nan)  # its last sample's stamp ...
        self._imu_gyro = np.full((count, 3), math.nan)  # ... and rate
        self._imu_tail = np.tile(np.eye(3), (count, 1, 1))  # its turn from its last sample to the last fit
        self._imu_measured = np.zeros(count, dtype=bool)  # it sent samples since the last fit
        self._imu_gap = np.zeros(count, dtype=bool)  # ... with a gap among them (sample_gap_s): its turn unknown
        self._imu_interval_s = np.full(count, math.inf)  # its shortest sample interval so far
        self._pending: list[tuple[float, np.ndarray, np.ndarray]] = []  # (stamp, IMUs, gyro) not yet in the turns
        self._orientation = np.tile(np.eye(3), (len(segments), 1, 1))
        self._covariance = np.tile(np.eye(3), (len(segments), 1, 1))  # of each fit's orientation error
        self._fitted = np.zeros(len(segments), dtype=bool)
        self._fit_s = -math.inf
        self._error = np.zeros((count, count))
        self._direction_error = np.zeros((count, count))
        self._samples = np.zeros((count, count))
        self._window_start_s = math.nan
        # the slip estimate: each IMU's pairs (segment turn, IMU turn in the segment frame) over a window
        capacity = math.ceil(config.realign_window_s / config.interval_s) + 2
        self._pairs = np.zeros((count, capacity, 2, 3))
        self._pair_count = np.zeros(count, dtype=int)
        self._held = np.zeros_like(self._pairs)  # the previous window's pairs, where they found a turn
        self._held_count = np.zeros(count, dtype=int)
        self._mount_window_start_s = math.nan
        # the gyro alignment: each IMU's last pairs (a ring; its turns in the calibrated gyro frame), and
        # the turn applied to it so far (segment frame)
        capacity = math.ceil(_ALIGN_MEMORY_S / config.interval_s)
        self._align_pairs = np.zeros((count, capacity, 2, 3))
        self._align_weights = np.zeros((count, capacity, 3, 3))  # inverse covariance of each segment turn
        self._align_queue: list[tuple[int, np.ndarray, np.ndarray]] = []  # closed windows' IMUs still to fit
        self._align_count = np.zeros(count, dtype=int)  # pairs held (at most capacity)
        self._align_next = np.zeros(count, dtype=int)  # where the next goes
        self._align_fresh = np.zeros(count, dtype=int)  # pairs since the IMU's last window
        self._align_applied = np.zeros((count, 3))  # rotation vector of the turn applied (segment frame)
        self._align_window_start_s = math.nan

    @property
    def tracks_mounts(self) -> bool:
        """Whether the turns' pairs are kept: for a slip (realign_deg) or the gyros' axes (gyro_align_window_s)."""
        return self.config.realign_deg > 0.0 or self.config.gyro_align_window_s > 0.0

    def restart(self) -> None:
        """Forget the window and the last fit (the filter was reset: its clock may have jumped)."""
        self._imu_turn[:] = np.eye(3)
        self._imu_stamp_s[:] = math.nan
        self._imu_gyro[:] = math.nan
        self._imu_tail[:] = np.eye(3)
        self._imu_measured[:] = False
        self._imu_gap[:] = False
        self._pending.clear()
        self._fitted[:] = False
        self._fit_s = -math.inf
        self._error[:] = 0.0
        self._direction_error[:] = 0.0
        self._samples[:] = 0.0
        self._window_start_s = math.nan
        self._pair_count[:] = 0
        self._held_count[:] = 0
        self._mount_window_start_s = math.nan
        self._align_window_start_s = math.nan
        self._align_queue.clear()

    def restart_imu(self, imu: int) -> None:
        """Forget one IMU's gyro alignment pairs (its samples were just rotated, a realignment, or moved to a
        new clock offset)."""
        self._align_count[imu] = self._align_next[imu] = self._align_fresh[imu] = 0
        self._align_queue = [entry for entry in self._align_queue if entry[0] != imu]

    def add_imus(self, stamp_s: float, imus: np.ndarray, gyro_rad_s: np.ndarray) -> None:
        """Bias-corrected gyro samples (s, 3) of the IMUs ``imus`` at ``stamp_s``; kept until the
        next fit needs the turns (:meth:`_integrate`), the arrays as given (not copied)."""
        if self.config.window_s <= 0.0:
            return
        self._pending.append((stamp_s, imus, gyro_rad_s))
        if len(self._pending) >= _MAX_PENDING_STAMPS:  # no marker frame for a while: bounded memory
            self._integrate()

    def _integrate(self) -> None:
        """Append the pending samples to each IMU's turn: per sample its rotation since the IMU's
        previous sample, ``exp([½ (ω₋ + ω)]× dt)`` (Rodrigues, the trapezoid rule: the rectangle
        ``exp([ω]× dt)`` puts the turn half a sample late, which at 2–3× the stress motion's speed read
        as a gyro turned by tenths of a degree; dt = 0 where the gap to the previous sample is not in
        (0, ``interval_s``]), all at once, then each IMU's in stamp order by pairwise products
        (⌈log₂ k⌉ batched products for k samples, not k; the same rotation to rounding). A gap in an
        IMU's samples (:func:`sample_gap_s`) marks its turn over the fit interval unknown
        (:meth:`add_markers` does not compare it): samples lost in bursts of 0.1–0.5 s, stress motion at
        2×, a healthy arm IMU's turns missed 2.2 rad/s of its segment's and it was dropped as swapped."""
        if not self._pending:
            return
        stamps = np.concatenate([np.full(len(imus), stamp) for stamp, imus, _ in self._pending])
        imus = np.concatenate([imus for _, imus, _ in self._pending])
        gyro = np.concatenate([gyro for _, _, gyro in self._pending])
        self._pending.clear()
        order = np.argsort(imus, kind="stable")  # by IMU, each IMU's samples in stamp order
        imus, stamps, gyro = imus[order], stamps[order], gyro[order]
        first = np.ones(imus.size, dtype=bool)
        first[1:] = imus[1:] != imus[:-1]
        previous = np.empty_like(stamps)
        previous[1:] = stamps[:-1]
        previous[first] = self._imu_stamp_s[imus[first]]
        dt = stamps - previous
        forward = np.isfinite(dt) & (dt > 0.0)
        np.minimum.at(self._imu_interval_s, imus[forward], dt[forward])
        gap = forward & (dt > sample_gap_s(self._imu_interval_s[imus]))
        np.logical_or.at(self._imu_gap, imus, gap)
        dt = np.where(forward & (dt <= self.config.interval_s), dt, 0.0)
        earlier = np.empty_like(gyro)  # each sample's IMU's previous sample: the trapezoid rule
        earlier[1:] = gyro[:-1]
        earlier[first] = self._imu_gyro[imus[first]]
        rate = np.where((dt > 0.0)[:, None] & np.isfinite(earlier), 0.5 * (earlier + gyro), gyro)
        last = np.ones(imus.size, dtype=bool)
        last[:-1] = first[1:]
        self._imu_stamp_s[imus[last]] = stamps[last]
        self._imu_gyro[imus[last]] = gyro[last]
        np.logical_or.at(self._imu_measured, imus, dt > 0.0)
        group = np.cumsum(first) - 1  # each sample's IMU group, and its place in it
        place = np.arange(imus.size) - np.flatnonzero(first)[group]
        turns = np.tile(np.eye(3), (int(group[-1]) + 1, int(place.max()) + 1, 1, 1))
        turns[group, place] = rotation_exp(rate * dt[:, None])
        while turns.shape[1] > 1:  # pairwise, keeping the order: (R₁ R₂)(R₃ R₄)…
            if turns.shape[1] % 2:
                turns = np.concatenate([turns, np.tile(np.eye(3), (turns.shape[0], 1, 1, 1))], axis=1)
            turns = turns[:, 0::2] @ turns[:, 1::2]
        owners = imus[first]
        self._imu_turn[owners] = self._imu_turn[owners] @ turns[:, 0]

    def add_markers(
        self, stamp_s: float, indices: np.ndarray, positions_m: np.ndarray
    ) -> list[Disagreement | Realignment | GyroAlignment]:
        """A marker frame's visible markers (model indices, world positions); at the end of a
        window, the IMUs found disagreeing (then a new window starts), at the end of a slip window
        the IMUs found turned on their segments, at the end of a gyro alignment window the gyros
        whose axes fit their segments' turns better turned."""
        if self.config.window_s <= 0.0 or stamp_s - self._fit_s < self.config.interval_s:
            return []
        self._integrate()
        # each IMU's turn from this frame's stamp back to the previous fit's: its last sample's rate
        # carries it over the time between that sample and the stamp (either way), at both ends
        lag_s = stamp_s - self._imu_stamp_s
        # silent since before the fit by more than a gap: its turn up to the stamp unknown, as across a gap
        silent = np.isfinite(lag_s) & (lag_s > sample_gap_s(self._imu_interval_s))
        tail = np.tile(np.eye(3), (lag_s.size, 1, 1))
        timed = np.isfinite(lag_s) & (np.abs(lag_s) <= self.config.interval_s) & np.isfinite(self._imu_gyro).all(axis=1)
        tail[timed] = rotation_exp(self._imu_gyro[timed] * lag_s[timed, None])
        imu_turn = self._imu_tail.transpose(0, 2, 1) @ self._imu_turn @ tail
        self._imu_tail = tail
        orientation, covariance, fitted = self._fit(indices, positions_m)
        interval_s = stamp_s - self._fit_s
        both = fitted & self._fitted
        segment_turn = np.einsum("sji,sjk->sik", self._orientation, orientation)[self._imu_segment]  # R(t₀)ᵀ R(t₁)
        imu_angle = rotation_angle(imu_turn)
        segment_angle = rotation_angle(segment_turn)
        segment_rate = segment_angle / interval_s
        measured = self._imu_measured & ~self._imu_gap & ~silent
        pairs = measured[:, None] & both[self._imu_segment][None, :]
        self._error += np.where(pairs, np.abs(imu_angle[:, None] / interval_s - segment_rate[None, :]), 0.0)
        # IMU j's segment's turn in IMU j's frame, A̅ᵀ R(t₀)ᵀ R(t₁) A̅; the angle of Gᵀ (that) for
        # each IMU's turn G: cos = (tr(Gᵀ X) − 1) / 2, tr(Gᵀ X) = Σ G ∘ X
        expected = self._mount.transpose(0, 2, 1) @ segment_turn @ self._mount
        cosine = (imu_turn.reshape(-1, 9) @ expected.reshape(-1, 9).T - 1.0) / 2.0
        distance = np.arccos(np.clip(cosine, -1.0, 1.0)) - self._mount_slack * imu_angle[:, None]
        self._direction_error += np.where(pairs, np.maximum(distance, 0.0) / interval_s, 0.0)
        self._samples += pairs
        found: list[Disagreement | Realignment | GyroAlignment] = []
        if self.tracks_mounts:
            small = np.maximum(segment_angle, imu_angle) < _MAX_MOUNT_TURN_RAD  # their rotation vectors exact
            imus = np.flatnonzero(np.diag(pairs) & small)
            segment = rotation_log(segment_turn[imus])
            imu = np.einsum("kij,kj->ki", self._mount[imus], rotation_log(imu_turn[imus]))
            if self.config.realign_deg > 0.0:
                found += self._track_mounts(stamp_s, imus, segment, imu)
            if self.config.gyro_align_window_s > 0.0:
                # the turn's error, right-perturbed: T̂ᵀ e₀ and e₁ of the two fits (segment frames)
                turn, segments = segment_turn[imus], self._imu_segment[imus]
                noise = turn.transpose(0, 2, 1) @ self._covariance[segments] @ turn + covariance[segments]
                found += self._track_alignment(stamp_s, imus, segment, imu, np.linalg.inv(noise))
        self._imu_turn[:] = np.eye(3)
        self._imu_measured[:] = False
        self._imu_gap[:] = False
        self._orientation, self._covariance, self._fitted, self._fit_s = orientation, covariance, fitted, stamp_s
        if math.isnan(self._window_start_s):
            self._window_start_s = stamp_s
        if stamp_s - self._window_start_s < self.config.window_s:
            return found
        return found + self._verdict()

    def _track_mounts(
        self, stamp_s: float, imus: np.ndarray, segment_turns: np.ndarray, imu_turns: np.ndarray
    ) -> list[Realignment]:
        """Add the interval's turns (rotation vectors in the segment frame: ``segment_turns`` its markers',
        ``imu_turns`` the gyro's by the calibrated mount) of the IMUs ``imus`` whose own segment was fitted,
        both turns below ``_MAX_MOUNT_TURN_RAD``; at the end of a slip window, the IMUs found turned
        on their segments, over two windows in a row or clearly in this one (module docstring). Every
        IMU's pairs start afresh with the next window, a realigned one's in its rotated frame; a
        window that found a turn unconfirmed is held for the next."""
        room = self._pair_count[imus] < self._pairs.shape[1]
        imus, segment_turns, imu_turns = imus[room], segment_turns[room], imu_turns[room]
        if imus.size:
            self._pairs[imus, self._pair_count[imus], 0] = segment_turns
            self._pairs[imus, self._pair_count[imus], 1] = imu_turns
            self._pair_count[imus] += 1
        if math.isnan(self._mount_window_start_s):
            self._mount_window_start_s = stamp_s
        if stamp_s - self._mount_window_start_s < self.config.realign_window_s:
            return []
        found = []
        limit = math.radians(self.config.realign_deg)
        for imu in range(self._pair_count.size):
            count, held = int(self._pair_count[imu]), int(self._held_count[imu])
            self._held_count[imu] = 0
            if count < _MIN_MOUNT_PAIRS:
                continue
            pairs = self._pairs[imu, :count]
            turn = None
            if held:  # the previous window found a turn: both windows' pairs together
                both = np.concatenate([self._held[imu, :held], pairs])
                delta, before, after = mount_turn(both[:, 0], both[:, 1])
                if np.linalg.norm(delta) >= limit and after <= _MOUNT_EXPLAINS * before:
                    turn = delta, before, after
            if turn is None:
                delta, before, after = mount_turn(pairs[:, 0], pairs[:, 1])
                if np.linalg.norm(delta) < limit or after > _MOUNT_EXPLAINS * before:
                    continue
                if after > _MOUNT_EXPLAINS_AT_ONCE * before:  # to be confirmed by the next window
                    self._held[imu, :count] = pairs
                    self._held_count[imu] = count
                    continue
                turn = delta, before, after
            delta, before, after = turn
            mount = self._mount[imu]
            correction = mount.T @ rotation_exp(delta[None])[0] @ mount
            found.append(Realignment(imu, math.degrees(float(np.linalg.norm(delta))), correction, before, after))
        self._pair_count[:] = 0
        self._mount_window_start_s = math.nan
        return found

    def _track_alignment(
        self, stamp_s: float, imus: np.ndarray, segment_turns: np.ndarray, imu_turns: np.ndarray, weight: np.ndarray
    ) -> list[GyroAlignment]:
        """Add the interval's turns as :meth:`_track_mounts` does (the gyro's taken back to its
        calibrated frame), with the inverse covariance of the segment turn's error (``weight``); the
        gyros of a closed gyro alignment window whose axes are found turned beyond their estimate's
        noise from where they are (module docstring), one IMU fitted per call."""
        applied = rotation_exp(self._align_applied[imus])
        slot = self._align_next[imus]
        self._align_pairs[imus, slot, 0] = segment_turns
        self._align_pairs[imus, slot, 1] = np.einsum("kji,kj->ki", applied, imu_turns)  # exp(−[δ]×) v
        self._align_weights[imus, slot] = weight
        capacity = self._align_pairs.shape[1]
        self._align_next[imus] = (slot + 1) % capacity
        self._align_count[imus] = np.minimum(self._align_count[imus] + 1, capacity)
        self._align_fresh[imus] += 1
        if math.isnan(self._align_window_start_s):
            self._align_window_start_s = stamp_s
        if stamp_s - self._align_window_start_s >= self.config.gyro_align_window_s:
            # a closed window's IMUs are fitted one per fit that follows (0.3-0.6 ms each), the rest at once
            # when the next window closes
            pending, self._align_queue = self._align_queue, []
            for closed in np.flatnonzero(self._align_fresh >= _MIN_ALIGN_PAIRS).tolist():
                held = int(self._align_count[closed])
                self._align_queue.append(
                    (closed, self._align_pairs[closed, :held].copy(), self._align_weights[closed, :held].copy())
                )
            self._align_fresh[:] = 0
            self._align_window_start_s = math.nan
        else:
            pending, self._align_queue = self._align_queue[:1], self._align_queue[1:]
        found = []
        for queued, queued_pairs, queued_weights in pending:
            estimate = self._alignment(queued, queued_pairs, queued_weights)
            if estimate is not None:
                found.append(estimate)
        return found

    def _alignment(self, imu: int, pairs: np.ndarray, weights: np.ndarray) -> GyroAlignment | None:
        """One IMU's pairs: the weighted fit, refitted without outliers; the change from the turn applied
        so far, None unless significant."""
        delta, covariance, residual = weighted_turn(pairs[:, 0], pairs[:, 1], weights)
        kept = residual <= _ALIGN_OUTLIER_FACTOR * np.median(residual) + 1e-12
        if int(kept.sum()) < _MIN_ALIGN_PAIRS:
            return None
        if not kept.all():
            delta, covariance, _ = weighted_turn(pairs[kept, 0], pairs[kept, 1], weights[kept])
        applied = self._align_applied[imu]
        change = delta - applied
        if float(change @ np.linalg.solve(covariance, change)) < _ALIGN_SIGNIFICANT_CHI2:
            return None
        target = applied + self.config.gyro_align_gain * change
        angle = float(np.linalg.norm(target))
        limit = math.radians(self.config.gyro_align_max_deg)
        clamped = angle > limit
        if clamped:
            target *= limit / angle
        mount = self._mount[imu]
        turn = rotation_exp(np.stack([target, -applied]))
        correction = mount.T @ turn[0] @ turn[1] @ mount  # exp([target]×) exp(−[applied]×), IMU frame
        self._align_applied[imu] = target
        return GyroAlignment(imu, math.degrees(min(angle, limit)), correction, clamped)

    def _fit(self, indices: np.ndarray, positions_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(S, 3, 3) orientation of each IMU segment from its visible markers (weighted Kabsch), the
        covariance ``σ² J⁻¹`` of its error (segment frame, σ not below ``_FIT_NOISE_FLOOR_M``), and
        whether it is fitted (at least 3 markers, RMS residual within max_fit_rms_m)."""
        world = np.full((self._marker_count + 1, 3), np.nan)  # the last row: padding
        world[indices] = positions_m
        measured = world[self._marker]  # (S, M, 3)
        weight = np.isfinite(measured).all(axis=2).astype(float)
        measured = np.nan_to_num(measured)
        total = np.maximum(weight.sum(axis=1), 1.0)[:, None]
        local_centre = np.einsum("sm,smi->si", weight, self._local) / total
        world_centre = np.einsum("sm,smi->si", weight, measured) / total
        local = (self._local - local_centre[:, None]) * weight[..., None]
        cross = np.einsum("smi,smj->sij", local, measured - world_centre[:, None])
        u, _, vt = np.linalg.svd(cross)
        sign = np.sign(np.linalg.det(np.einsum("sji,skj->sik", vt, u)))
        vt[:, 2] *= sign[:, None]
        rotation = np.einsum("sji,skj->sik", vt, u)  # V Uᵀ: local → world
        residual = np.einsum("sij,smj->smi", rotation, self._local - local_centre[:, None]) - (
            measured - world_centre[:, None]
        )
        squared = np.einsum("sm,smi,smi->s", weight, residual, residual)
        rms = np.sqrt(squared / total[:, 0])
        count = weight.sum(axis=1)
        variance = squared / np.maximum(3.0 * count - 6.0, 1.0)  # σ² per coordinate (6 pose dof fitted)
        # J = Σ (|r|² I − r rᵀ) over the (weighted, centred) markers; the fit's covariance σ² J⁻¹
        information = rotation_information(local)
        usable = (count >= 3.0) & (np.linalg.det(information) > 1e-12)  # not collinear
        turn_noise_rad_s = np.full(len(count), np.inf)
        inverse_trace = np.trace(np.linalg.inv(information[usable]), axis1=1, axis2=2)
        turn_noise_rad_s[usable] = np.sqrt(2.0 * variance[usable] * inverse_trace) / self.config.interval_s
        quiet = turn_noise_rad_s <= 0.5 * self.config.min_error_rad_s
        covariance = np.tile(np.eye(3), (len(count), 1, 1))  # where unusable: never fitted, never weighed
        floor = np.maximum(variance[usable], _FIT_NOISE_FLOOR_M**2)
        covariance[usable] = floor[:, None, None] * np.linalg.inv(information[usable])
        return rotation, covariance, (count >= 3.0) & (rms <= self.config.max_fit_rms_m) & quiet

    def _verdict(self) -> list[Disagreement]:
        """The IMUs the window's angle errors report, then the swapped pairs its direction errors
        report (each of the two matching the other's segment, in the other's frame: a one-sided
        direction mismatch is a mount off more than mount_tolerance_deg, not a swap)."""
        found: list[Disagreement] = []
        reported, best, own, matching = self._disagreeing(self._error)
        found += [
            Disagreement(int(i), int(best[i]), float(own[i]), float(matching[i])) for i in np.flatnonzero(reported)
        ]
        swapped, best, own, matching = self._disagreeing(self._direction_error)
        swapped &= swapped[best] & (best[best] == np.arange(best.size)) & ~reported
        found += [
            Disagreement(int(i), int(best[i]), float(own[i]), float(matching[i]), direction=True)
            for i in np.flatnonzero(swapped)
        ]
        self._error[:] = 0.0
        self._direction_error[:] = 0.0
        self._samples[:] = 0.0
        self._window_start_s = math.nan
        return found

    def _disagreeing(self, errors: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per IMU: whether its mean error against its own segment exceeds min_error_rad_s and
        ratio × that against another IMU's segment, the IMU whose segment it matches best, and
        the two mean errors (errors: the window's sums per IMU × IMU)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(self._samples > 0.0, errors / self._samples, np.inf)
        own = np.diag(mean).copy()
        np.fill_diagonal(mean, np.inf)
        best = mean.argmin(axis=1)
        best_error = mean[np.arange(best.size), best]
        cfg = self.config
        return np.isfinite(own) & (own > cfg.min_error_rad_s) & (own > cfg.ratio * best_error), best, own, best_error
