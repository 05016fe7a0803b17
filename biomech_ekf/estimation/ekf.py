"""The extended Kalman filter over ``x = [z, ż, z̈]`` with marker, gyroscope and accelerometer updates.

Prediction: :class:`~biomech_ekf.estimation.plant.ConstantAccelerationPlant` (white jerk), with
two additions that keep the plant honest on motion nobody tuned it for (and a matched marker
noise, :meth:`MotionEKF._match_marker_noise`, for cameras better or worse than the configured std; opt-in,
``imu_noise_gain``, a matched noise per IMU and sensor kind, :meth:`MotionEKF._match_imu_noise`):

* **adaptive process noise per coordinate** (covariance matching, Mehra 1972): after an update
  with correction ``Δx = K ν`` the filter expects ``E[Δx_j²] = P⁻_jj − P⁺_jj`` for every state
  component. The ratio ``r_j = Δx_j² / (P⁻_jj − P⁺_jj)`` (χ²(1), mean 1 when consistent) is
  averaged per coordinate (exponential window of ``1/adaptation_gain`` updates). While the
  average exceeds 2 the coordinate's jerk density grows ×1.25 per update (up to
  ``adaptive_process_noise_max`` × the configured value); below 1 it decays ÷1.03 back to it.
  The Kalman gain attributes each innovation to the coordinates that explain it, so a fast foot
  raises the ankle's and knee's noise, not the trunk's. A coordinate of a segment with an IMU in
  use (:attr:`MotionEKF.imu_coordinates`) grows only up to ``adaptive_process_noise_max_imu``:
  its gyro measures the rates the plant would otherwise lag on, and markers that disagree with
  the rigid model (skin artefact) would raise the density without bound and put that noise
  into z̈ (the mismatch bench). The smoothed pass of ``replay --smooth`` adapts only those IMU
  coordinates, above its own ratio, up to the causal ceiling (pipeline/smoothing.py,
  ``adaptive_imu_only``, ``adaptive_grow_ratio``, ``adaptive_ceiling_weights``);
* **bounded extrapolation**: a coordinate that no update has informed (neither its position nor
  its velocity block, see :meth:`MotionEKF._track_information`) for ``unobserved_after_s`` has its
  velocity and acceleration decay with a time constant τ (an integrated Ornstein–Uhlenbeck /
  Singer plant, F ← D F with ``D = diag(1, e^{−dt/τ}, e^{−dt/τ})``), so a segment whose markers
  vanish stays near its last pose instead of flying away: τ = ``unobserved_decay_motion_ratio`` ×
  σ(ż)/σ(z̈) of the coordinate's motion before the gap, shorter for faster motion
  (:meth:`MotionEKF._decay_time_constants`); a joint whose motion oscillated follows a damped
  oscillator about its mean pose instead (:meth:`MotionEKF._oscillate`).

Marker update (markers depend on z only, ``H = [H_z, 0, 0]``), with diagonal ``R`` and
``C = P[:, :n]``, by the Woodbury / push-through identity every matrix stays n×n::

    Λ = H_zᵀ R⁻¹ H_z,   b = H_zᵀ R⁻¹ y,   M = I + Λ P_zz
    x⁺ = x + C M⁻¹ b,   P⁺ = P − C M⁻¹ Λ Cᵀ

IMU update (gyros depend on z, ż; accelerometers on z, ż, z̈): the standard form with
``S = H P Hᵀ + R`` of size 3 or 6 per IMU in the update.

Robust weighting instead of hard rejection (Huber's M-estimator on the Mahalanobis norm,
Karlgaard & Schaub 2007): a measurement whose normalised innovation squared ``ν = yᵀ S_i⁻¹ y``
exceeds its χ² threshold ``c`` keeps the weight ``w = √(c/ν)`` (its noise variance divided by
w), so a fast but true sample still pulls the estimate. Without IMUs the marker threshold grows
with a robust scale of the frame's ν (their lower quartile against χ²(3)'s,
``gate_marker_robust_scale``), so markers that all fit worse than configured (skin artefact) are
not down-weighted for it. Only true outliers are rejected:

* a marker beyond the threshold *and* ``outlier_ratio`` × the median ν of the visible markers on
  its own segment (a swapped or ghost marker among good ones; a whole segment that moved faster
  than predicted is not an outlier). A marker rejected ``relock_frames`` frames in a row is
  accepted again;
* an IMU sample beyond ``imu_spike_ratio`` × the threshold whose previous sample was within it (an
  isolated spike); a second one in a row is real motion and is weighted, not rejected, and so is a
  first one nearer the threshold: most runs beyond it on real motion start there (BROAD 15: 1719 of
  52 554 samples were rejected as spikes with a ratio of 1, their median ν 1.34 × the threshold; 7
  with 10);
* a gyro sample at or above ``gyro_range_rad_s`` (saturated; 0 = range unknown).

Joint limits are soft: a coordinate past its URDF limit gets the pseudo-measurement
``z_j = limit`` with std ``joint_limit_std`` (Simon 2010), which stops an unobserved coordinate
from drifting through the limit but costs an observed one almost nothing (its markers weigh
~100× more), so a subject 20° past a limit is tracked, and no marker is ever gated because the
estimate was clamped. The coordinates of a chain in a moved Euler chart (root_chart.py: the root,
and a 3-DOF joint built as three revolutes) are Euler angles relative to a reference rotation,
not the URDF's: its limits apply only while that reference is the identity.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import lapack

from biomech_ekf.estimation.kernels import (
    add_diagonal_blocks,
    block_nis,
    marker_innovation_covariances,
    subtract_symmetrised,
)
from biomech_ekf.estimation.plant import ConstantAccelerationPlant, jerk_noise_block
from biomech_ekf.estimation.root_chart import ChartSet, ChartState, EulerChart
from biomech_ekf.model.body_model import (
    GROUP_JOINT,
    GROUP_ROOT_ROTATION,
    GROUP_ROOT_TRANSLATION,
    BodyModel,
)
from biomech_ekf.observation.measurement_model import MeasurementModel

if TYPE_CHECKING:
    from biomech_ekf.estimation.smoother import FilterObserver

#: Per-update factors of the adaptive jerk densities (see the module docstring).
_ADAPT_UP, _ADAPT_DOWN = 1.25, 1.03
_GROW_RATIO = 2.0  # the averaged consistency ratio above which a jerk density grows
#: A state component counts as informed by an update that removes this fraction of the variance
#: it gained since it was last informed.
_INFORMED_FRACTION = 0.1
#: Lower quartile of χ²(3): that of the ν of markers whose noise is as configured.
_CHI2_3_QUARTILE = 1.2125
#: Fewest visible markers whose lower quartile ν is a scale estimate (a 4-marker body is not).
_ROBUST_SCALE_MIN_MARKERS = 8
#: Longest time between two marker frames whose post-fit residuals are differenced (_match_marker_noise):
#: skin artefact moves a marker by a fraction of a millimetre in it (a mocap at 20 Hz or faster).
POST_FIT_DIFFERENCE_MAX_S = 0.05
#: ``gate_marker_robust_scale``: while no IMU is in use (markers variant), with IMUs too, never.
ROBUST_SCALE_MODES = ("markers_only", "always", "off")


@dataclass
class FilterConfig:
    """Every tunable of the filter; units in the names. Documented in config/fusion.yaml."""

    marker_std_m: float = 0.002
    gyro_std_rad_s: float = 0.01
    accel_std_m_s2: float = 0.15
    accel_relative_std: float = 0.02  # accelerometer std per m/s² of its non-gravity specific force (0 = off)
    marker_std_overrides_m: dict[str, float] = field(default_factory=dict)
    gyro_std_overrides_rad_s: dict[str, float] = field(default_factory=dict)
    accel_std_overrides_m_s2: dict[str, float] = field(default_factory=dict)
    use_message_covariance: bool = True
    jerk_psd_root_translation: float = 3.0e1  # (m/s³)²/Hz
    jerk_psd_root_rotation: float = 3.0e2  # (rad/s³)²/Hz
    jerk_psd_joint: float = 1.0e3  # (rad/s³)²/Hz, or (m/s³)²/Hz for prismatic joints
    adaptive_process_noise_max: float = 1.0e4  # largest adaptive factor on a jerk density (1 = off)
    adaptive_process_noise_max_imu: float = 30.0  # the same for a coordinate whose segment carries an IMU in use
    adaptation_gain: float = 0.1  # weight of one update in the averaged consistency ratio
    marker_noise_gain: float = 0.02  # weight of one frame in the matched marker variance (0 = fixed)
    marker_noise_scale_min: float = 0.1  # smallest factor on the configured marker variances
    marker_noise_scale_max: float = 25.0  # largest factor on them (std × 5)
    imu_noise_gain: float = 0.0  # weight of one sample in each IMU's matched gyro / accel variance (0 = fixed)
    imu_noise_scale_min: float = 1.0  # smallest factor on an IMU's configured (or message) variances
    imu_noise_scale_max: float = 100.0  # largest factor on them
    unobserved_after_s: float = 0.02  # no update informed a coordinate for this long: unobserved (> marker period)
    unobserved_decay_s: float = 0.05  # time constant of ż, z̈ decaying toward 0 while unobserved (no motion seen yet)
    unobserved_decay_motion_ratio: float = 0.4  # > 0: that time constant is this × σ(ż)/σ(z̈) of the observed motion
    unobserved_decay_max_s: float = 0.3  # the longest such time constant
    unobserved_motion_window_s: float = 1.0  # σ(ż), σ(z̈): running over this window while observed
    unobserved_oscillator_damping: float = 0.7  # ζ of an unobserved swinging coordinate's oscillator (0: off)
    joint_limit_std: float = 0.05  # rad or m: std of the soft-limit pseudo-measurement (0 = no limits)
    joint_limit_margin_rad: float = 0.5  # beyond a limit by more than this (~29°), pulled back even if observed
    posture_prior_std_rad: float = 1.0  # each marker update's weak prior on neutral joint angles (0 = none)
    gate_chi2_marker: float = 16.27  # χ²(3) at 99.9 %: above it a marker is down-weighted
    gate_marker_robust_scale: str = "markers_only"  # threshold × the frame's ν scale: markers_only|always|off
    gate_chi2_imu: float = 22.46  # χ²(6) at 99.9 %: one IMU sample with accelerometer
    gate_chi2_gyro: float = 16.27  # χ²(3) at 99.9 %: one gyro-only IMU sample (gyro variant)
    imu_spike_ratio: float = 10.0  # the first IMU sample out of the gate is a spike (rejected) above this × it
    outlier_ratio: float = 25.0  # a marker above the gate and this × its segment's median NIS is rejected
    gyro_range_rad_s: float = 0.0  # gyro samples at or above this magnitude are saturated (0 = unknown)
    relock_frames: int = 20  # a marker rejected this many frames in a row is accepted again
    gate_open_above_m: float = 0.05  # markers predicted with a larger std are never rejected
    marker_iterations: int = 6  # iterated EKF: relinearise while the correction is large
    marker_iteration_tolerance: float = 0.02  # rad or m: below this the linearisation error is < 0.1 mm at 0.5 m
    initial_velocity_std: float = 1.0  # rad/s or m/s
    initial_acceleration_std: float = 10.0  # rad/s² or m/s²
    initial_position_std: float = 0.05  # rad or m, around the IK solution
    root_chart_threshold_deg: float = 30.0  # re-centre the root chart past this angle (root_chart.py); 0 = none
    joint_chart_threshold_deg: float = 60.0  # the same for every 3-DOF joint built as an Euler chain; 0 = none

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
    """State, covariance, filter time and every adaptive quantity at one instant."""

    x: np.ndarray
    P: np.ndarray
    time_s: float | None
    gated_streak: np.ndarray
    imu_gated_streak: np.ndarray
    process_noise_scale: np.ndarray
    consistency: np.ndarray
    informed_s: np.ndarray
    informed_variance: np.ndarray
    chart: ChartState | None = None  # the root chart's R_ref and last output (root_chart.py)
    marker_noise_scale: float = 1.0
    joint_charts: dict[str, ChartState] | None = None  # the joint charts' (by chart name)
    imu_noise_scale: np.ndarray | None = None  # (IMUs, 2): matched factor on gyro, accel variances
    motion: np.ndarray | None = None  # (3, n): E[ż²], E[z̈²] while observed, their averaging weight
    marker_update_s: float | None = None  # the last update that used a marker (filter time)


@dataclass
class UpdateReport:
    """What one update did: used, down-weighted and rejected measurements, and the NIS of each."""

    used: int = 0
    gated: list[int] = field(default_factory=list)  # indices (markers or IMUs) rejected as outliers
    downweighted: int = 0  # used with a Huber weight < 1
    saturated: int = 0  # gyro samples at the sensor's range, rejected
    swapped: int = 0  # of the gated markers: in a pair each at the other's predicted place (labels swapped)
    nis: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rejected_numerics: bool = False
    limited: int = 0  # soft joint-limit pseudo-measurements applied
    gate_scale: float = 1.0  # markers: the factor on gate_chi2_marker (gate_marker_robust_scale)


class MotionEKF:
    """State, covariance and the predict / update steps. Knows nothing of ROS or time sources."""

    def __init__(
        self, model: BodyModel, config: FilterConfig, measurement_model: MeasurementModel | None = None
    ) -> None:
        if not 0.0 <= config.unobserved_oscillator_damping < 1.0:
            raise ValueError(
                f"unobserved_oscillator_damping = {config.unobserved_oscillator_damping}: a damping ratio in [0, 1)"
            )
        if not 0.0 < config.marker_noise_scale_min <= 1.0 <= config.marker_noise_scale_max:
            raise ValueError(
                f"marker noise matching: min_scale {config.marker_noise_scale_min} and max_scale "
                f"{config.marker_noise_scale_max} must bracket 1 (0 < min <= 1 <= max)"
            )
        self.model = model
        self.config = config
        self.n = model.n
        # Unobserved oscillating joints follow _oscillate. A smoother switches it off: its RTS pass
        # knows the plant's transition D F only (pipeline/smoothing.py).
        self.oscillator = config.unobserved_oscillator_damping > 0.0
        # A Pinocchio model copy of the filter's own: its charts move joint placements.
        self.measurement_model = measurement_model or MeasurementModel(model, pin_model=EulerChart.model_copy(model))
        self.charts = ChartSet.build(
            model, self.measurement_model.pin_model, config.root_chart_threshold_deg, config.joint_chart_threshold_deg
        )
        self.chart = self.charts.root  # the root's chart (None: none)
        self.recentred_chart: EulerChart | None = None  # the chart of the last re-centring (observer)
        self._base_jerk_psd = config.jerk_psd(model)
        self.plant = ConstantAccelerationPlant(self._base_jerk_psd)
        self.x = np.zeros(3 * self.n)
        self.P = np.eye(3 * self.n)
        self.time_s: float | None = None
        self._gated_streak = np.zeros(len(model.markers), dtype=int)
        self._imu_gated_streak = np.zeros(len(model.imus), dtype=int)
        self._lower, self._upper = model.lower_limits, model.upper_limits
        # The posture prior of every marker update (see update_markers): neutral joint angles (0,
        # within the limits), a weak pull that only coordinates the markers cannot fix feel.
        self._diagonal = np.arange(self.n)
        self._posture = np.clip(model.neutral_z(), self._lower, self._upper)
        joints = np.array([g == GROUP_JOINT for g in model.coordinate_groups])
        self._joints = joints  # the oscillator's coordinates (_oscillate): not the root's world pose
        std = config.posture_prior_std_rad
        self._posture_weight = np.where(joints, 1.0 / (std * std), 0.0) if std > 0.0 and joints.any() else None
        segment_ids = {name: k for k, name in enumerate(sorted({m.segment for m in model.markers}))}
        self._marker_segment = np.array([segment_ids[m.segment] for m in model.markers], dtype=int)
        # The smoothed pass (pipeline/smoothing.py): a coordinate of a segment none of whose markers
        # the last marker update used keeps an adaptive process noise up to this factor.
        self._unseen_max = float(getattr(config, "unseen_process_noise_max", 1.0))
        self._unseen = np.zeros(self.n, dtype=bool)
        if self._unseen_max > 1.0:
            self._segment_columns = [self._unseen_columns(model, name) for name in segment_ids]
        if config.gate_marker_robust_scale not in ROBUST_SCALE_MODES:
            modes = ", ".join(ROBUST_SCALE_MODES)
            raise ValueError(f"gate_marker_robust_scale '{config.gate_marker_robust_scale}': use one of {modes}")
        self.imu_coordinates = np.zeros(self.n, dtype=bool)  # sets the adaptive ceilings too
        self._reset_adaptation()
        # Told of every transition the filter makes (the RTS smoother's recorder, smoother.py).
        self.observer: FilterObserver | None = None
        # time → every coordinate's unobserved_decay_s at that time (None: the config's, for all)
        self.gap_decay_s: Callable[[float], np.ndarray] | None = None

    @property
    def imu_coordinates(self) -> np.ndarray:
        """(n,) bool: the coordinates of the segments whose IMUs the filter uses (the pipeline sets
        it); their adaptive ceiling is ``adaptive_process_noise_max_imu``."""
        return self._imu_coordinates

    @imu_coordinates.setter
    def imu_coordinates(self, mask: np.ndarray) -> None:
        cfg = self.config
        self._imu_coordinates = np.asarray(mask, dtype=bool)
        imu_ceiling = min(cfg.adaptive_process_noise_max, cfg.adaptive_process_noise_max_imu)
        # the smoothed pass (pipeline/smoothing.py): maybe only where an IMU is in use, and up to
        # the causal filter's ceiling in absolute terms (its densities are a fraction of the causal's)
        other_ceiling = 1.0 if getattr(cfg, "adaptive_imu_only", False) else cfg.adaptive_process_noise_max
        ceiling = np.where(self._imu_coordinates, imu_ceiling, other_ceiling)
        weights = getattr(cfg, "adaptive_ceiling_weights", None)
        if weights is not None:
            ceiling = np.where(ceiling > 1.0, ceiling * np.asarray(weights, dtype=float), ceiling)
        self._adaptive_ceiling = ceiling
        # the averaged ratio above which a density grows: 2, or the smoothed pass's own where it adapts
        # (the IMU coordinates, or every coordinate); an unseen segment without an IMU grows above 2
        own = getattr(cfg, "adaptive_grow_ratio", None) or _GROW_RATIO
        adapting = self._imu_coordinates | (not getattr(cfg, "adaptive_imu_only", False))
        self._grow_ratio = np.where(adapting, own, _GROW_RATIO)

    @staticmethod
    def _unseen_columns(model: BodyModel, segment: str) -> np.ndarray:
        """The coordinates a segment's markers fix beyond its parent's: its own joint's and its
        child segments' joints' (without the segment's markers, the children's markers see both
        through one chain)."""
        pm = model.pin_model
        own = model.segment_coordinates(segment)
        joint = pm.frames[model.segments[segment]].parentJoint
        columns = set(own)
        for other in model.segments:
            chain = model.segment_coordinates(other)
            if not chain or other == segment:
                continue
            first = next(j for j in range(1, pm.njoints) if pm.joints[j].idx_v == chain[0])
            if pm.parents[first] == joint:
                columns.update(chain)
        return np.array(sorted(columns), dtype=int)

    def _reset_adaptation(self) -> None:
        n = self.n
        self.process_noise_scale = np.ones(n)  # adaptive factor on each jerk density
        self.marker_noise_scale = 1.0  # matched factor on the marker variances
        self._forget_post_fit()
        self.imu_noise_scale = np.ones((len(self.model.imus), 2))  # per IMU: gyro, accel (_match_imu_noise)
        self._consistency = np.ones(n)  # per coordinate: the averaged r_j (see the module docstring)
        self._informed_s = np.zeros(n)  # time since coordinate j was last informed by an update
        self._marker_update_s: float | None = None  # the last update that used a marker (filter time)
        self._informed_variance = np.zeros(2 * n)  # var(z_j), var(ż_j) after that update
        self.plant.jerk_psd = self._base_jerk_psd.copy()
        window = getattr(self.config, "stationary_gap_window_s", 0.0)
        # per coordinate: mean squares of ż and z̈ while observed, the averaging weight so far
        # (the smoothed pass's stationary gaps, the decay time constants of the motion)
        tracked = window > 0.0 or self.config.unobserved_decay_motion_ratio > 0.0
        # rows: E[ż²], E[z̈²], the averaging weight, E[z], E[ż] (the oscillator's centre and drift)
        self._motion = np.zeros((5, n)) if tracked else None

    @property
    def initialised(self) -> bool:
        return self.time_s is not None

    @property
    def unobserved(self) -> np.ndarray:
        """Coordinates no update has informed for ``unobserved_after_s`` (their ż, z̈ decay)."""
        return self._informed_s > self.config.unobserved_after_s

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
        self._marker_update_s = self.time_s  # initialised from markers
        self.charts.reset(published_z=z)  # z is in the model's convention: every R_ref = identity
        self._gated_streak[:] = 0
        self._imu_gated_streak[:] = 0
        self._reset_adaptation()
        self._informed_variance[:] = (std * std)[: 2 * n]
        if self.observer is not None:
            self.observer.on_initialise(self)

    def reset(self) -> None:
        """Forget the state: the next initialisation starts afresh."""
        self.time_s = None
        self.charts.reset()  # the IK that initialises runs with every R_ref = identity
        if self.observer is not None:
            self.observer.on_reset(self)

    def snapshot(self) -> FilterSnapshot:
        """Everything a later :meth:`restore` needs to continue from here."""
        return FilterSnapshot(
            self.x.copy(),
            self.P.copy(),
            self.time_s,
            self._gated_streak.copy(),
            self._imu_gated_streak.copy(),
            self.process_noise_scale.copy(),
            self._consistency.copy(),
            self._informed_s.copy(),
            self._informed_variance.copy(),
            None if self.chart is None else self.chart.state(),
            self.marker_noise_scale,
            joint_charts={c.name: c.state() for c in self.charts.joints},
            imu_noise_scale=self.imu_noise_scale.copy(),
            motion=None if self._motion is None else self._motion.copy(),
            marker_update_s=self._marker_update_s,
        )

    def restore(self, snapshot: FilterSnapshot) -> None:
        """Continue from a snapshot (smooth_lagged_data re-filters from one)."""
        self._forget_post_fit()
        self.x, self.P, self.time_s = snapshot.x.copy(), snapshot.P.copy(), snapshot.time_s
        self._gated_streak[:] = snapshot.gated_streak
        self._imu_gated_streak[:] = snapshot.imu_gated_streak
        self.process_noise_scale = snapshot.process_noise_scale.copy()
        self._consistency = snapshot.consistency.copy()
        self._informed_s = snapshot.informed_s.copy()
        self._informed_variance = snapshot.informed_variance.copy()
        self.marker_noise_scale = snapshot.marker_noise_scale
        self._marker_update_s = snapshot.marker_update_s
        if snapshot.imu_noise_scale is not None and snapshot.imu_noise_scale.shape == self.imu_noise_scale.shape:
            self.imu_noise_scale = snapshot.imu_noise_scale.copy()
        if snapshot.motion is not None and self._motion is not None and snapshot.motion.shape == self._motion.shape:
            self._motion = snapshot.motion.copy()
        self.plant.jerk_psd = self._base_jerk_psd * self.process_noise_scale
        states = dict(snapshot.joint_charts or {})
        if self.chart is not None and snapshot.chart is not None:
            states[self.chart.name] = snapshot.chart
        self.charts.set_state(states)
        if self.observer is not None:
            self.observer.on_restore(self)

    def _recentre(self) -> None:
        """Move a chart's reference to the current orientation of its chain once its middle
        angle grows (root_chart.py): every pose, angular velocity and acceleration is unchanged."""
        for chart in self.charts.due(self.x):
            before = self.x, self.P
            self.x, self.P = chart.recentre(self.x, self.P)
            self.recentred_chart = chart
            if self.observer is not None:  # x ← g(x), P ← G P Gᵀ: a transition of its own
                self.observer.on_recentre(self, *before)

    # ------------------------------------------------------------------ predict
    def predict(self, time_s: float) -> None:
        """Propagate state and covariance to ``time_s`` (must not be before the filter time)."""
        if self.time_s is None:
            raise RuntimeError("predict before initialise")
        dt = float(time_s) - self.time_s
        if dt < 0.0:
            raise ValueError(f"measurement at {time_s:.6f} s is {-dt:.6f} s older than the filter time")
        if dt > 0.0:
            x = self.plant.predict_state(self.x, dt)
            gap_weights = getattr(self.config, "marker_gap_jerk_weights", None)
            if gap_weights is not None and self._in_marker_gap(float(time_s)):
                # the smoothed pass in a total marker gap: the IMUs alone, on the causal densities (smoothing.py)
                densities = self.plant.jerk_psd
                self.plant.jerk_psd = densities * np.asarray(gap_weights, dtype=float)
                P = self.plant.predict_covariance(self.P, dt)
                self.plant.jerk_psd = densities
            else:
                P = self.plant.predict_covariance(self.P, dt)
            unobserved = self.unobserved
            decay = None
            if unobserved.any():
                # F ← D F, D = diag(1, e^{−dt/τ}, e^{−dt/τ}) on the unobserved coordinates.
                decay = np.ones(3 * self.n)
                # τ per unobserved coordinate: of its motion, or per gap (the smoothed pass, pipeline/smoothing.py)
                tau = self._decay_time_constants(float(time_s), unobserved)
                factor = np.exp(-dt / tau)
                decay[self.n :][np.tile(unobserved, 2)] = np.tile(factor, 2)
                x = x * decay
                P = P * np.outer(decay, decay)
                if self.gap_decay_s is not None and self._motion is not None:
                    # the long gaps (a shorter decay than the configured): a stationary model (_stationary_gap)
                    stationary = tau < self.config.unobserved_decay_s
                    if stationary.any():
                        x, P = self._stationary_gap(x, P, dt, unobserved, stationary, decay)
                if self.oscillator and self._motion is not None:
                    x, P = self._oscillate(self.x, self.P, x, P, dt, unobserved, decay)
            if self._motion is not None:
                self._observe_motion(dt, None if decay is None else ~unobserved)
            if self.observer is not None:  # x⁻ = D F x, P⁻ = D (F P Fᵀ + Q) D, before any re-centring
                self.observer.on_predict(self, float(time_s), dt, decay, x, P)
            self.x, self.P = x, P
            self._recentre()
            self._informed_s += dt
            self.time_s = float(time_s)

    def _in_marker_gap(self, time_s: float) -> bool:
        """No update has used a marker for longer than :data:`_MARKER_GAP_S` before ``time_s``."""
        return self._marker_update_s is not None and time_s - self._marker_update_s > _MARKER_GAP_S

    def _oscillate(
        self,
        prior_x: np.ndarray,
        prior_P: np.ndarray,
        x: np.ndarray,
        P: np.ndarray,
        dt: float,
        unobserved: np.ndarray,
        decay: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """An unobserved joint coordinate whose observed motion oscillated (its mean velocity below
        ``_DRIFT_RATIO`` × its RMS velocity, at 0.3–8 Hz) follows a damped oscillator about the mean
        pose of that motion, a stationary second-order Gauss–Markov process (Singer 1970; Bar-Shalom et al. 2001,
        section 8.2), instead of the decayed white jerk:

            (z − μ)'' = −ω² (z − μ) − 2ζω ż + w,    ω² = E[z̈²] / E[ż²],  ζ = ``unobserved_oscillator_damping``,

        with w white, of the density that makes the stationary variances the motion's
        (``var ż = E[ż²] − E[ż]²``, ``var z = var ż / ω²``). Over dt the state (z − μ, ż) goes by
        Φ = e^{A dt}, ``A = [[0, 1], [−ω², −2ζω]]``, and ``Q = Σ − Φ Σ Φᵀ``; z̈ is the model's mean
        ``−ω² (z − μ) − 2ζω ż``, with the variance E[z̈²], uncorrelated. Where the data stop, the
        coordinate continues its swing for about a period, then settles at the mean pose (not the
        last one): on the truth of the simulated gait's forearm the prediction's error over 1 s gaps
        is half of holding the last pose's (docs/benchmarks.md, section 6e). Joints only: a joint
        angle swings about a posture, the root's world pose walks and turns (a hand-held object's
        root, whose gaps the oscillator bridged better, cost BROAD's real box more after them and,
        with accelerometers, the root translation's figures: section 6e). ``x``, ``P``: the
        plant's prediction of the others; their rows and columns of these coordinates are replaced
        (``G P Gᵀ`` with G the plant's transition but for the oscillators' rows)."""
        zeta = self.config.unobserved_oscillator_damping
        n, motion = self.n, self._motion
        assert motion is not None
        mean_v2, mean_a2, weight, centre, drift = motion
        candidates = np.flatnonzero(unobserved & self._joints)
        seen = (weight[candidates] > 0.0) & (mean_v2[candidates] > 0.0) & (mean_a2[candidates] > 0.0)
        candidates = candidates[seen]
        omega = np.sqrt(mean_a2[candidates] / mean_v2[candidates])
        oscillating = np.abs(drift[candidates]) < _DRIFT_RATIO * np.sqrt(mean_v2[candidates])
        oscillating &= (omega >= 2.0 * np.pi * _OSCILLATION_HZ[0]) & (omega <= 2.0 * np.pi * _OSCILLATION_HZ[1])
        js, omega = candidates[oscillating], omega[oscillating]
        if js.size == 0:
            return x, P
        var_v = np.maximum(mean_v2[js] - drift[js] ** 2, 0.0)
        mu = centre[js]
        damped = omega * np.sqrt(1.0 - zeta * zeta)
        envelope = np.exp(-zeta * omega * dt)
        cos, sin = np.cos(damped * dt), np.sin(damped * dt)
        phi = np.empty((js.size, 2, 2))
        phi[:, 0, 0] = envelope * (cos + zeta * omega / damped * sin)
        phi[:, 0, 1] = envelope * sin / damped
        phi[:, 1, 0] = -omega * omega * envelope * sin / damped
        phi[:, 1, 1] = envelope * (cos - zeta * omega / damped * sin)
        rows = np.stack([js, n + js, 2 * n + js], axis=1)  # (k, 3)
        # the mean: (z − μ, ż)⁻ = Φ (z − μ, ż), z̈⁻ = −ω² (z − μ)⁻ − 2ζω ż⁻
        predicted = np.einsum("kab,kb->ka", phi, np.stack([prior_x[js] - mu, prior_x[n + js]], axis=1))
        x = x.copy()
        x[js], x[n + js] = mu + predicted[:, 0], predicted[:, 1]
        x[2 * n + js] = -omega * omega * predicted[:, 0] - 2.0 * zeta * omega * predicted[:, 1]
        # the covariance: G, the oscillators' rows of the transition on (z_j, ż_j), is Φ with a zero
        # row for z̈, whose variance is its own stationary one, uncorrelated (the model's z̈ is a mean,
        # not a certainty: tied to z, a large correction of z on the markers' return would move z̈
        # by −ω² times it). G P from the prior's rows z_j, ż_j; then (G (G P)ᵀ)ᵀ: the plant's
        # transition on the columns (D F), the oscillators' rows again.
        G = np.zeros((js.size, 3, 2))
        G[:, :2] = phi
        GP = np.einsum("kab,kbm->kam", G, np.stack([prior_P[js], prior_P[n + js]], axis=1)).reshape(-1, 3 * n)
        columns = np.ascontiguousarray(GP.T)  # (3n, 3k)
        transformed = self.plant.predict_state(columns, dt) * decay[:, None]
        transformed[rows.ravel()] = np.einsum(
            "kab,kbm->kam", G, np.stack([columns[js], columns[n + js]], axis=1)
        ).reshape(-1, 3 * js.size)
        P = P.copy()
        flat = rows.ravel()
        P[flat, :] = transformed.T
        P[:, flat] = transformed
        # Q: Σ − Φ Σ Φᵀ on (z, ż), Σ = diag(var ż / ω², var ż); E[z̈²] on z̈
        sigma = np.zeros((js.size, 2, 2))
        sigma[:, 0, 0], sigma[:, 1, 1] = var_v / (omega * omega), var_v
        Q3 = np.zeros((js.size, 3, 3))
        Q3[:, :2, :2] = sigma - phi @ sigma @ phi.transpose(0, 2, 1)
        Q3[:, 2, 2] = mean_a2[js]
        P[rows[:, :, None], rows[:, None, :]] += Q3
        return x, P

    def _decay_time_constants(self, time_s: float, unobserved: np.ndarray) -> np.ndarray:
        """τ of each unobserved coordinate's rates decaying toward 0 (``D = e^{−dt/τ}``).

        The smoothed pass's schedule when it has one (per gap, pipeline/smoothing.py); else
        ``unobserved_decay_motion_ratio`` × σ(ż_j)/σ(z̈_j) of the coordinate's motion while it was
        observed (``1/ω`` for a motion at ω rad/s), within [``_DECAY_MIN_S``, ``unobserved_decay_max_s``];
        ``unobserved_decay_s`` before any motion was seen (or with the ratio 0). A fixed τ fits one
        speed: the decayed extrapolation travels ≈ ż τ + z̈ τ², which at 0.05 s took a rigid body
        tumbling at 9 rad/s (the stress motion at 4×, markers only, all markers lost) 40–47° from its
        last pose, 25–48 % further from the truth than holding that pose, while slower motion
        (1×) is bridged better with a longer memory (docs/benchmarks.md, section 6c, Stress C)."""
        cfg = self.config
        if self.gap_decay_s is not None:
            return np.asarray(self.gap_decay_s(time_s), dtype=float)[unobserved]
        tau = np.full(int(unobserved.sum()), cfg.unobserved_decay_s)
        if cfg.unobserved_decay_motion_ratio > 0.0 and self._motion is not None:
            mean_square = self._motion[:, unobserved]  # E[ż²], E[z̈²], averaging weight
            seen = (mean_square[2] > 0.0) & (mean_square[1] > 0.0)
            ratio = np.sqrt(mean_square[0, seen] / mean_square[1, seen])
            tau[seen] = np.clip(cfg.unobserved_decay_motion_ratio * ratio, _DECAY_MIN_S, cfg.unobserved_decay_max_s)
        return tau

    def _observe_motion(self, dt: float, observed: np.ndarray | None = None) -> None:
        """Running mean squares of the observed coordinates' ż and z̈ (from the posterior), over
        ``stationary_gap_window_s`` in the smoothed pass (the variances of their motion for
        :meth:`_stationary_gap`), else over ``unobserved_motion_window_s`` (their decay time
        constants, :meth:`_decay_time_constants`)."""
        n, motion = self.n, self._motion
        assert motion is not None
        columns = slice(None) if observed is None else observed
        window = getattr(self.config, "stationary_gap_window_s", 0.0) or self.config.unobserved_motion_window_s
        step = dt / window
        weight = np.minimum(motion[2, columns] + step, 1.0)  # a plain average until the window is full
        gain = step / weight
        motion[2, columns] = weight
        motion[0, columns] += gain * (self.x[n : 2 * n][columns] ** 2 - motion[0, columns])
        motion[1, columns] += gain * (self.x[2 * n :][columns] ** 2 - motion[1, columns])
        motion[3, columns] += gain * (self.x[:n][columns] - motion[3, columns])
        motion[4, columns] += gain * (self.x[n : 2 * n][columns] - motion[4, columns])

    def _stationary_gap(
        self,
        x: np.ndarray,
        P: np.ndarray,
        dt: float,
        unobserved: np.ndarray,
        stationary: np.ndarray,
        decay: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """A coordinate in a long gap (a decay time below ``unobserved_decay_s``, the smoothed pass's
        schedule) as a *stationary* process: its white-jerk noise ``D Q D`` is replaced by the
        variance its observed motion had, ``+ (1 − d²) E[ż²]`` and ``(1 − d²) E[z̈²]`` (running
        averages over ``stationary_gap_window_s`` while it was observed). A stationary Gauss–Markov
        model is time-reversible: the RTS smoother bridges the gap from both ends alike, and with a
        short memory its position is a random walk whose bridge is the straight line between the
        ends. (The decayed white jerk instead says the rates go to zero with certainty, and its
        stationary z̈ variance q τ / 2 — 12 rad/s² on the forearm — is no motion's: its bridge is a
        wide cubic excursion.)"""
        n, motion = self.n, self._motion
        assert motion is not None
        rows = np.flatnonzero(unobserved)[stationary]  # ``stationary``: of the unobserved coordinates
        factor = decay[n + rows]
        keep = 1.0 - factor * factor
        P = P.copy()
        # their white-jerk noise D Q D out (its stationary z̈ variance, q τ / 2, is no motion's):
        # the observed variances in instead
        d = np.ones((3, rows.size))
        d[1:] = factor
        q = self.plant.jerk_psd[rows]
        block = jerk_noise_block(dt)
        for a in range(3):
            for b in range(3):
                P[a * n + rows, b * n + rows] -= block[a, b] * d[a] * d[b] * q
        P[n + rows, n + rows] += keep * motion[0, rows]
        P[2 * n + rows, 2 * n + rows] += keep * motion[1, rows]
        return x, P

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
        mm.update_geometry(self.z)
        rows = mm.placed_row[marker_indices]
        predicted = mm.marker_positions()[rows]
        H = mm.marker_jacobian()[rows]  # (k, 3, n)
        innovation = positions_m - predicted
        variance = std_m * std_m * self.marker_noise_scale
        P_zz = self.P[:n, :n]
        HP = (H.reshape(-1, n) @ P_zz).reshape(-1, 3, n)
        S = marker_innovation_covariances(HP, H, variance)  # per-marker 3×3 innovation covariances
        nis = block_nis(S, innovation)
        if np.isnan(nis).any():  # a block not positive definite, or a NaN in the prediction
            report.rejected_numerics = True
            return report
        report.nis = nis
        accepted, weight, swapped, report.gate_scale = self._marker_weights(
            marker_indices, nis, S, variance, positions_m, predicted
        )
        report.gated = marker_indices[~accepted].tolist()
        report.swapped = int(swapped.sum())
        report.downweighted = int(np.sum(accepted & (weight < 1.0)))
        if not accepted.any():
            return report
        if self._unseen_max > 1.0:
            seen = set(self._marker_segment[marker_indices[accepted]].tolist())
            self._unseen = np.zeros(n, dtype=bool)
            for k, columns in enumerate(self._segment_columns):
                if k not in seen:
                    self._unseen[columns] = True
            self._unseen &= ~self.unobserved  # seen through other segments' markers, not wholly unobserved
            ceiling = np.where(self._unseen, max(self._unseen_max, self.config.adaptive_process_noise_max), 1.0)
            ceiling = np.maximum(ceiling, self.config.adaptive_process_noise_max)
            if (self.process_noise_scale > ceiling).any():  # seen again, or now wholly unobserved: back
                self.process_noise_scale = np.minimum(self.process_noise_scale, ceiling)
                self.plant.jerk_psd = self._base_jerk_psd * self.process_noise_scale
        used_rows = rows[accepted]
        measured = positions_m[accepted]
        row_weight = np.repeat(weight[accepted] / variance[accepted], 3)  # per row of the stacked H
        H = H[accepted].reshape(-1, n)
        C = self.P[:, :n]
        prior_z = self.z.copy()
        offset = np.zeros(n)  # z_i − z⁻ of the current linearisation point
        # Not on an unobserved coordinate: repeated each frame while its variance grows, the prior
        # would pull it to the neutral pose within a gap (there the decay holds it instead).
        posture_weight = None if self._posture_weight is None else self._posture_weight * ~self.unobserved
        try:
            for iteration in range(self.config.marker_iterations):
                if iteration:
                    mm.update_geometry(prior_z + offset)
                    predicted_i = mm.marker_positions()[used_rows]
                    H = mm.marker_jacobian()[used_rows].reshape(-1, n)
                    residual = (measured - predicted_i).ravel() + H @ offset
                else:
                    residual = innovation[accepted].ravel()
                Hw = H * row_weight[:, None]
                information = Hw.T @ H  # Λ = H_zᵀ R⁻¹ H_z
                fit_information = information  # the markers' own, for _match_marker_noise
                b = Hw.T @ residual
                if posture_weight is not None:  # posture prior z_j = z̄_j: Λ += σ_p⁻², b += σ_p⁻² (z̄ − z⁻)
                    fit_information = information.copy()
                    information[self._diagonal, self._diagonal] += posture_weight
                    b += posture_weight * (self._posture - prior_z)
                # I + Λ P_zz, as the transpose of I + P_zz Λ (Λ, P_zz symmetric): the Fortran-ordered
                # matrix dgesv takes without a copy; so is the right-hand side [Λ, b]
                M = (P_zz @ information).T
                M[self._diagonal, self._diagonal] += 1.0
                rhs = np.empty((n, n + 1), order="F")
                rhs[:, :n] = information
                rhs[:, n] = b
                _, _, solved, info = lapack.dgesv(M, rhs, overwrite_a=1, overwrite_b=1)
                if info != 0:
                    raise np.linalg.LinAlgError("singular I + Λ P_zz")
                dx = C @ solved[:, n]
                step = np.abs(dx[:n] - offset).max()
                offset = dx[:n]
                if step < self.config.marker_iteration_tolerance:
                    break
        except np.linalg.LinAlgError:
            report.rejected_numerics = True
            return report
        if self._apply(dx, C @ solved[:, :n] @ C.T, report):
            report.used = int(accepted.sum())
            self._marker_update_s = self.time_s
            report.limited = self._soft_limits()
            post_fit = (residual - H @ dx[:n]).reshape(-1, 3)
            self._match_marker_noise(
                marker_indices[accepted], post_fit, fit_information, std_m[accepted], weight[accepted]
            )
        return report

    def _forget_post_fit(self) -> None:
        """No previous frame's post-fit residuals to difference with (_match_marker_noise)."""
        self._post_fit_m = np.full((len(self.model.markers), 3), np.nan)
        self._post_fit_time_s = -math.inf

    def _match_marker_noise(
        self,
        markers: np.ndarray,
        post_fit_m: np.ndarray,
        information: np.ndarray,
        configured_std_m: np.ndarray,
        weight: np.ndarray,
    ) -> None:
        """Match the marker variances to the post-fit residuals ε: down as far as all of ε allows,
        up as far as its white part demands.

        With every marker's variance ``s σ_r²`` (σ: the configured std), two samples per frame:

        * all of ε: ``ŝ_all = Σ_r (ε_r / σ_r)² / (m − n)`` over the frame's m rows (the least-squares
          degrees of freedom; the prior's information makes it slightly high);
        * its white part (covariance matching, Mehra 1972, ``R̂ = E[ε εᵀ] + H P⁺ Hᵀ``, on the change
          since the previous frame, ``E[(ε_t − ε_{t−1})²] ≈ 2 E[ε²]`` for white noise):
          ``ŝ_white = mean_r ((ε_t − ε_{t−1})_r² / 2 + (H P⁺ Hᵀ)_rr) / σ_r²`` over the rows of markers at
          full weight in both frames (one beyond the gate does not count); the spread's sum over the
          frame's rows is ``s Σ_ij P⁺_ij Λ_ij`` (Λ = Hᵀ W H, the update's marker information with its
          weights ``W = w / (s σ²)``), n × n products instead of the rows', and is taken pro rata.

        ``min(ŝ_all, max(ŝ_white, 1))`` is averaged (gain ``marker_noise_gain``) into
        ``marker_noise_scale`` ∈ [``marker_noise_scale_min``, ``marker_noise_scale_max``]. Both agree
        on white noise: cameras better than the configured std get their real noise without tuning,
        markers noisier than it get theirs too (left at the std, their innovations were read as motion
        by the adaptive process noise: markers only, 3 mm noise under the default 2 mm std, jerk
        densities 10⁴×, accelerations 9000 °/s², torques 90 N·m RMS on simulated gait and the stress
        motion). Skin artefact and a lagging prior move a marker's residual smoothly, by a fraction
        of a millimetre a frame: ŝ_all grows, ŝ_white does not, and the configured std stays (taken as
        noise, the mismatch subject's markers-only estimate went 2.58 → 2.72°; as no noise at all,
        its accelerations 357 → 2034 °/s²; docs/benchmarks.md). Only with twice as many rows as
        coordinates, the redundancy the samples rest on.
        """
        cfg = self.config
        n = self.n
        previous = self._post_fit_m[markers]
        time_s = self.time_s if self.time_s is not None else -math.inf
        consecutive = time_s - self._post_fit_time_s <= POST_FIT_DIFFERENCE_MAX_S
        full_weight = weight >= 1.0
        self._post_fit_m.fill(np.nan)
        self._post_fit_m[markers[full_weight]] = post_fit_m[full_weight]
        self._post_fit_time_s = time_s
        rows = post_fit_m.size
        if cfg.marker_noise_gain <= 0.0 or rows < 2 * n:
            return
        inverse_variance = 1.0 / (configured_std_m * configured_std_m)
        normalised = np.sum(post_fit_m * post_fit_m, axis=1) * inverse_variance  # Σ over a marker's 3 rows
        sample = float(normalised.sum()) / (rows - n)
        white = 1.0
        if consecutive:
            change = post_fit_m - previous  # NaN where the marker was not at full weight before
            changed = np.sum(change * change, axis=1) * inverse_variance
            both = full_weight & np.isfinite(changed)
            count = int(both.sum())
            if 3 * count >= 2 * n:
                spread = self.marker_noise_scale * float(np.sum(self.P[:n, :n] * information))
                white = (0.5 * float(changed[both].sum()) + spread * count / len(markers)) / (3 * count)
        sample = min(sample, max(white, 1.0))
        gain = cfg.marker_noise_gain
        scale = (1.0 - gain) * self.marker_noise_scale + gain * sample
        self.marker_noise_scale = min(max(scale, cfg.marker_noise_scale_min), cfg.marker_noise_scale_max)

    def _marker_weights(
        self,
        marker_indices: np.ndarray,
        nis: np.ndarray,
        S: np.ndarray,
        variance: np.ndarray,
        positions_m: np.ndarray,
        predicted_m: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(accepted, Huber weight, swapped) per visible marker and the gate's robust-scale factor;
        updates the rejection streaks.

        The threshold is ``gate_chi2_marker``, × the lower quartile of the frame's ν over χ²(3)'s
        (1.21) when that is above 1 (``gate_marker_robust_scale``, ≥ 8 markers visible): a scale
        estimate robust to up to 3/4 of the markers being outliers (Huber's M-estimator with its
        scale estimated, Huber 1981). Markers that all fit worse than their configured noise (skin
        artefact, a model that is not the subject) are then not down-weighted for it; one far beyond
        the others still is. (Mismatch subject, markers only: 2.70 → 2.58°; OpenSim's real walk:
        hip flexion 5.00 / 4.66 → 4.69 / 4.33° from OpenSim's IK; docs/benchmarks.md.) By default
        (``markers_only``) only while no IMU is in use: with IMUs, markers that fit worse are better
        down-weighted, the IMUs carry the estimate (rigid straps, full: 0.55° plain, 0.66° scaled).

        Swapped: two suspects each measured where the other is predicted (two labels swapped by
        the mocap): rejected however long it lasts (never re-locked), whatever their segments'
        other markers say (two of a rigid body's four swapped make its median suspect too)."""
        cfg = self.config
        scale = 1.0
        mode = cfg.gate_marker_robust_scale
        robust = mode == "always" or (mode == "markers_only" and not self._imu_coordinates.any())
        if robust and nis.size >= _ROBUST_SCALE_MIN_MARKERS:
            scale = max(1.0, _lower_quartile(nis) / _CHI2_3_QUARTILE)
        threshold = cfg.gate_chi2_marker * scale
        # A marker the filter cannot place to within gate_open_above_m (after a gap, say) cannot be
        # judged on a linearisation: its innovation is mostly the curvature the linear model lacks.
        unlocated = S[:, 0, 0] + S[:, 1, 1] + S[:, 2, 2] - 3.0 * variance > cfg.gate_open_above_m**2
        weight = np.sqrt(threshold / np.maximum(nis, threshold))
        weight[unlocated] = 1.0
        suspect = ~unlocated & (nis > threshold)
        outlier = np.zeros(suspect.shape, dtype=bool)
        swapped = np.zeros(suspect.shape, dtype=bool)
        if suspect.any():  # the median of a suspect's own segment (rare: only then computed)
            segment = self._marker_segment[marker_indices]
            for k in np.flatnonzero(suspect):
                outlier[k] = nis[k] > cfg.outlier_ratio * np.median(nis[segment == segment[k]])
            swapped = _swapped_pairs(np.flatnonzero(suspect), suspect.size, S, positions_m, predicted_m, threshold)
        streak = self._gated_streak
        relock = outlier & (streak[marker_indices] >= cfg.relock_frames)
        accepted = (~outlier | relock) & ~swapped
        streak[marker_indices] = np.where(accepted, 0, streak[marker_indices] + 1)
        return accepted, weight, swapped, scale

    # ------------------------------------------------------------------ IMUs
    def _relative_accel_noise(
        self, noise: np.ndarray, accel_m_s2: np.ndarray, imu_indices: np.ndarray, stack: np.ndarray
    ) -> np.ndarray:
        """``R_a + (κ |a − a_rest|)² I₃`` on each accelerometer block (κ = ``accel_relative_std``;
        ``stack`` the update's (s, 6, 3n) H).

        A real accelerometer's scale-factor, cross-axis and mounting errors, the lever arm and the
        clock add an error proportional to the specific force it measures; the static calibration
        fitted its gravity reading, so what is left grows with the rest, ``a − a_rest``,
        ``a_rest = −A_sᵀ g`` at the predicted orientation. On a fast real trial (BROAD 15) the
        accelerometer and the optical rigid body disagree by ~3 % of it (docs/benchmarks.md 6m); a
        constant std that small in fast motion makes the filter read the disagreement as tilt."""
        dynamic = accel_m_s2 - self.measurement_model.rest_specific_force(imu_indices, stack)
        noise = noise.copy()
        noise[:, 3:, 3:] += (self.config.accel_relative_std**2 * np.einsum("si,si->s", dynamic, dynamic))[
            :, None, None
        ] * np.eye(3)
        return noise

    def update_imus(
        self,
        imu_indices: np.ndarray,
        gyro_rad_s: np.ndarray,
        accel_m_s2: np.ndarray | None,
        noise_covariance: np.ndarray,
        time_offsets_s: np.ndarray | None = None,
    ) -> UpdateReport:
        """Update with one sample per IMU, at the filter time or ``time_offsets_s`` away from it.

        ``gyro_rad_s`` (s, 3) bias-corrected; ``accel_m_s2`` (s, 3) or None (gyro variant);
        ``noise_covariance`` (s, d, d) with d = 3 (gyro) or 6 (gyro then accelerometer).
        ``time_offsets_s`` (s, 2): the gyro's and the accelerometer's δ (unsynchronised IMUs, a
        window of stamps fused in one update): predicted at x(t + δ) = F(δ) x (:meth:`_shift_in_time`).
        """
        report = UpdateReport()
        count = imu_indices.size
        if count == 0:
            return report
        cfg = self.config
        with_accel = accel_m_s2 is not None
        d = 6 if with_accel else 3
        mm = self.measurement_model
        mm.update(self.z, self.zd, self.zdd, imu_derivatives=True)
        h, H = mm.imu_jacobian_stack(imu_indices, with_accel)
        if time_offsets_s is not None and time_offsets_s.any():
            h, H = self._shift_in_time(h, H, time_offsets_s[:, : d // 3])
        measured = gyro_rad_s if accel_m_s2 is None else np.hstack([gyro_rad_s, accel_m_s2])
        innovation = (measured - h).reshape(-1)
        width = H.shape[2]  # 3n, or 2n for gyros alone (they do not touch z̈)
        H = H.reshape(count * d, width)
        m, states = count * d, 3 * self.n
        # Rows (H P)ᵀ, then y: its transpose is [H P, y] in Fortran order, what LAPACK's triangular
        # solve below takes without a copy. P is symmetric: (H P)ᵀ = P[:, :width] Hᵀ.
        rhs_t = np.empty((states + 1, m))
        np.matmul(self.P[:, :width], H.T, out=rhs_t[:states])
        rhs_t[states] = innovation
        S = H @ rhs_t[:width]
        blocks = np.arange(count)[:, None] * d + np.arange(d)
        base_noise = noise_covariance
        if accel_m_s2 is not None and cfg.accel_relative_std > 0.0:
            noise_covariance = self._relative_accel_noise(
                noise_covariance, accel_m_s2, imu_indices, H.reshape(count, d, width)
            )
        if cfg.imu_noise_gain > 0.0:  # the matched factors (_match_imu_noise): D^½ R D^½ per IMU
            root = np.sqrt(np.repeat(self.imu_noise_scale[imu_indices, : d // 3], 3, axis=1))  # (s, d)
            noise_covariance = noise_covariance * root[:, :, None] * root[:, None, :]
        nis = block_nis(add_diagonal_blocks(S, noise_covariance), innovation.reshape(count, d))
        if np.isnan(nis).any():  # a block not positive definite, or a NaN in the prediction
            report.rejected_numerics = True
            return report
        report.nis = nis
        threshold = cfg.gate_chi2_imu if with_accel else cfg.gate_chi2_gyro
        beyond = nis > threshold
        streak = self._imu_gated_streak
        # the first sample out of the gate, far enough out: a spike, until the next
        spike = beyond & (streak[imu_indices] == 0) & (nis > cfg.imu_spike_ratio * threshold)
        streak[imu_indices] = np.where(beyond, streak[imu_indices] + 1, 0)
        saturated = np.zeros(count, dtype=bool)
        if cfg.gyro_range_rad_s > 0.0:
            saturated = np.abs(gyro_rad_s).max(axis=1) >= cfg.gyro_range_rad_s
        accepted = ~spike & ~saturated
        report.gated = imu_indices[~accepted].tolist()
        report.saturated = int(saturated.sum())
        if not accepted.any():
            return report
        # Huber: a sample beyond the gate keeps the weight √(c/ν): its noise block grows by 1/w.
        inflation = np.where(beyond, np.sqrt(nis / threshold), 1.0) - 1.0
        if inflation.any():
            S[blocks[:, :, None], blocks[:, None, :]] += inflation[:, None, None] * noise_covariance
            report.downweighted = int(np.sum(accepted & beyond))
        rhs = rhs_t.T  # [H P, y], Fortran order
        if not accepted.all():
            keep = blocks[accepted].ravel()
            rhs, S = np.asfortranarray(rhs[keep]), S[np.ix_(keep, keep)]
        # K = P Hᵀ S⁻¹ with S = L Lᵀ:  W = L⁻¹ H P,  ΔP = Wᵀ W,  Δx = Wᵀ L⁻¹ y (LAPACK potrf and
        # trtrs called directly: the checking wrappers cost as much as the factorisation here;
        # Sᵀ, the same matrix, is the Fortran-ordered one potrf takes without a copy)
        L, info = lapack.dpotrf(S.T, lower=1, clean=0)
        if info == 0:
            W, info = lapack.dtrtrs(L, rhs, lower=1, overwrite_b=1)
        if info != 0:  # S not positive definite (a NaN passes through, to the check in _apply)
            report.rejected_numerics = True
            return report
        if self._apply(W[:, :-1].T @ W[:, -1], W[:, :-1].T @ W[:, :-1], report):
            report.used = int(accepted.sum())
            if cfg.imu_noise_gain > 0.0:
                self._match_imu_noise(
                    imu_indices[accepted],
                    L,
                    W[:, -1],
                    noise_covariance[accepted],
                    base_noise[accepted],
                    1.0 + inflation[accepted],
                )
        return report

    def _shift_in_time(self, h: np.ndarray, H: np.ndarray, offsets_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """IMU predictions and Jacobians at t + δ instead of the filter time t (``offsets_s`` (s, d/3):
        δ of the gyro rows, then of the accelerometer rows).

        The plant is linear: x(t + δ) = F(δ) x(t), ``F(δ) = [[I, δI, δ²/2 I], [0, I, δI], [0, 0, I]]``.
        So ``h_s(F x) ≈ h_s(x) + H_s (F − I) x`` and ``∂h_s/∂x = H_s F``: with ``H_s = [H_z, H_ż, H_z̈]``,
        ``H_s F = [H_z, H_ż + δ H_z, H_z̈ + δ H_ż + δ²/2 H_z]``. The jerk over |δ| (a few ms) is
        left out: as added noise ``H_s Q(|δ|) H_sᵀ`` the white-jerk prior's density overstates it
        and made the estimate worse (measured, ``docs/benchmarks.md``). A gyro then depends on z̈
        too: ``H`` (s, d, 2n or 3n) comes back (s, d, 3n).
        """
        n = self.n
        count, d, width = H.shape
        delta = np.repeat(offsets_s, 3, axis=1)[:, :, None]  # (s, d, 1): per row
        padded = np.zeros((count, d, 3 * n))
        padded[:, :, :width] = H
        H_z, H_zd = H[:, :, :n], H[:, :, n : 2 * n]
        drift = np.zeros_like(padded)  # H_s (F − I)
        drift[:, :, n : 2 * n] = delta * H_z
        drift[:, :, 2 * n :] = delta * H_zd + 0.5 * delta * delta * H_z
        return h + drift @ self.x, padded + drift

    def _match_imu_noise(
        self,
        imus: np.ndarray,
        L: np.ndarray,
        whitened: np.ndarray,
        noise: np.ndarray,
        base: np.ndarray,
        stretch: np.ndarray,
    ) -> None:
        """Match each IMU's gyro and accelerometer variances to its post-fit residuals (Mehra 1972;
        the Sage–Husa estimator; Mohamed & Schwarz 1999): ``R̂ = E[ε εᵀ] + H P⁺ Hᵀ``.

        ``imus``: the IMUs the update used; ``whitened``: ``L⁻¹ y``; ``noise``: their scaled noise
        blocks, ``base``: as configured or sent; ``stretch``: ``1/w`` (the Huber inflation).
        With the noise R the update used (``noise / w``, block diagonal) and ``S = L Lᵀ``,
        the post-fit residual is ``ε = y − H Δx = R S⁻¹ y`` and ``H P⁺ Hᵀ = R − R S⁻¹ R``. Per IMU
        and sensor kind the sample ``ŝ = ⅓ Σ_a (w² ε_a² + (H P⁺ Hᵀ)_aa) / r_a`` (r: the configured
        or message variance, w: the Huber weight, so a sample beyond the gate counts with its
        clipped residual and an outlier cannot inflate the noise) is averaged with weight
        ``imu_noise_gain`` into :attr:`imu_noise_scale` ∈ [``imu_noise_scale_min``, ``imu_noise_scale_max``].
        A strap wobbling on the skin makes its gyro read rotations far beyond the sensor's noise:
        its variance then grows and the segment's markers weigh more.
        """
        cfg = self.config
        count, d = base.shape[0], base.shape[1]
        effective = stretch[:, None, None] * noise
        R = np.zeros((count * d, count * d))
        blocks = np.arange(count)[:, None] * d + np.arange(d)
        R[blocks[:, :, None], blocks[:, None, :]] = effective
        # S⁻¹ y = L⁻ᵀ (L⁻¹ y); diag(R S⁻¹ R) = the squared column norms of L⁻¹ R
        s_inv_y, _ = lapack.dtrtrs(L, whitened, lower=1, trans=1)  # L: lower, as dpotrf left it
        residual = (effective @ s_inv_y.reshape(count, d, 1))[..., 0]  # ε = R S⁻¹ y per IMU
        G, _ = lapack.dtrtrs(L, R, lower=1)
        posterior = np.einsum("kaa->ka", effective) - np.einsum("ij,ij->j", G, G).reshape(count, d)
        sample = (residual**2 / stretch[:, None] ** 2 + posterior) / np.einsum("kaa->ka", base)
        sample = sample.reshape(count, d // 3, 3).mean(axis=2)
        scale = self.imu_noise_scale.copy()  # snapshots keep the old one
        kinds = slice(0, d // 3)
        scale[imus, kinds] += cfg.imu_noise_gain * (sample - scale[imus, kinds])
        self.imu_noise_scale = np.clip(scale, cfg.imu_noise_scale_min, cfg.imu_noise_scale_max)

    # ------------------------------------------------------------------ limits
    def _soft_limits(self) -> int:
        """Pseudo-measurements ``z_j = limit`` (std ``joint_limit_std``) for unobserved coordinates
        past a limit: where the data say nothing, the limit keeps the estimate physiological; where
        they do, the data decide (a pull toward the limit there only adds lag and noise). A
        coordinate more than ``joint_limit_margin_rad`` past a limit, observed or not (a rotation
        one marker per segment cannot fix), is pulled back to that margin.

        Sequential scalar updates: ``K = P e_j / (P_jj + σ²)``, ``x += K (limit − z_j)``,
        ``P −= K P_j·``. Returns how many were applied. A charted chain's coordinates
        (root_chart.py) only while its R_ref is the identity: the URDF limits are in the
        convention's angles, which the chart's are then only.
        """
        sigma, margin = self.config.joint_limit_std, self.config.joint_limit_margin_rad
        if sigma <= 0.0:
            return 0
        z = self.z
        lower, upper = self._lower - margin, self._upper + margin
        far = (z < lower) | (z > upper)  # beyond what a subject reaches, observed or not
        past = np.flatnonzero((((z < self._lower) | (z > self._upper)) & self.unobserved) | far)
        if past.size and self.charts:
            past = np.setdiff1d(past, self.charts.moving_indices())
        for j in past:
            if far[j]:  # back to the edge of the tolerated band, not to the limit
                limit = lower[j] if self.x[j] < lower[j] else upper[j]
            else:
                limit = self._lower[j] if self.x[j] < self._lower[j] else self._upper[j]
            column = self.P[:, j].copy()
            gain = column / (column[j] + sigma * sigma)
            self.x = self.x + gain * (limit - self.x[j])
            self.P = self.P - np.outer(gain, column)
        if past.size:
            self.P = 0.5 * (self.P + self.P.T)
        return int(past.size)

    # ------------------------------------------------------------------ numerics
    def _apply(self, dx: np.ndarray, dP: np.ndarray, report: UpdateReport) -> bool:
        """x += dx, P -= dP, symmetrised; then the adaptation and information bookkeeping.

        A step that would give NaN or a non-positive variance is refused (False).
        """
        x = self.x + dx
        P, usable = subtract_symmetrised(np.ascontiguousarray(self.P), dP)
        # A NaN or inf anywhere in x makes its sum non-finite: one reduction instead of an elementwise check.
        if not (usable and math.isfinite(float(x.sum()))):
            report.rejected_numerics = True
            return False
        reduction = dP.diagonal()
        self._adapt_process_noise(dx, reduction)
        self._track_information(P.diagonal(), reduction)
        self.x, self.P = x, P
        self._recentre()
        return True

    def _adapt_process_noise(self, dx: np.ndarray, reduction: np.ndarray) -> None:
        """Covariance matching per coordinate on the position block (see the module docstring)."""
        cfg = self.config
        if cfg.adaptive_process_noise_max <= 1.0 and self._unseen_max <= 1.0:
            return
        mask = reduction[: self.n] > 1e-300
        informed = slice(0, self.n) if mask.all() else np.flatnonzero(mask)  # a marker update informs all
        if not mask.any():
            return
        normalised = dx[informed] / np.sqrt(reduction[informed])
        ratio = self._consistency[informed]
        ratio += cfg.adaptation_gain * (normalised * normalised - ratio)
        self._consistency[informed] = ratio
        ceiling, grow_ratio = self._adaptive_ceiling, self._grow_ratio
        if self._unseen_max > 1.0:  # an unseen segment's coordinates that this update does inform
            n = self.n
            gained = self.P.diagonal()[: 2 * n] - self._informed_variance  # self.P: still the prior
            now = reduction[: 2 * n] >= _INFORMED_FRACTION * np.maximum(gained, 1e-300)
            unseen = self._unseen & (now[:n] | now[n:])
            # without an IMU: above the causal ratio, up to unseen_max, whatever the pass's own rule
            own_rule = unseen & ~self._imu_coordinates
            ceiling = np.where(unseen, np.maximum(self._unseen_max, ceiling), ceiling)
            ceiling = np.where(own_rule, self._unseen_max, ceiling)
            grow_ratio = np.where(own_rule, _GROW_RATIO, grow_ratio)
        scale = self.process_noise_scale[informed]
        grow = ratio > grow_ratio[informed]
        factor = np.where(grow, _ADAPT_UP, np.where(ratio < 1.0, 1.0 / _ADAPT_DOWN, 1.0))
        self.process_noise_scale = self.process_noise_scale.copy()  # snapshots keep the old one
        self.process_noise_scale[informed] = np.minimum(np.maximum(scale * factor, 1.0), ceiling[informed])
        self.plant.jerk_psd = self._base_jerk_psd * self.process_noise_scale

    def _track_information(self, posterior_variance: np.ndarray, reduction: np.ndarray) -> None:
        """Which coordinates this update informed: those whose position or velocity variance it
        reduced by ≥ 10 % of what that variance gained since they were last informed."""
        n = self.n
        prior = posterior_variance[: 2 * n] + reduction[: 2 * n]
        gained = prior - self._informed_variance
        informed_blocks = reduction[: 2 * n] >= _INFORMED_FRACTION * np.maximum(gained, 1e-300)
        self._informed_variance = np.where(informed_blocks, posterior_variance[: 2 * n], self._informed_variance)
        informed = informed_blocks[:n] | informed_blocks[n:]
        self._informed_s[informed] = 0.0


#: a stretch this long without an update that used a marker is a total marker gap (s)
_MARKER_GAP_S = 0.1
#: the shortest decay time constant of the motion's (below a marker period the decay is a hold)
_DECAY_MIN_S = 0.005
#: a coordinate's observed motion oscillates (an unobserved oscillator, not a decay) while its mean
#: velocity stays below this × its RMS velocity (a pure swing: 0; walking forward: ~1)
_DRIFT_RATIO = 0.5
#: ... and its frequency ω / 2π (from E[z̈²] / E[ż²]) is a human one: slower, its velocity would
#: persist for seconds (the decay instead); faster, it is the acceleration's noise
_OSCILLATION_HZ = (0.3, 8.0)


def _lower_quartile(values: np.ndarray) -> float:
    """``np.quantile(values, 0.25)`` (linear interpolation) by one partition: 3 µs, not 48."""
    position = 0.25 * (values.size - 1)
    lower = math.floor(position)
    upper = min(lower + 1, values.size - 1)
    part = np.partition(values, (lower, upper))
    return float(part[lower] + (position - lower) * (part[upper] - part[lower]))


def _swapped_pairs(
    suspects: np.ndarray, count: int, S: np.ndarray, positions_m: np.ndarray, predicted_m: np.ndarray, gate: float
) -> np.ndarray:
    """(count,) bool: the suspects in a pair (k, l) with k measured within the gate of l's
    prediction and l within k's (each NIS with the innovation covariance of the prediction)."""
    swapped = np.zeros(count, dtype=bool)
    if suspects.size < 2:
        return swapped
    cross = positions_m[suspects][:, None, :] - predicted_m[suspects][None, :, :]  # k measured − l predicted
    covariance = np.broadcast_to(S[suspects][None], (suspects.size, *S[suspects].shape))
    cross_nis = np.einsum("kli,kli->kl", cross, np.linalg.solve(covariance, cross[..., None])[..., 0])
    fits = cross_nis < gate
    np.fill_diagonal(fits, False)
    swapped[suspects[np.any(fits & fits.T, axis=1)]] = True
    return swapped
