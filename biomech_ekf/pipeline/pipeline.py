"""The pipeline: time alignment → EKF → inverse dynamics. One object for live and offline.

``Pipeline.push(measurement, arrival_s)`` takes any measurement as it arrives and returns the
estimates it produced (one per marker frame processed). The fusion node calls it from its
subscriptions; ``biomech-ekf replay`` calls it with the bag's log times. Every rejection is
counted in :class:`PipelineStats` with its reason; nothing raises for bad data.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict, deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any

import numpy as np

from biomech_ekf.dynamics.inverse_dynamics import ForcePlate, InverseDynamics
from biomech_ekf.errors import ConfigError
from biomech_ekf.estimation.ekf import FilterConfig, FilterSnapshot, MotionEKF
from biomech_ekf.estimation.initialisation import solve_ik
from biomech_ekf.estimation.root_chart import OutputState, RootChart, published_state
from biomech_ekf.estimation.uncertainty import output_std
from biomech_ekf.measurements import (
    MILLIMETRE_THRESHOLD,
    Estimate,
    ImuSample,
    MarkerFrame,
    Measurement,
    WrenchSample,
)
from biomech_ekf.model.body_model import GROUP_ROOT_ROTATION, GROUP_ROOT_TRANSLATION, BodyModel, ImuSpec
from biomech_ekf.observation.measurement_model import MeasurementModel
from biomech_ekf.pipeline.accel_bias import AccelBiasConfig, AccelBiasTracker, AccelBiasWindow
from biomech_ekf.pipeline.frame_interpolation import FrameInterpolation
from biomech_ekf.pipeline.gyro_bias import BiasEstimate, GyroBiasConfig, GyroBiasTracker
from biomech_ekf.pipeline.imu_check import (
    Disagreement,
    GyroAlignment,
    ImuCheckConfig,
    ImuDisagreement,
    Realignment,
    sample_gap_s,
)
from biomech_ekf.pipeline.imu_clock import ClockEstimate, ImuClockSearch
from biomech_ekf.pipeline.stamp_dejitter import StampDejitter
from biomech_ekf.pipeline.time_alignment import AlignmentConfig, TimeAligner
from biomech_ekf.runtime import limit_blas_threads

#: Standard full scales of MEMS gyroscopes and accelerometers (a sample at one is clipped).
GYRO_FULL_SCALES_RAD_S = np.radians([250.0, 500.0, 1000.0, 2000.0, 4000.0])
ACCEL_FULL_SCALES_M_S2 = 9.80665 * np.array([2.0, 4.0, 8.0, 16.0, 32.0])
FULL_SCALE_TOLERANCE = 1e-3  # relative: 2⁻¹⁵ of an int16 reading, unit conversions (g = 9.81 or 9.80665)


class Variant(str, Enum):
    """Which sensors enter the filter."""

    MARKERS = "markers"
    GYRO = "gyro"
    FULL = "full"

    @classmethod
    def parse(cls, value: str) -> Variant:
        try:
            return cls(value)
        except ValueError as exc:
            raise ConfigError(f"variant '{value}' is unknown; use markers, gyro or full.") from exc


class FilterState(str, Enum):
    WAITING = "waiting for initialisation"
    RUNNING = "running"
    DIVERGED = "diverged"


@dataclass
class PipelineConfig:
    """Everything the pipeline needs besides the model."""

    variant: Variant = Variant.FULL
    filter: FilterConfig = field(default_factory=FilterConfig)
    alignment: AlignmentConfig = field(default_factory=AlignmentConfig)
    # An IMU measuring another segment's rates than its own (while the markers track) is dropped.
    imu_check: ImuCheckConfig = field(default_factory=ImuCheckConfig)
    # The gyro biases followed after the calibration, from the filter's turns (pipeline/gyro_bias.py).
    gyro_bias: GyroBiasConfig = field(default_factory=GyroBiasConfig)
    # The accelerometer biases followed against the markers' velocity changes (pipeline/accel_bias.py).
    accel_bias: AccelBiasConfig = field(default_factory=AccelBiasConfig)
    init_max_rms_m: float = 0.02  # IK residual above which initialisation waits
    divergence_rms_m: float = 0.05  # marker residual that, held for divergence_frames, means diverged
    divergence_frames: int = 10
    # Physical bounds (rad or m per s, s²; N·m or N): an estimate beyond one, or non-finite, is
    # never published; the filter re-initialises from the markers (counted, /diagnostics).
    max_speed: float = 100.0  # |ż|, rad/s or m/s
    max_acceleration: float = 1.0e4  # |z̈|, rad/s² or m/s²
    max_joint_torque_nm: float = 1.0e4  # |τ| of the joint coordinates
    max_root_residual: float = 1.0e5  # |τ| of the root coordinates (residual force N or moment N·m)
    # A gyro (accelerometer) axis at exactly the value of its two previous samples above this
    # magnitude is clipped at the sensor's range: the sample is rejected (0 = off).
    clip_gyro_above_rad_s: float = 5.0
    clip_accel_above_m_s2: float = 50.0
    clip_holdoff_s: float = 0.05  # an IMU's samples this long after one of its clipped ones are rejected too
    force_plates: tuple[ForcePlate, ...] = ()
    plate_by_source: dict[str, str] = field(default_factory=dict)  # wrench source → plate name
    with_estimated_markers: bool = True
    with_std: bool = True  # std of q̇ and τ in each estimate (linearised RNEA: ≈ 50 µs a frame, full body)
    # While no marker frame has come for longer than 1 / output_rate_hz (header stamps), an
    # estimate after an IMU update, at its stamp, at most one per 1 / output_rate_hz (0 = off).
    output_rate_hz: float = 100.0
    # A marker frame between two IMU updates at most this far apart (stamps) is published after the
    # later one, its accelerations interpolated between theirs, its torques recomputed from them
    # (pipeline/frame_interpolation.py) while the IMUs are synchronised among themselves (unsynchronised
    # ones: alignment.imu_after_frame_s); 0 = off: every frame at once, as filtered.
    imu_interpolation_max_s: float = 0.025
    # Fixed-lag RTS smoothing (pipeline/smoothing.py): each estimate published this long (stamp
    # time) after its measurement, with its stamp, smoothed by what came since; 0 = off.
    smoothing_lag_s: float = 0.0
    # With a fixed lag, the forward filter's jerk densities × this: the lag's data correct the
    # filter's lag, and the smoothed acceleration error grows with the jerk density (≈ q^⅚ r^⅙).
    smoothing_lag_process_noise_scale: float = 0.3


@dataclass
class SourceCounters:
    """Per-source counts for /diagnostics."""

    received: int = 0
    processed: int = 0
    late: int = 0
    rejected: int = 0
    gated: int = 0
    last_stamp_s: float = float("nan")
    imu: str = ""  # the model IMU of an IMU source
    message_covariance: int = 0  # IMU samples with a valid message covariance (used above the configured floor)
    configured_std: int = 0  # IMU samples with the configured std only
    raised_to_floor: int = 0  # IMU samples whose message variance was below the configured std, raised to it
    sample_gaps: int = 0  # steps between two samples of one IMU longer than imu_check.sample_gap_s (lost packets)
    longest_gap_s: float = 0.0  # the longest of them


@dataclass
class PipelineStats:
    """Counts and figures the operator needs; reasons of the last rejections."""

    sources: dict[str, SourceCounters] = field(default_factory=lambda: defaultdict(SourceCounters))
    unknown_labels: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    #: markers of labels the model leaves out on purpose (its ``untracked_markers``), per label
    untracked_labels: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    unknown_imus: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    rejections: dict[str, int] = field(default_factory=lambda: defaultdict(int))  # reason → count
    gated_markers: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    ambiguous_labels: dict[str, int] = field(default_factory=lambda: defaultdict(int))  # label → frames dropping it
    markers_at_origin: int = 0  # marker observations at exactly (0, 0, 0), rejected as impossible
    millimetre_frames: int = 0  # marker frames whose coordinates look like millimetres, rejected
    clock_jumps: int = 0
    stamp_jumps_rejected: int = 0  # messages whose stamp jumped, rejected as late (a jump not confirmed)
    last_clock_jump: str = ""  # "backwards" or "forwards": the direction of the last clock jump
    dropped_at_reset: int = 0  # measurements buffered for release when the filter reset, dropped
    clock_disagreements: int = 0  # messages of a source whose clock disagrees with the others', rejected
    # source → the offset (s) of its clock from the others' when the vote found it disagreeing
    clock_disagreeing_sources: dict[str, float] = field(default_factory=dict)
    duplicates: int = 0  # messages equal to their sender's previous one (same stamp, same content), dropped
    frozen_stamps: int = 0  # messages with new content at their sender's previous stamp, rejected
    swapped_markers: int = 0  # of the rejected markers: in a pair whose labels are swapped (each at the other's place)
    downweighted_markers: int = 0  # marker observations used with a Huber weight < 1 (beyond the gate)
    downweighted_imu_samples: int = 0  # IMU samples used with a Huber weight < 1
    saturated_gyro_samples: int = 0  # gyro samples at the configured range (gating.gyro_range_rad_s), rejected
    saturated_imu_samples: int = 0  # IMU samples with an axis clipped (at a full scale, or repeated exactly at speed)
    clipped_burst_samples: int = 0  # IMU samples within gating.clip_holdoff_s after a clipped one, rejected
    soft_limit_updates: int = 0  # coordinates pulled back toward a URDF limit (soft pseudo-measurement)
    root_chart_recentrings: int = 0  # re-centrings of the root's Euler chart (root_chart.py)
    joint_chart_recentrings: int = 0  # re-centrings of the 3-DOF joints' Euler charts (root_chart.py)
    singular_outputs: int = 0  # estimates published at the output convention's pole (rates held finite)
    late_replayed: int = 0  # late measurements inserted by smooth_lagged_data
    arrival_stamped_frames: int = 0  # empty marker frames (no marker visible) stamped at arrival
    dropped_imus: dict[str, float] = field(default_factory=dict)  # IMU → stamp it was dropped (disagreeing)
    dropped_imu_samples: int = 0  # samples of dropped IMUs, rejected
    # IMU → (stamp, degrees) of each time it was found turned on its segment and realigned (imu_check.py)
    realigned_imus: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    rate_estimates: int = 0  # estimates at IMU stamps while the markers are silent (output_rate_hz)
    # estimates predicted at output_rate_hz while no marker frame and no IMU update came (a silent marker
    # source, markers only or the IMUs silent too): at the next frame (replay), or live on the poll timer
    silence_estimates: int = 0
    silence_clock_skips: int = 0  # polls that found more than clock_jump_s of silence to fill: not predicted
    # accelerometer samples of each IMU's first update after an initialisation, left out (its gyro fused):
    # linearised at the IK's ż = 0, mid-motion they bent the pose (docs/benchmarks.md 6s)
    accel_samples_after_init: int = 0
    # alignment.imu_window_s: IMU updates that fused samples of several stamps, and the samples
    # fused with a later one of their IMU (gyro averaged in, accelerometer superseded)
    windowed_imu_updates: int = 0
    fused_imu_samples: int = 0
    # alignment.imu_after_frame_s: IMU samples fused into the update of the marker frame just before them
    imu_samples_after_frame: int = 0
    # output.imu_interpolation_max_s: marker frames held for the next IMU update, by outcome
    frames_interpolated: int = 0
    held_frames_published_as_filtered: int = 0
    # gyro_bias.window_s (pipeline/gyro_bias.py): windows closed, IMUs skipped in them (a gap, or first
    # heard within one), IMUs held at max_change_rad_s; per IMU its bias's change since the calibration
    gyro_bias_windows: int = 0
    gyro_bias_skipped: int = 0
    gyro_bias_clamped: int = 0
    gyro_bias_change_rad_s: dict[str, float] = field(default_factory=dict)
    # accel_bias.window_s (pipeline/accel_bias.py): windows closed, of them in a marker gap (used for no IMU),
    # IMU windows skipped (a sample gap, a clipped sample, a realignment), biases held at max_change_m_s2;
    # per IMU the size of its accelerometer bias (m/s²; none is configured: it starts at 0)
    accel_bias_windows: int = 0
    accel_bias_windows_in_marker_gaps: int = 0
    accel_bias_skipped: int = 0
    accel_bias_clamped: int = 0
    accel_bias_change_m_s2: dict[str, float] = field(default_factory=dict)
    # imu_check.gyro_align_window_s (imu_check.py): gyro axes turned to fit their segments' turns, corrections
    # held at gyro_align_max_deg; per IMU the angle (deg) its gyro's axes are turned from its calibrated mount
    gyro_alignments: int = 0
    gyro_alignments_clamped: int = 0
    gyro_alignment_deg: dict[str, float] = field(default_factory=dict)
    resets: int = 0
    divergences: dict[str, int] = field(default_factory=lambda: defaultdict(int))  # reason → re-initialisations
    numerical_rejections: int = 0
    visible_markers: int = 0
    marker_nis_mean: float = float("nan")  # mean NIS / dof of the last marker update (≈ 1 when tuned)
    marker_gate_scale: float = 1.0  # the last marker update's factor on gating.marker_chi2 (robust scale)
    imu_nis_mean: float = float("nan")
    # per model IMU (model.imu_names): the matched factors on its gyro, accelerometer variances
    # (noise.imu_matching_gain; 1 while it is off)
    imu_noise_scale: np.ndarray = field(default_factory=lambda: np.ones((0, 2)))
    # alignment.imu_clock_window_s (pipeline/imu_clock.py): the IMU clock's offset estimated from the markers
    # (s, NaN until found), whether it was applied to the IMU stamps, and the windows passed over
    imu_clock_offset_s: float = float("nan")
    imu_clock_offset_applied: bool = False
    imu_clock_windows: int = 0  # windows of movement averaged into the offset
    imu_clock_windows_still: int = 0
    imu_clock_windows_failed: int = 0
    # the applied offset moved by alignment.imu_clock_min_offset_s or more: what the IMU check and the bias
    # trackers had gathered of its IMUs on the old clock dropped
    imu_clock_changes: int = 0
    # alignment.imu_dejitter_window_s: IMU stamps replaced by their sample clock's line, its restarts, and
    # each IMU's stamps' scatter about it (s)
    imu_stamps_dejittered: int = 0
    imu_dejitter_restarts: int = 0
    imu_stamp_jitter_s: dict[str, float] = field(default_factory=dict)
    # with IMUs on several clocks (alignment.imu_clock_groups): each clock's offset, by its IMUs
    imu_clock_offsets_s: dict[str, float] = field(default_factory=dict)
    step_time_s: float = float("nan")  # wall time of the last filter step
    marker_rms_residual_m: float = float("nan")

    def robustness(self) -> dict[str, int]:
        """Every down-weighting, rejection, clamp and re-initialisation of the robust filter, by
        name (the replay summary and /diagnostics show the same dictionary)."""
        imu_sources = [c for c in self.sources.values() if c.imu]
        counters = {
            "markers_downweighted": self.downweighted_markers,
            "markers_rejected_as_outliers": sum(self.gated_markers.values()),
            "markers_rejected_as_swapped": self.swapped_markers,
            "imu_samples_downweighted": self.downweighted_imu_samples,
            "imu_samples_rejected": sum(c.gated for c in imu_sources),
            "gyro_samples_saturated": self.saturated_gyro_samples,
            "imu_samples_clipped": self.saturated_imu_samples,
            "imu_samples_in_clipped_bursts": self.clipped_burst_samples,
            "imus_dropped_as_disagreeing": len(self.dropped_imus),
            "imu_samples_of_dropped_imus": self.dropped_imu_samples,
            "imu_realignments": sum(len(v) for v in self.realigned_imus.values()),
            "gyro_biases_clamped": self.gyro_bias_clamped,
            "accel_biases_clamped": self.accel_bias_clamped,
            "gyro_alignments_clamped": self.gyro_alignments_clamped,
            "soft_limit_updates": self.soft_limit_updates,
            "root_chart_recentrings": self.root_chart_recentrings,
            "joint_chart_recentrings": self.joint_chart_recentrings,
            "singular_outputs": self.singular_outputs,
            "numerical_rejections": self.numerical_rejections,
            "markers_at_origin_rejected": self.markers_at_origin,
            "ambiguous_labels_dropped": sum(self.ambiguous_labels.values()),
            "millimetre_frames_rejected": self.millimetre_frames,
            "stamp_jumps_rejected": self.stamp_jumps_rejected,
            "clock_disagreements_rejected": self.clock_disagreements,
            "sources_on_a_disagreeing_clock": len(self.clock_disagreeing_sources),
            "buffered_messages_dropped_at_reset": self.dropped_at_reset,
            "duplicate_messages_dropped": self.duplicates,
            "frozen_stamps_rejected": self.frozen_stamps,
        }
        counters.update({f"reinitialised_{kind.replace(' ', '_')}": n for kind, n in sorted(self.divergences.items())})
        return counters


class Pipeline:
    """Time alignment, EKF and inverse dynamics for one model, variant and calibration."""

    def __init__(
        self,
        model: BodyModel,
        config: PipelineConfig | None = None,
        gyro_bias_rad_s: dict[str, np.ndarray] | None = None,
    ) -> None:
        limit_blas_threads()
        self.config = config or PipelineConfig()
        self.stats = PipelineStats()
        self.state = FilterState.WAITING
        self.status_message = "waiting for the first marker frame"
        self.aligner: TimeAligner[Measurement] = TimeAligner(self.config.alignment)
        window_s = self.config.alignment.imu_dejitter_window_s
        with_imus = self.config.variant is not Variant.MARKERS
        self._dejitter = StampDejitter(window_s) if window_s > 0.0 and with_imus else None
        self.warnings: list[str] = []  # one-time warnings, drained by the caller (node logs them)
        self._warned: set[str] = set()
        self._history: deque[_HistoryStep] = deque()
        self._last_marker_s = self._last_output_s = -math.inf  # header stamps (output_rate_hz)
        self._marker_period_s = math.inf  # the marker source's frame period (shortest recent interval)
        # the last marker frame heard, late or not: (arrival, stamp), the arrival clock's lead on the stamps (poll)
        self._marker_heard_s = (-math.inf, -math.inf)
        self._last_input: dict[tuple[str, str], Measurement] = {}  # (source, IMU frame_id) → its last message
        self._shortest_imu_step_s: dict[tuple[str, str], float] = {}  # ... an IMU's shortest step between samples
        # alignment.imu_window_s: the IMU samples (and force-plate samples) of the window still open,
        # and the arrival clock at its first
        self._pending_imus: list[tuple[str, Measurement]] = []
        self._pending_since_s = -math.inf
        # What every estimate goes through (pipeline/smoothing.py): fixed-lag, or replay --smooth.
        self.smoother: Any = None
        self._interpolation: FrameInterpolation | None = None
        self._set_model(model, gyro_bias_rad_s or {})
        if self.config.smoothing_lag_s > 0.0:
            from biomech_ekf.pipeline.smoothing import FixedLagSmoother

            self.smoother = FixedLagSmoother(self, self.config.smoothing_lag_s)

    # ------------------------------------------------------------------ configuration
    def _set_model(self, model: BodyModel, gyro_bias_rad_s: dict[str, np.ndarray]) -> None:
        unknown = sorted(set(gyro_bias_rad_s) - set(model.imu_names))
        if unknown:
            raise ConfigError(f"gyro biases given for IMUs {unknown}, which the model has not.")
        if self.config.variant is Variant.FULL and not model.imus:
            raise ConfigError("variant 'full' needs IMUs, and the model has none; use variant 'markers'.")
        self.model = model
        # The filter's own Pinocchio model copy, shared with RNEA: its charts move placements.
        self.measurement_model = MeasurementModel(model, pin_model=RootChart.model_copy(model))
        self.ekf = MotionEKF(model, self._filter_config(), self.measurement_model)
        previous = getattr(self, "dynamics", None)
        self.dynamics = InverseDynamics(model, self.config.force_plates, pin_model=self.measurement_model.pin_model)
        if previous is not None:  # a new calibration or noise setting keeps the latest plate wrenches
            self.dynamics.world_wrenches = previous.world_wrenches
        # δ_s per model IMU, added to its stamps (calibration/time_offset.py); None when all are 0
        offsets = np.array([spec.time_offset_s for spec in model.imus], dtype=float)
        self._imu_time_offset_s = offsets if offsets.any() else None
        if self._imu_time_offset_s is not None:
            shifted = ", ".join(f"{s.name} {s.time_offset_s * 1000:+.2f} ms" for s in model.imus if s.time_offset_s)
            self._warn_once(
                f"imu time offsets {shifted}", f"IMU stamps put on the marker clock (time_offset_s): {shifted}"
            )
        self.gyro_bias = np.zeros((len(model.imus), 3))
        for name, bias in gyro_bias_rad_s.items():
            self.gyro_bias[model.imu_names.index(name)] = bias
        self._calibrated_gyro_bias = self.gyro_bias.copy()
        tracking = self.config.gyro_bias.window_s > 0.0 and self.config.variant is not Variant.MARKERS and model.imus
        self._bias_tracker = (
            GyroBiasTracker(model, self.measurement_model.pin_model, self.config.gyro_bias) if tracking else None
        )
        self.accel_bias = np.zeros((len(model.imus), 3))  # what each accelerometer reads beyond the truth (m/s²)
        tracking = self.config.accel_bias.window_s > 0.0 and self.config.variant is Variant.FULL and model.imus
        self._accel_tracker = (
            AccelBiasTracker(model, self.measurement_model.pin_model, self.config.accel_bias) if tracking else None
        )
        self._imu_clock = self._imu_clock_search(offsets)
        cfg = self.config.filter
        self._marker_std = np.array([cfg.marker_std_overrides_m.get(m.label, cfg.marker_std_m) for m in model.markers])
        self._gyro_std = np.array([cfg.gyro_std_overrides_rad_s.get(s.name, cfg.gyro_std_rad_s) for s in model.imus])
        self._accel_std = np.array([cfg.accel_std_overrides_m_s2.get(s.name, cfg.accel_std_m_s2) for s in model.imus])
        self._cluster_labels = model.cluster_labels
        self._label_cache: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray, tuple[str, ...]]] = {}
        self._placed = np.array([m.position_m is not None for m in model.markers], dtype=bool)
        self._placed_labels = tuple(model.marker_labels[i] for i in self.measurement_model.placed_marker_indices)
        self._divergent_frames = 0
        self._last_raw_imu = np.full((len(model.imus), 6), np.nan)  # clipping: the previous raw sample
        self._imu_repeats = np.zeros((len(model.imus), 6), dtype=int)  # ... and how often it repeated
        self._clip_level = np.full((len(model.imus), 2), np.inf)  # gyro, accel |value| seen held: the range
        self._last_clipped_s = np.full(len(model.imus), -np.inf)  # stamp of each IMU's last clipped sample
        self._last_imu_s = np.full(len(model.imus), -np.inf)  # stamp of each IMU's last sample updated with
        # IMUs not updated since the last initialisation: their first update fuses the gyros alone
        self._accel_waits = np.zeros(len(model.imus), dtype=bool)
        # (with_accel, IMUs, message covariances) → (covariance, used, raised) of _imu_noise
        self._imu_noise_memo: dict[tuple[bool, bytes, bytes], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        # A new calibration (a new model) admits every IMU again.
        self._imu_check = ImuDisagreement(model, self.config.imu_check)
        self._dropped_imus = np.zeros(len(model.imus), dtype=bool)
        interpolating = (
            self.config.imu_interpolation_max_s > 0.0
            and self.config.variant is not Variant.MARKERS
            and not self.config.alignment.smooth_lagged_data
        )
        if self._interpolation is not None:  # a new filter: what it held is published as filtered
            self._interpolation.set_model(model)
        elif interpolating:
            self._interpolation = FrameInterpolation(
                model, self.config.force_plates, self.config.imu_interpolation_max_s
            )
        # per IMU: the rotation its accelerometer samples get (identity until it is found turned on its
        # segment) and its gyro samples get (that, and the gyro's axes as its segment's turns put them)
        self._imu_correction = np.tile(np.eye(3), (len(model.imus), 1, 1))
        self._gyro_correction = self._imu_correction.copy()
        self._realigned = np.zeros(len(model.imus), dtype=bool)
        self._use_imu_coordinates()
        clip = (self.config.clip_gyro_above_rad_s or np.inf, self.config.clip_accel_above_m_s2 or np.inf)
        self._clip_threshold = np.repeat(clip, 3)  # per axis: gyro x y z, accelerometer x y z
        self._full_scales = np.vstack(
            [np.tile(GYRO_FULL_SCALES_RAD_S, (3, 1)), np.tile(ACCEL_FULL_SCALES_M_S2, (3, 1))]
        )
        groups = np.array(model.coordinate_groups)
        self._root = (groups == GROUP_ROOT_TRANSLATION) | (groups == GROUP_ROOT_ROTATION)
        self._resume_near: np.ndarray | None = None  # where the filter was before a re-initialisation
        if self.smoother is not None:  # the new filter reports to the smoother too
            self.smoother.attach(self)

    def set_calibration(
        self,
        imus: tuple[ImuSpec, ...],
        gyro_bias_rad_s: dict[str, np.ndarray],
        marker_positions_m: dict[str, np.ndarray] | None = None,
    ) -> None:
        """Take a new calibration without a restart (the filter keeps its state): IMU poses,
        gyro biases and, optionally, positions of markers placed from the static pose."""
        snapshot = self.ekf.snapshot()
        model = self.model.with_imus(imus)
        if marker_positions_m:
            model = model.with_marker_positions(marker_positions_m)
        self._set_model(model, gyro_bias_rad_s)
        self.ekf.restore(snapshot)

    def _filter_config(self) -> FilterConfig:
        """The filter's settings: ``config.filter``, its jerk densities scaled for a fixed lag."""
        if self.config.smoothing_lag_s <= 0.0:
            return self.config.filter
        from biomech_ekf.pipeline.smoothing import fixed_lag_filter_config

        with_imus = self.model if self.config.variant is not Variant.MARKERS and self.model.imus else None
        return fixed_lag_filter_config(self.config.filter, self.config.smoothing_lag_process_noise_scale, with_imus)

    def set_filter_config(self, config: FilterConfig) -> None:
        """New noise settings take effect at the next step."""
        self.config.filter = config
        bias = {name: self.gyro_bias[i] for i, name in enumerate(self.model.imu_names)}
        snapshot = self.ekf.snapshot()
        self._set_model(self.model, bias)
        self.ekf.restore(snapshot)

    @property
    def imu_clock(self) -> ImuClockSearch | None:
        """The search for the IMU clock's offset (None: off; pipeline/imu_clock.py)."""
        return self._imu_clock

    def _imu_clock_search(self, configured_s: np.ndarray) -> ImuClockSearch | None:
        """The search for the IMU clock's offset (pipeline/imu_clock.py), while no IMU has one
        configured and the variant uses IMUs; a new calibration keeps one that has an estimate (the
        clocks did not change)."""
        alignment = self.config.alignment
        if configured_s.any() or not alignment.imu_clock_window_s or self.config.variant is Variant.MARKERS:
            return None
        previous: ImuClockSearch | None = getattr(self, "_imu_clock", None)
        if previous is not None and previous.result is not None:
            return previous
        window_s, min_offset_s = alignment.imu_clock_window_s, alignment.imu_clock_min_offset_s
        return ImuClockSearch(self.model, self.gyro_bias, window_s, min_offset_s, alignment.imu_clock_groups)

    def _imu_clock_found(self, found: ClockEstimate) -> None:
        """Record the IMU clock offset a window refined, and say once when it is first applied."""
        assert self._imu_clock is not None  # its estimates are what is recorded
        clocks = self._imu_clock.clocks
        if len(clocks) > 1:
            self.stats.imu_clock_offsets_s[_clock_label(found.clock)] = found.offset_s
        if self._imu_clock.result is found:  # the clock with the most IMUs
            self.stats.imu_clock_offset_s = found.offset_s
            self.stats.imu_clock_offset_applied = found.applied
            self.stats.imu_clock_windows = found.windows
        if abs(found.change_s) >= self.config.alignment.imu_clock_min_offset_s:
            self._forget_old_clock([self.model.imu_names.index(name) for name in found.clock])
        if found.applied:
            which = f"the clock of {_clock_label(found.clock)}" if len(clocks) > 1 else "IMU clock"
            self._warn_once(
                f"imu clock {found.clock}",
                f"{which} {found.offset_s * 1000:+.2f} ± {found.standard_error_s * 1000:.2f} ms off the markers' "
                f"(median of {found.imus} IMUs, {found.windows} window{'s' if found.windows > 1 else ''} of movement "
                f"up to {found.at_s:.2f} s): "
                f"added to {'its IMUs' if len(clocks) > 1 else 'every IMU'} stamp from then on, ramped in, refined "
                "over the next windows (alignment.imu_clock_window_s; calibrate --time-offsets finds one offset per "
                "IMU)",
            )

    def _forget_old_clock(self, imus: list[int]) -> None:
        """The IMUs' stamps moved to a new clock offset: the gyro turns the IMU check paired with their
        segments' (for the gyro alignment) and the bias trackers' windows so far were on the old one. Kept,
        they fitted the late gyro's lag as a turn of its axes: stress 3×, IMU stamps 5 ms late, the offset
        found within 0.1 ms at 4.1 s, a foot gyro then aligned 2.1° off and the full variant at 0.26° from
        6 s against 0.10° on time (docs/benchmarks.md, 6r)."""
        self.stats.imu_clock_changes += 1
        for imu in imus:
            self._imu_check.restart_imu(imu)
            if self._bias_tracker is not None:
                self._bias_tracker.restart_imu(imu)
            if self._accel_tracker is not None:
                self._accel_tracker.restart_imu(imu)

    def reset(self, reason: str = "reset requested") -> None:
        """Re-initialise from the next marker frame."""
        self.ekf.reset()
        pending, self._pending_imus = self._pending_imus, []
        for source in [*self.aligner.clear(), *(source for source, _ in pending)]:  # stamped before the reset
            self.stats.dropped_at_reset += 1
            self._reject(self.stats.sources[source], "buffered when the filter reset")
        self._history.clear()
        self.state = FilterState.WAITING
        self.status_message = f"{reason}: waiting for the next marker frame"
        self.stats.resets += 1
        self._last_marker_s = self._last_output_s = -math.inf
        self._marker_heard_s = (-math.inf, -math.inf)
        self._last_clipped_s[:] = -np.inf  # stamps before a clock jump say nothing of those after it
        self._last_imu_s[:] = -np.inf
        self._imu_check.restart()
        if self._imu_clock is not None:
            self._imu_clock.restart()
        if self._interpolation is not None:
            self._interpolation.reset()
        if self._dejitter is not None:
            self._dejitter.restart()

    # ------------------------------------------------------------------ input
    @staticmethod
    def source_of(measurement: Measurement) -> str:
        """The alignment source key of a measurement."""
        if isinstance(measurement, MarkerFrame):
            return measurement.source or "markers"
        if isinstance(measurement, ImuSample):
            return measurement.source or measurement.frame_id
        return f"wrench:{measurement.plate}"

    def push(self, measurement: Measurement, arrival_s: float) -> list[Estimate]:
        """Take one measurement as it arrives; returns the estimates produced. An IMU sample's
        stamp is put on the marker clock first (its IMU's ``time_offset_s``, or the offset the IMU
        clock search found: pipeline/imu_clock.py), after its jitter (stamp_dejitter.py)."""
        if self._dejitter is not None and isinstance(measurement, ImuSample) and math.isfinite(measurement.stamp_s):
            measurement = self._dejittered(measurement)
        if self._imu_clock is not None:  # it follows the IMU clock for the whole session
            for found in self._imu_clock.add(measurement):
                self._imu_clock_found(found)
            self.stats.imu_clock_windows_still = self._imu_clock.windows_still
            self.stats.imu_clock_windows_failed = self._imu_clock.windows_failed
        if isinstance(measurement, ImuSample):
            if self._imu_time_offset_s is not None:
                measurement = self._on_marker_clock(measurement)
            elif self._imu_clock is not None and self._imu_clock.applied:
                imu = self.model.imu_index_of(measurement.source, measurement.frame_id)
                offset_s = self._imu_clock.offset_at(measurement.stamp_s, imu) if imu is not None else 0.0
                measurement = replace(measurement, stamp_s=measurement.stamp_s + offset_s)
        source = self.source_of(measurement)
        counters = self.stats.sources[source]
        counters.received += 1
        if isinstance(measurement, MarkerFrame) and measurement.stamped_at_arrival:
            self.stats.arrival_stamped_frames += 1
        stamp = measurement.stamp_s
        if not math.isfinite(stamp):
            return self._reject(counters, "non-finite stamp")
        if self._repeats_stamp(source, measurement, counters):
            return []
        # The estimate of a marker frame includes every IMU sample of its own stamp, and those up
        # to alignment.imu_after_frame_s after it.
        last = isinstance(measurement, MarkerFrame)
        ahead = self._imu_after_frame_s() if last else 0.0
        follows = isinstance(measurement, ImuSample)
        result = self.aligner.push(
            source, stamp, arrival_s, measurement, last, reference=last, lookahead_s=ahead, follows=follows
        )
        if result.clock_jump:
            self.stats.clock_jumps += 1
            self.stats.last_clock_jump = result.stamp_jump
            moved, stayed, heard = result.voters
            self._warn_once(
                f"clock jump {self.stats.clock_jumps}",
                f"time jumped {result.stamp_jump} (stamp {stamp:.3f} s, filter at "
                f"{self.aligner.released_until_s:.3f} s"
                + (f"; {moved} of the {heard} sources heard moved with it" if stayed else "")
                + "): filter reset",
            )
            self.reset(f"clock jumped {result.stamp_jump}")
            self.aligner.carry_over(result.stayed)
            result = self.aligner.push(
                source, stamp, arrival_s, measurement, last, reference=last, lookahead_s=ahead, follows=follows
            )
        if result.clock_disagrees:
            return self._clock_disagrees(source, counters, result.jump_offset_s, result.voters)
        if result.stamp_jump:
            self.stats.stamp_jumps_rejected += 1
            previous = self.aligner.sources[source].last_stamp_s
            self._warn_once(
                f"stamp jump {source}",
                f"source '{source}': stamp {stamp:.3f} s after {previous:.3f} s (a step of {stamp - previous:+.3f} s): "
                "rejected as late, until its next messages confirm a jump and the other sources tell whether it is the "
                "clock's (reset) or this source's own (its clock disagrees: rejected)",
            )
        if isinstance(measurement, MarkerFrame) and not result.stamp_jump:
            # late or not, the source is not silent (_poll_silence): taken from frames on time only, a fill
            # made the frames behind it late and the next poll filled again, frames late for seconds
            self._marker_heard_s = (arrival_s, stamp)
        if result.late:
            counters.late += 1
            if self.config.alignment.smooth_lagged_data and self._history and stamp >= self._history[0].stamp_s:
                return self._replay_from(stamp, source, measurement)
            return []
        return self._process_released(result.released)

    def _dejittered(self, sample: ImuSample) -> ImuSample:
        """The sample on its IMU's sample clock (alignment.imu_dejitter_window_s), counted."""
        assert self._dejitter is not None
        line = self._dejitter.line((self.source_of(sample), sample.frame_id))
        state = line.state
        restarts = state.restarts
        stamp_s = line.stamp(sample.stamp_s)
        self.stats.imu_dejitter_restarts += state.restarts - restarts
        if state.jitter_s:
            self.stats.imu_stamp_jitter_s[sample.frame_id] = state.jitter_s
        if stamp_s == sample.stamp_s:
            return sample
        self.stats.imu_stamps_dejittered += 1
        return replace(sample, stamp_s=stamp_s)

    def _imu_after_frame_s(self) -> float:
        """alignment.imu_after_frame_s of a variant that uses IMUs (markers only: 0, no wait)."""
        return 0.0 if self.config.variant is Variant.MARKERS else self.config.alignment.imu_after_frame_s

    def _on_marker_clock(self, sample: ImuSample) -> ImuSample:
        """The sample stamped ``stamp + δ_s`` of its IMU (an unknown IMU's as it came: rejected later)."""
        assert self._imu_time_offset_s is not None
        imu = self.model.imu_index_of(sample.source, sample.frame_id)
        if imu is None or not self._imu_time_offset_s[imu]:
            return sample
        return replace(sample, stamp_s=sample.stamp_s + float(self._imu_time_offset_s[imu]))

    def _clock_disagrees(
        self, source: str, counters: SourceCounters, offset_s: float, voters: tuple[int, int, int]
    ) -> list[Estimate]:
        """A message of a source whose clock disagrees with the other sources' (the clock vote of
        time_alignment.py): rejected, counted, the source named once with its offset."""
        self.stats.clock_disagreements += 1
        self.stats.clock_disagreeing_sources.setdefault(source, offset_s)
        _, stayed, heard = voters
        self._warn_once(
            f"clock disagrees {source}",
            f"source '{source}': its clock disagrees with the other sources' by {offset_s:+.3f} s (its stamps jumped, "
            f"{stayed} of the {heard - 1} other sources heard did not): the source is faulty, its messages are "
            "rejected while its stamps stay off; the filter goes on with the others (fix its clock or time sync)",
        )
        return self._reject(counters, "clock disagrees with the other sources")

    def _repeats_stamp(self, source: str, measurement: Measurement, counters: SourceCounters) -> bool:
        """True (counted) when the measurement has its sender's previous stamp: the same content is
        a duplicate (processed once); new content means the sender's stamps stand still (its clock
        or driver is broken): rejected, never filtered at one instant twice."""
        key = (source, measurement.frame_id) if isinstance(measurement, ImuSample) else (source, "")
        previous = self._last_input.get(key)
        self._last_input[key] = measurement
        if previous is None or previous.stamp_s != measurement.stamp_s:
            if previous is not None and isinstance(measurement, ImuSample):
                self._count_sample_gap(key, measurement.stamp_s - previous.stamp_s, counters)
            return False
        if _same_content(previous, measurement):
            self.stats.duplicates += 1
            self._reject(counters, "duplicate message")
            return True
        self.stats.frozen_stamps += 1
        self._reject(counters, "stamp of the previous message repeated")
        self._warn_once(
            f"frozen stamps {key}",
            f"source '{source}{'/' + key[1] if key[1] else ''}': new data stamped {measurement.stamp_s:.3f} s like "
            "its previous message: its stamps stand still, such messages are rejected (fix the sender's clock "
            "or header stamps)",
        )
        return True

    def _count_sample_gap(self, key: tuple[str, str], step_s: float, counters: SourceCounters) -> None:
        """A step of ``step_s`` from one IMU's previous sample to this one: a gap in its samples
        (:func:`~biomech_ekf.pipeline.imu_check.sample_gap_s` of its shortest step so far) counted."""
        if not step_s > 0.0:
            return
        shortest = min(self._shortest_imu_step_s.get(key, math.inf), step_s)
        self._shortest_imu_step_s[key] = shortest
        if step_s > sample_gap_s(shortest):
            counters.sample_gaps += 1
            counters.longest_gap_s = max(counters.longest_gap_s, step_s)

    def _replay_from(self, stamp_s: float, source: str, measurement: Measurement) -> list[Estimate]:
        """robot_localization's smooth_lagged_data: go back to the state before ``stamp_s``,
        insert the late measurement and process again what came after it (estimates re-emitted)."""
        history = self._history
        # the first step that reaches the late stamp: an IMU window may start before it and end after
        first = next(k for k, step in enumerate(history) if step.items[-1][1].stamp_s >= stamp_s)
        self._restore(history[first])
        items = [(source, measurement), *self._pending_imus]  # an open IMU window is re-grouped with them
        self._pending_imus = []
        for step in list(history)[first:]:
            items.extend(step.items)
        for _ in range(len(history) - first):
            history.pop()
        # As the aligner orders them: by stamp, a marker frame after the IMU samples of its stamp.
        items.sort(key=lambda item: (item[1].stamp_s, isinstance(item[1], MarkerFrame)))
        self.stats.late_replayed += 1
        return self._process_released(items)

    def _snapshot(self, stamp_s: float, items: list[tuple[str, Measurement]]) -> _HistoryStep:
        return _HistoryStep(
            stamp_s,
            items,
            self.ekf.snapshot(),
            self.dynamics.world_wrenches,
            (self.state, self.status_message, self._divergent_frames, self._last_marker_s, self._last_output_s),
            self._last_imu_s.copy(),
            self._accel_waits.copy(),
            (self.accel_bias.copy(), self._accel_tracker.state()) if self._accel_tracker is not None else None,
        )

    def _restore(self, step: _HistoryStep) -> None:
        self.ekf.restore(step.filter)
        self.dynamics.world_wrenches = step.wrenches
        self.state, self.status_message, self._divergent_frames, self._last_marker_s, self._last_output_s = step.flags
        self._last_imu_s = step.last_imu_s.copy()
        self._accel_waits = step.accel_waits.copy()
        if self._accel_tracker is not None and step.accel_bias is not None:
            self.accel_bias = step.accel_bias[0].copy()
            self._accel_tracker.restore(step.accel_bias[1])

    def poll(self, now_s: float) -> list[Estimate]:
        """Release what max_delay_s / sensor_timeout_s allow at arrival time ``now_s`` (timer); an
        open IMU window (alignment.imu_window_s) waits max_delay_s at most too, and so does a frame
        held for the next IMU update (output.imu_interpolation_max_s), beyond that interval; then
        the estimates predicted through a silence of every source (:meth:`_poll_silence`)."""
        estimates = self._process_released(self.aligner.poll(now_s), window_checked_at_s=now_s)
        if self._interpolation is not None and self.smoother is None:  # no IMU update came for a held frame
            wait_s = self._interpolation.max_interval_s + self.config.alignment.max_delay_s
            self._interpolation.expire(now_s, wait_s)
            estimates += self._interpolated()
        return estimates + self._poll_silence(now_s)

    def _poll_silence(self, now_s: float) -> list[Estimate]:
        """Live, a silent marker source (:meth:`_predict_through_silence`) up to its stamp clock now:
        the arrival clock ``now_s`` less the last frame's lead on its stamp and max_delay_s. Silent once
        no frame has arrived for ``alignment.sensor_timeout_s``, as the source is reported: frames held
        up for less (a transport or a process stalled) arrive to an aligner that has not moved past them.
        Filled from ``max_delay_s`` on, a stall of the bag player in a loaded test run (2 cores, the bag
        at twice its rate) had the node publish predicted estimates between the frames' stamps, and the
        aligner released past them counts the frames behind a fill late."""
        last_s = max(self._last_output_s, self._last_marker_s)
        if self.aligner.buffered or not self.ekf.initialised or not math.isfinite(last_s):
            return []
        alignment = self.config.alignment
        heard_arrival_s, heard_stamp_s = self._marker_heard_s
        if now_s - heard_arrival_s < alignment.sensor_timeout_s:
            return []
        until_s = now_s - (heard_arrival_s - heard_stamp_s) - alignment.max_delay_s
        if until_s - last_s > alignment.clock_jump_s:
            # polled every few ms, more than clock_jump_s to fill at once: the arrival clock jumped (or
            # the node stalled); not predicted, the next frame fills the silence from its stamp
            self.stats.silence_clock_skips += 1
            return []
        filled = self._predict_through_silence(until_s, inclusive=True)
        if not filled:
            return []
        self.aligner.release_until(filled[-1].stamp_s)  # a frame stamped before them is late
        return filled if self.smoother is None else self.smoother.release(filled)

    def flush(self) -> list[Estimate]:
        """Process everything still buffered (end of a recording)."""
        estimates = self._process_released(self.aligner.flush(), window_checked_at_s=math.inf)
        if self._interpolation is not None:
            self._interpolation.finish()
            estimates += self._interpolated()
        return estimates if self.smoother is None else estimates + self.smoother.finish()

    def _reject(self, counters: SourceCounters, reason: str) -> list[Estimate]:
        counters.rejected += 1
        self.stats.rejections[reason] += 1
        return []

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.warnings.append(message)

    # ------------------------------------------------------------------ processing
    def _process_released(
        self, released: list[tuple[str, Measurement]], window_checked_at_s: float | None = None
    ) -> list[Estimate]:
        """Process measurements in the order released; IMU samples sharing a stamp (or, with
        alignment.imu_window_s, a window: :meth:`_window_groups`) form one update."""
        window_s = self.config.alignment.imu_window_s
        windowed = window_s > 0.0
        estimates: list[Estimate] = []
        after_s = self._imu_after_frame_s()
        if windowed:
            groups = self._window_groups(released, window_s, window_checked_at_s, after_s)
        else:
            groups = _groups(released, self._frame_followers(after_s, released, []))
        for position, group in enumerate(groups):
            stamp_s = group[0][1].stamp_s
            if self.config.alignment.smooth_lagged_data:
                self._history.append(self._snapshot(stamp_s, group))
                while self._history and self._history[0].stamp_s < stamp_s - self.config.alignment.history_length_s:
                    self._history.popleft()
            source, first = group[0]
            if isinstance(first, ImuSample):
                following = groups[position + 1][0][1] if position + 1 < len(groups) else None
                updated_s = self._process_imus(group)  # type: ignore[arg-type]
                estimates += self._interpolated()
                frame_follows = isinstance(following, MarkerFrame) and following.stamp_s == updated_s
                if updated_s is not None and not frame_follows and self._output_due(updated_s):
                    estimate = self._rate_estimate(updated_s)
                    if estimate is not None:
                        estimates.append(estimate)
            elif isinstance(first, MarkerFrame):
                if self._in_millimetres(source, first):
                    # the IMUs go on alone (output_rate_hz) as through any marker gap
                    if len(group) > 1:
                        self._process_imus(group[1:])  # type: ignore[arg-type]
                        estimates += self._interpolated()
                    continue
                estimates += self._predict_through_silence(stamp_s)  # a silent marker source, before this frame
                if math.isfinite(self._last_marker_s) and stamp_s > self._last_marker_s:
                    interval = stamp_s - self._last_marker_s
                    self._marker_period_s = min(interval, 0.9 * self._marker_period_s + 0.1 * interval)
                self._last_marker_s = self._last_output_s = stamp_s
                estimate = self._process_markers(source, first, group[1:])  # type: ignore[arg-type]
                estimates += self._interpolated()  # held frames the samples after it closed
                if estimate is None:
                    continue
                if self._interpolation is not None and self.smoother is None:
                    wrenches = self.dynamics.world_wrenches if self.dynamics.plates else {}
                    self._interpolation.frame(estimate, self.ekf, wrenches, self.aligner.now_s)
                    estimates += self._interpolated()
                else:
                    estimates.append(estimate)
            else:
                self._process_wrench(source, first)
        return estimates if self.smoother is None else self.smoother.release(estimates)

    def _apply_bias_window(self, estimate: BiasEstimate | None) -> None:
        """One IMU's estimate of a closed bias window (pipeline/gyro_bias.py) onto its raw gyro bias:
        ``b += Cᵀ Δ`` (Δ in the IMU's calibrated frame, C its gyro's rotation), held within
        ``gyro_bias.max_change_rad_s`` of its calibrated value (counted, warned)."""
        if estimate is None:
            return
        self.stats.gyro_bias_windows += int(estimate.last)
        if estimate.change_rad_s is None:
            self.stats.gyro_bias_skipped += int(estimate.imu is not None)
            return
        imu = estimate.imu
        assert imu is not None  # a change is some IMU's
        change = self.gyro_bias[imu] + self._gyro_correction[imu].T @ estimate.change_rad_s
        change -= self._calibrated_gyro_bias[imu]
        size = float(np.linalg.norm(change))
        limit = self.config.gyro_bias.max_change_rad_s
        if size > limit:
            change *= limit / size
            self.stats.gyro_bias_clamped += 1
            spec = self.model.imus[imu]
            self._warn_once(
                f"gyro bias clamped {spec.name}",
                f"IMU '{spec.name}' (frame_id '{spec.frame_id}'): its gyro bias has moved {limit:g} rad/s "
                "(gyro_bias.max_change_rad_s) from its calibration and is held there: recalibrate it, or "
                "check its segment's markers",
            )
        self.gyro_bias[imu] = self._calibrated_gyro_bias[imu] + change
        self.stats.gyro_bias_change_rad_s[self.model.imu_names[imu]] = min(size, limit)

    def _apply_accel_bias_window(self, window: AccelBiasWindow | None) -> None:
        """A closed accelerometer bias window's estimates (pipeline/accel_bias.py) onto the raw biases:
        ``b += gain · Cᵀ b̂`` (b̂ in the IMU's calibrated frame, C its realignment), |b| held within
        ``accel_bias.max_change_m_s2`` (counted, warned)."""
        if window is None:
            return
        self.stats.accel_bias_windows += 1
        self.stats.accel_bias_windows_in_marker_gaps += int(window.marker_gap)
        self.stats.accel_bias_skipped += window.skipped
        cfg = self.config.accel_bias
        for imu, estimate in zip(window.imus.tolist(), window.change_m_s2, strict=True):
            change = self.accel_bias[imu] + cfg.gain * (self._imu_correction[imu].T @ estimate)
            size = float(np.linalg.norm(change))
            if size > cfg.max_change_m_s2:
                change *= cfg.max_change_m_s2 / size
                self.stats.accel_bias_clamped += 1
                spec = self.model.imus[imu]
                self._warn_once(
                    f"accel bias clamped {spec.name}",
                    f"IMU '{spec.name}' (frame_id '{spec.frame_id}'): its accelerometer reads "
                    f"{cfg.max_change_m_s2:g} m/s² (accel_bias.max_change_m_s2) or more beyond its segment's motion "
                    "and is held there: check its calibration (mount, position) and its segment's markers",
                )
            self.accel_bias[imu] = change
            self.stats.accel_bias_change_m_s2[self.model.imu_names[imu]] = min(size, cfg.max_change_m_s2)

    def _imus_synchronised(self) -> bool:
        """output.imu_interpolation_max_s in use and the IMUs in use last sampled at one stamp (those
        heard from): a frame between their stamps is interpolated (frame_interpolation.py), so it takes
        no samples after it."""
        if self._interpolation is None or self.smoother is not None:
            return False
        last = self._last_imu_s[~self._dropped_imus]
        last = last[np.isfinite(last)]  # an IMU not heard from yet does not count
        return bool(np.all(last == last[0])) if last.size else True

    def _interpolated(self) -> list[Estimate]:
        """output.imu_interpolation_max_s: the held frame estimates now due (their counters kept)."""
        interpolation = self._interpolation
        if interpolation is None or not interpolation.ready:
            return []
        self.stats.frames_interpolated = interpolation.interpolated
        self.stats.held_frames_published_as_filtered = interpolation.published_as_filtered
        return interpolation.take()

    def _frame_followers(
        self, after_s: float, released: list[tuple[str, Measurement]], pending: list[tuple[str, Measurement]]
    ) -> Callable[[int], _FrameFollowers] | None:
        """alignment.imu_after_frame_s: what makes the :class:`_FrameFollowers` of ``released`` at
        its first marker frame (index), from the samples before it (``pending``: an open window's);
        None when off."""
        if after_s <= 0.0 or self._imus_synchronised():
            return None
        return lambda index: _FrameFollowers(self.model, after_s, self._last_imu_s, [*pending, *released[:index]])

    def _window_groups(
        self, released: list[tuple[str, Measurement]], window_s: float, checked_at_s: float | None, after_s: float
    ) -> list[list[tuple[str, Measurement]]]:
        """alignment.imu_window_s: consecutive IMU samples stamped within ``window_s`` of a group's
        first are one group; every other measurement alone, closing the group before it, except
        a force-plate sample inside the window: it touches no filter state, so it waits for the
        window and follows it (1 kHz plates would otherwise cut every window at 1 ms). The last
        group stays open (``_pending_imus``, across pushes) until something beyond the window is
        released or every active source has passed the window (nothing more can join): so a
        recording groups alike live and in replay. ``checked_at_s`` (poll: the arrival clock;
        flush: inf) also closes a group open for max_delay_s. A marker frame's group takes the
        IMU samples just after it that join its update (:class:`_FrameFollowers`, ``after_s``)."""
        groups: list[list[tuple[str, Measurement]]] = []

        def close(items: list[tuple[str, Measurement]]) -> None:
            groups.append([item for item in items if isinstance(item[1], ImuSample)])
            groups.extend([item] for item in items if not isinstance(item[1], ImuSample))

        pending = self._pending_imus
        initial = list(pending)
        make_followers: Callable[[int], _FrameFollowers] | None = None  # asked for at the first marker frame
        asked = False
        followers: _FrameFollowers | None = None  # made at the first marker frame
        for index, item in enumerate(released):
            measurement = item[1]
            if followers is not None and followers.take(item):
                continue
            inside = bool(pending) and measurement.stamp_s - pending[0][1].stamp_s < window_s
            if isinstance(measurement, ImuSample):
                if inside:
                    pending.append(item)
                    continue
                if pending:
                    close(pending)
                pending = [item]
                self._pending_since_s = self.aligner.now_s
            elif isinstance(measurement, WrenchSample) and inside:
                pending.append(item)
            else:
                if pending:
                    close(pending)
                    pending = []
                groups.append([item])
                if isinstance(measurement, MarkerFrame) and not asked:
                    make_followers, asked = self._frame_followers(after_s, released, initial), True
                if make_followers is not None and isinstance(measurement, MarkerFrame):
                    followers = followers or make_followers(index)
                    followers.start(groups[-1])
        waited_s = -math.inf if checked_at_s is None else checked_at_s - self._pending_since_s
        overdue = waited_s >= self.config.alignment.max_delay_s - 1e-9  # stamps in float seconds
        if pending and (overdue or self.aligner.horizon_s() >= pending[0][1].stamp_s + window_s):
            close(pending)
            pending = []
        self._pending_imus = pending
        return groups

    def _output_due(self, stamp_s: float) -> bool:
        """output_rate_hz: the marker source silent for longer than 1.5 of its own frame periods
        (and than an output period), the last estimate an output period ago. While marker frames
        come, at whatever rate, the output is theirs alone."""
        rate = self.config.output_rate_hz
        if rate <= 0.0:
            return False
        period = 1.0 / rate
        marker_period = self._marker_period_s  # unknown before two frames: the sensor timeout then
        timeout = self.config.alignment.sensor_timeout_s
        silent_after = max(period, 1.5 * marker_period if math.isfinite(marker_period) else timeout)
        return stamp_s - self._last_marker_s > silent_after + 1e-6 and stamp_s - self._last_output_s >= period - 1e-6

    def _predict_through_silence(self, until_s: float, inclusive: bool = False) -> list[Estimate]:
        """output_rate_hz through a silence of every source (:meth:`_output_due`'s rule; no IMU
        sample waiting, no frame held): estimates predicted every output period from the last one
        (those after the filter time), before ``until_s`` (the next frame's stamp, less half a
        period) or up to it (``inclusive``: live, the stamp clock now). The same prediction as an
        empty marker frame's."""
        rate = self.config.output_rate_hz
        ekf = self.ekf
        if rate <= 0.0 or ekf.time_s is None or not math.isfinite(self._marker_period_s):
            return []
        if self._pending_imus or (self._interpolation is not None and self._interpolation.held):
            return []  # IMU samples in an open window, or frames held for the next IMU update: not silent
        if not self._output_due(until_s):
            return []
        period = 1.0 / rate
        last_s = max(self._last_output_s, self._last_marker_s)
        end_s = until_s + 1e-9 if inclusive else until_s - 0.5 * period
        estimates = []
        no_markers = np.zeros(0, dtype=int), np.zeros((0, 3))
        for k in range(1, int((end_s - last_s) / period) + 1):
            stamp_s = round((last_s + k * period) * 1e9) / 1e9  # on the nanoseconds of a ROS stamp
            if stamp_s <= ekf.time_s:  # an IMU update came after the last estimate: from it on
                continue
            ekf.predict(stamp_s)
            self._last_output_s = stamp_s
            estimate = self._estimate(stamp_s, *no_markers)
            if estimate is None:  # re-initialised: nothing more to predict from
                break
            self.stats.silence_estimates += 1
            estimates.append(estimate)
        return estimates

    def _rate_estimate(self, stamp_s: float) -> Estimate | None:
        """The estimate at an IMU stamp (the filter is at it after the IMU update)."""
        self._last_output_s = stamp_s
        self.stats.rate_estimates += 1
        return self._estimate(stamp_s, np.zeros(0, dtype=int), np.zeros((0, 3)))

    def _process_wrench(self, source: str, sample: WrenchSample) -> None:
        counters = self.stats.sources[source]
        plate = self.config.plate_by_source.get(sample.plate, sample.plate)
        if plate not in self.dynamics.plates:
            self._warn_once(
                f"plate {plate}", f"wrench from '{sample.plate}' matches no configured force plate: ignored"
            )
            self._reject(counters, "unknown force plate")
            return
        if not (np.all(np.isfinite(sample.force_n)) and np.all(np.isfinite(sample.torque_nm))):
            self._reject(counters, "non-finite wrench")
            return
        self.dynamics.set_wrench(plate, sample.force_n, sample.torque_nm)
        counters.processed += 1
        counters.last_stamp_s = sample.stamp_s

    def _in_millimetres(self, source: str, frame: MarkerFrame) -> bool:
        """True (rejected, counted, warned once) when the frame's coordinates look like millimetres:
        the median absolute visible coordinate above MILLIMETRE_THRESHOLD (50 m: no capture volume)."""
        values = np.abs(np.asarray(frame.positions_m, dtype=float))
        finite = np.isfinite(values)
        if not np.any(values > MILLIMETRE_THRESHOLD, where=finite):
            return False
        median = float(np.median(values[finite]))
        if median <= MILLIMETRE_THRESHOLD:
            return False
        self.stats.millimetre_frames += 1
        self._reject(self.stats.sources[source], "marker coordinates in millimetres")
        self._warn_once(
            "millimetres",
            f"marker frame at {frame.stamp_s:.3f} s: coordinates look like millimetres (median |x| = {median:.0f}); "
            "they must be metres: such frames are rejected (fix the mocap driver's unit setting)",
        )
        return True

    def _marker_rows(self, frame: MarkerFrame) -> tuple[np.ndarray, np.ndarray]:
        """Model marker indices and positions of the frame's visible, known, placed markers.

        A marker at exactly (0, 0, 0) is impossible (the world origin to the last bit: a driver's
        placeholder for a lost marker) and rejected; labels the message repeated were dropped
        (``ambiguous_labels``): both counted."""
        rows, indices, unknown = self._label_map(frame.labels)
        untracked = self.model.untracked_marker_labels
        for label in unknown:
            if label in untracked:
                self.stats.untracked_labels[label] += 1
                continue
            self.stats.unknown_labels[label] += 1
            self._warn_once(f"label {label}", f"marker label '{label}' is not in the model's marker set: ignored")
        for label in frame.ambiguous_labels:
            self.stats.ambiguous_labels[label] += 1
            self._warn_once(
                f"ambiguous {label}",
                f"marker label '{label}' came more than once in one frame (a ghost?): those markers are dropped",
            )
        positions = np.asarray(frame.positions_m, dtype=float).reshape(-1, 3)[rows]
        visible = np.isfinite(positions).all(axis=1) & self._placed[indices]
        at_origin = ~np.any(positions, axis=1)
        if at_origin.any():
            self._at_origin(frame, indices[at_origin])
            visible &= ~at_origin
        return indices[visible], positions[visible]

    def _at_origin(self, frame: MarkerFrame, indices: np.ndarray) -> None:
        self.stats.markers_at_origin += int(indices.size)
        for i in indices:
            label = self.model.marker_labels[i]
            self._warn_once(
                f"origin {label}",
                f"marker '{label}' at exactly (0, 0, 0) at {frame.stamp_s:.3f} s: rejected as impossible (a driver's "
                "placeholder for a lost marker? markers.zero_is_occluded: true treats it as occluded)",
            )

    def _label_map(self, labels: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
        """(rows of the frame, their model marker indices, unknown labels) of a label tuple.

        A mocap stream sends the same labels frame after frame: the mapping is computed once per
        distinct tuple (a small cache), not once per label per frame.
        """
        cached = self._label_cache.get(labels)
        if cached is None:
            index = self.model.marker_index
            known = [(row, index[label]) for row, label in enumerate(labels) if label in index]
            unknown = tuple(label for label in labels if label not in index and label not in self._cluster_labels)
            cached = (
                np.array([row for row, _ in known], dtype=int),
                np.array([i for _, i in known], dtype=int),
                unknown,
            )
            if len(self._label_cache) >= 64:
                self._label_cache.clear()
            self._label_cache[labels] = cached
        return cached

    def _process_markers(
        self, source: str, frame: MarkerFrame, imus_after: list[tuple[str, ImuSample]] | None = None
    ) -> Estimate | None:
        """Predict to the frame, update with its markers (or initialise), then with ``imus_after``
        (alignment.imu_after_frame_s: the IMU samples just after it, each predicted at its own
        stamp), and publish the estimate at the frame's stamp."""
        counters = self.stats.sources[source]
        started = time.perf_counter()
        indices, positions = self._marker_rows(frame)
        self.stats.visible_markers = int(indices.size)
        counters.last_stamp_s = frame.stamp_s
        for found in self._imu_check.add_markers(frame.stamp_s, indices, positions):
            if isinstance(found, Realignment):
                self._realign_imu(found, frame.stamp_s)
            elif isinstance(found, GyroAlignment):
                self._align_gyro(found)
            else:
                self._drop_imu(found, frame.stamp_s)
        if not self.ekf.initialised:
            if not self._try_initialise(frame.stamp_s, indices, positions, near=self._resume_near):
                counters.processed += 1
                if imus_after:  # no state to update yet: counted as processed, like any sample before
                    self._process_imus(imus_after)
                return None
        else:
            self.ekf.predict(frame.stamp_s)
            if indices.size:
                report = self.ekf.update_markers(indices, positions, self._marker_std[indices])
                self.stats.numerical_rejections += int(report.rejected_numerics)
                counters.gated += len(report.gated)
                for i in report.gated:
                    self.stats.gated_markers[self.model.marker_labels[i]] += 1
                self.stats.swapped_markers += report.swapped
                if report.nis.size:  # none when the update was refused before its gate (numerics)
                    self.stats.marker_nis_mean = float(np.mean(report.nis) / 3.0)
                self.stats.marker_gate_scale = report.gate_scale
                self.stats.downweighted_markers += report.downweighted
                self.stats.soft_limit_updates += report.limited
                if report.gated:  # the residual that means divergence is the accepted markers'
                    used = ~np.isin(indices, report.gated)
                    indices, positions = indices[used], positions[used]
                if self._accel_tracker is not None and indices.size and not report.rejected_numerics:
                    self._accel_tracker.marker_frame(frame.stamp_s)
        if imus_after:
            self._process_imus(imus_after, at_s=frame.stamp_s)
        counters.processed += 1
        estimate = self._estimate(frame.stamp_s, indices, positions)
        self.stats.step_time_s = time.perf_counter() - started
        return estimate

    def _try_initialise(
        self, stamp_s: float, indices: np.ndarray, positions: np.ndarray, near: np.ndarray | None = None
    ) -> bool:
        if indices.size < 3:
            self.status_message = f"waiting for initialisation: {indices.size} markers visible, need at least 3"
            return False
        result = solve_ik(self.model, self.measurement_model, indices, positions)
        if result.unobservable:
            self.status_message = (
                f"waiting for initialisation: {indices.size} markers visible; coordinates "
                f"{', '.join(result.unobservable[:6])} cannot be determined from them"
            )
            return False
        if result.rms_residual_m > self.config.init_max_rms_m:
            self.status_message = (
                f"waiting for initialisation: IK residual {result.rms_residual_m * 1000:.1f} mm > "
                f"{self.config.init_max_rms_m * 1000:.1f} mm (wrong marker set or labels?)"
            )
            return False
        z = result.z
        if near is not None:  # continuous joints: the turn closest to where the filter was
            continuous = np.array(self.model.coordinate_kinds) == "continuous"
            turns = np.round((near - z) / (2.0 * np.pi))
            z = np.where(continuous, z + 2.0 * np.pi * turns, z)
        self.ekf.initialise(stamp_s, z)
        self._accel_waits[:] = True
        if self._bias_tracker is not None:
            self._bias_tracker.restart()
        if self._accel_tracker is not None:
            self._accel_tracker.restart()
        self._resume_near = None
        self.state = FilterState.RUNNING
        self.status_message = (
            f"initialised by IK from {indices.size} markers, residual {result.rms_residual_m * 1000:.1f} mm"
        )
        return True

    def _process_imus(self, batch: list[tuple[str, ImuSample]], at_s: float | None = None) -> float | None:
        """The IMU update of one stamp, or of a window of stamps (alignment.imu_window_s); the
        stamp the filter was updated at, None when it was not.

        Each stamp's samples are checked as they came (:meth:`_checked_imu_samples`). A window's
        are then fused (:func:`_fuse_window`) into one update at its last stamp t: per IMU its
        gyro samples averaged (variance ``Σ_j Σ_j / k²``) at their mean stamp, its latest
        accelerometer sample at its own stamp, each predicted at its stamp through the plant
        (``MotionEKF.update_imus``' offsets, ≤ 0). A window of unsynchronised IMUs, one sample
        each, is checked in one pass instead (nothing to average: the same result). ``at_s``:
        the update is at that earlier stamp instead (a marker frame's, the samples just after it:
        offsets ≥ 0)."""
        several_stamps = batch[0][1].stamp_s != batch[-1][1].stamp_s  # released in stamp order
        if several_stamps and len({(s, m.frame_id) for s, m in batch}) == len(batch):
            return self._update_imus(self._checked_imu_samples(batch, own_stamps=True), True, at_s)
        parts = []
        start = 0
        for end in range(1, len(batch) + 1):
            if end == len(batch) or batch[end][1].stamp_s != batch[start][1].stamp_s:
                checked = self._checked_imu_samples(batch[start:end])
                if checked is not None:
                    parts.append(checked)
                start = end
        if len(parts) == 1:
            return self._update_imus(parts[0], False, at_s)
        return self._update_imus(_fuse_window(parts) if parts else None, True, at_s)

    def _update_imus(self, checked: _CheckedImus | None, windowed: bool, at_s: float | None = None) -> float | None:
        """Predict to the last stamp of ``checked`` (or to ``at_s``, before its first) and update
        with it (stats kept); that stamp, None without samples. ``windowed``: samples of several
        stamps (their own stamps in ``checked.stamps_s``)."""
        if checked is None:
            return None
        stamp_s, imus, gyro, accel = checked.stamp_s, checked.imus, checked.gyro_rad_s, checked.accel_m_s2
        covariance, sources = checked.covariance, checked.sources
        offsets = None
        if windowed:
            assert checked.stamps_s is not None  # a window's samples carry their own stamps
            offsets = checked.stamps_s - stamp_s
            self.stats.windowed_imu_updates += 1
            self.stats.fused_imu_samples += checked.fused
        if at_s is not None:  # alignment.imu_after_frame_s: at the marker frame just before them
            offsets = (np.full((imus.size, 2), stamp_s) if offsets is None else offsets + stamp_s) - at_s
            self.stats.imu_samples_after_frame += imus.size  # one sample per IMU (_FrameFollowers)
            stamp_s = at_s
        with_accel = self.config.variant is Variant.FULL
        if with_accel and self._accel_waits[imus].any():
            # The first update after an initialisation: the IK gave the pose, ż and z̈ are 0. A gyro is
            # linear in ż and sets it; an accelerometer's ω × (ω × r) and ω̇ × r, linearised at ż = 0,
            # ask the pose to explain them (stress 3x, started mid-motion: 3.1° in the first 0.1 s, 0.3°
            # with this).
            with_accel = False
            self._accel_waits[imus] = False
            self.stats.accel_samples_after_init += imus.size
            covariance = np.ascontiguousarray(covariance[:, :3, :3])
        started = time.perf_counter()
        gyro = gyro - self.gyro_bias[imus]
        if accel is not None and self._accel_tracker is not None:
            accel = accel - self.accel_bias[imus]
        if self._realigned[imus].any():
            gyro, accel, covariance = self._realigned_samples(imus, gyro, accel, covariance)
        self.ekf.predict(stamp_s)
        report = self.ekf.update_imus(imus, gyro, accel if with_accel else None, covariance, time_offsets_s=offsets)
        self.stats.numerical_rejections += int(report.rejected_numerics)
        if report.nis.size:  # none when the update was refused before its gate (numerics)
            self.stats.imu_nis_mean = float(np.mean(report.nis) / covariance.shape[1])
        self.stats.imu_noise_scale = self.ekf.imu_noise_scale  # replaced, never changed in place, by the filter
        self.stats.downweighted_imu_samples += report.downweighted
        self.stats.saturated_gyro_samples += report.saturated
        position = {imu: k for k, imu in enumerate(imus.tolist())}
        for i in report.gated:
            self.stats.sources[sources[position[i]]].gated += 1
        self._imu_check.add_imus(checked.stamp_s, imus, gyro)
        self._last_imu_s[imus] = checked.stamp_s if checked.stamps_s is None else checked.stamps_s[:, 1]
        # at gating.gyro_range_rad_s: the IMUs whose windows the bias trackers do not use
        saturated = imus[np.abs(gyro).max(axis=1) >= self.config.filter.gyro_range_rad_s] if report.saturated else None
        if self._bias_tracker is not None:
            self._bias_tracker.add(self._last_imu_s[imus], imus, gyro, report.gated, report.rejected_numerics)
            if saturated is not None:
                self._bias_tracker.taint(saturated)
            if self._bias_tracker.window_due(stamp_s):
                self._bias_tracker.close_window(stamp_s, self.ekf.z)
            else:
                self._apply_bias_window(self._bias_tracker.step())
        if self._accel_tracker is not None and with_accel:
            self._accel_tracker.add(self._last_imu_s[imus], imus, gyro, accel)
            if saturated is not None:
                self._accel_tracker.taint(saturated)
            if self._accel_tracker.window_due(stamp_s):
                self._apply_accel_bias_window(self._accel_tracker.close_window(stamp_s, self.ekf.z, self.ekf.zd))
        if self._interpolation is not None and self.smoother is None:
            self._interpolation.imu_updated(stamp_s, self.ekf)
        self.stats.step_time_s = time.perf_counter() - started
        return stamp_s

    def _checked_imu_samples(self, batch: list[tuple[str, ImuSample]], own_stamps: bool = False) -> _CheckedImus | None:
        """The samples of one stamp the filter may use (each rejection counted), with their noise;
        None when none is (or the variant or the state uses none). ``own_stamps``: a window of
        unsynchronised IMUs (one sample each, in stamp order) checked in one pass, each sample
        at its own stamp."""
        variant = self.config.variant
        with_accel = variant is Variant.FULL
        imus: list[int] = []
        samples: list[ImuSample] = []
        sources: list[str] = []
        for source, sample in batch:
            counters = self.stats.sources[source]
            imu = self.model.imu_index_of(sample.source, sample.frame_id)
            if imu is None:
                self.stats.unknown_imus[sample.frame_id] += 1
                self._warn_once(
                    f"imu {sample.frame_id}",
                    f"IMU frame_id '{sample.frame_id}' is not in the model's IMU set: its samples are ignored",
                )
                self._reject(counters, "unknown IMU")
                continue
            if variant is Variant.MARKERS or not self.ekf.initialised:
                counters.processed += 1
                continue
            if imu in imus:
                self._reject(counters, "duplicate IMU sample at one stamp")
                continue
            if self._dropped_imus[imu]:
                self.stats.dropped_imu_samples += 1
                self._reject(counters, "IMU dropped: it disagrees with its segment")
                continue
            imus.append(imu)
            samples.append(sample)
            sources.append(source)
        if not imus:
            return None
        gyro = np.array([s.angular_velocity_rad_s for s in samples])
        accel = np.array([s.linear_acceleration_m_s2 for s in samples])
        finite = np.isfinite(gyro).all(axis=1) & np.isfinite(accel).all(axis=1)
        for k in np.flatnonzero(~finite):
            self._reject(self.stats.sources[sources[k]], "non-finite IMU sample")
        stamps = np.array([s.stamp_s for s in samples]) if own_stamps else samples[0].stamp_s
        clipped, in_burst = self._clipped(np.array(imus), gyro, accel, stamps)
        clipped &= finite
        in_burst &= finite
        for k in np.flatnonzero(clipped):
            self.stats.saturated_imu_samples += 1
            self._reject(self.stats.sources[sources[k]], "IMU sample clipped at the sensor range")
        for k in np.flatnonzero(in_burst):
            self.stats.clipped_burst_samples += 1
            self._reject(self.stats.sources[sources[k]], "IMU sample in a clipped burst")
        if clipped.any() or in_burst.any():
            tainted = [imus[k] for k in np.flatnonzero(clipped | in_burst)]
            for tracker in (self._bias_tracker, self._accel_tracker):
                if tracker is not None:
                    tracker.taint(tainted)
        finite &= ~clipped & ~in_burst
        if not finite.all():
            keep = np.flatnonzero(finite)
            imus, samples, sources = [imus[k] for k in keep], [samples[k] for k in keep], [sources[k] for k in keep]
            gyro, accel = gyro[keep], accel[keep]
            if isinstance(stamps, np.ndarray):
                stamps = stamps[keep]
            if not imus:
                return None
        for source, sample in zip(sources, samples, strict=True):
            counters = self.stats.sources[source]
            counters.processed += 1
            counters.last_stamp_s = sample.stamp_s
        index = np.array(imus)
        covariance = self._imu_covariance(index, samples, with_accel, sources)
        own = np.repeat(stamps[:, None], 2, axis=1) if isinstance(stamps, np.ndarray) else None
        return _CheckedImus(samples[-1].stamp_s, index, gyro, accel, covariance, sources, own)

    def _use_imu_coordinates(self) -> None:
        """Tell the filter which coordinates an IMU in use informs (its segment's joint): their
        adaptive process noise has its own ceiling (``process_noise.adaptive_max_scale_imu``)."""
        mask = np.zeros(self.model.n, dtype=bool)
        if self.config.variant is not Variant.MARKERS:
            for k, spec in enumerate(self.model.imus):
                if not self._dropped_imus[k]:
                    mask[self.model.segment_coordinates(spec.segment)] = True
        self.ekf.imu_coordinates = mask

    def _realigned_samples(
        self, imus: np.ndarray, gyro_rad_s: np.ndarray, accel_m_s2: np.ndarray, covariance: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The samples (bias-corrected gyro, accelerometer) and their noise in each IMU's calibrated
        frame: ``D ω``, ``C a``, ``blockdiag(D, C) Σ blockdiag(D, C)ᵀ`` with C its realignment and D
        that and its gyro's alignment (imu_check.py)."""
        C, D = self._imu_correction[imus], self._gyro_correction[imus]
        gyro_rad_s = np.einsum("kij,kj->ki", D, gyro_rad_s)
        accel_m_s2 = np.einsum("kij,kj->ki", C, accel_m_s2)
        d = covariance.shape[1]
        block = np.zeros((imus.size, d, d))
        for start in range(0, d, 3):
            block[:, start : start + 3, start : start + 3] = D if start == 0 else C
        return gyro_rad_s, accel_m_s2, block @ covariance @ block.transpose(0, 2, 1)

    def _align_gyro(self, found: GyroAlignment) -> None:
        """Turn an IMU's gyro samples from now on by the alignment the IMU check found (held within
        ``imu_check.gyro_align_max_deg`` of the calibrated mount there: counted, warned)."""
        imu = found.imu
        self._gyro_correction[imu] = found.correction @ self._gyro_correction[imu]
        self._realigned[imu] = True
        self.stats.gyro_alignments += 1
        spec = self.model.imus[imu]
        self.stats.gyro_alignment_deg[spec.name] = found.angle_deg
        if found.clamped:
            self.stats.gyro_alignments_clamped += 1
            self._warn_once(
                f"gyro alignment clamped {spec.name}",
                f"IMU '{spec.name}' (frame_id '{spec.frame_id}'): its gyro's axes fit its segment's turns "
                f"more than {self.config.imu_check.gyro_align_max_deg:g}° (imu_check.gyro_align_max_deg) from its "
                "calibrated mount and are held there: recalibrate it, or check its segment's markers",
            )

    def _realign_imu(self, found: Realignment, stamp_s: float) -> None:
        """Rotate an IMU's samples from now on by the realignment the IMU check found (a strap that
        turned on its segment), counted and warned."""
        self._imu_correction[found.imu] = found.correction @ self._imu_correction[found.imu]
        self._gyro_correction[found.imu] = found.correction @ self._gyro_correction[found.imu]
        self._realigned[found.imu] = True
        self._imu_check.restart_imu(found.imu)
        if self._bias_tracker is not None:
            self._bias_tracker.restart_imu(found.imu)
        if self._accel_tracker is not None:
            self._accel_tracker.restart_imu(found.imu)
        spec = self.model.imus[found.imu]
        self.stats.realigned_imus.setdefault(spec.name, []).append((stamp_s, found.angle_deg))
        self._warn_once(
            f"realigned {spec.name} {len(self.stats.realigned_imus[spec.name])}",
            f"IMU '{spec.name}' (frame_id '{spec.frame_id}') has turned {found.angle_deg:.1f}° on its segment "
            f"'{spec.segment}' since its calibration (a strap that slipped?): its rates fit the segment's markers "
            f"{found.residual_before_rad:.3f} rad per turn off, {found.residual_after_rad:.3f} turned; its samples are "
            f"rotated back from {stamp_s:.3f} s (recalibrate to be sure)",
        )

    def _drop_imu(self, found: Disagreement, stamp_s: float) -> None:
        """Stop using an IMU that measures another segment's rates, or its rotations in another
        IMU's frame (until a new calibration)."""
        self._dropped_imus[found.imu] = True
        self._use_imu_coordinates()
        spec, other = self.model.imus[found.imu], self.model.imus[found.matches]
        self.stats.dropped_imus[spec.name] = stamp_s
        what = "rotation in its configured frame" if found.direction else "rate of turn"
        seen_by = "in the frame of " if found.direction else ""
        self._warn_once(
            f"dropped {spec.name}",
            f"IMU '{spec.name}' (frame_id '{spec.frame_id}') disagrees with its segment '{spec.segment}': its "
            f"{what} is {found.own_error_rad_s:.2f} rad/s off the segment's markers' on average over "
            f"{self.config.imu_check.window_s:g} s, {found.matching_error_rad_s:.2f} rad/s off segment "
            f"'{other.segment}' ({seen_by}IMU '{other.name}'): swapped frame_ids or topics? It is dropped from "
            f"{stamp_s:.3f} s (check the IMU mapping; a new calibration admits it again)",
        )

    def _clipped(
        self, imus: np.ndarray, gyro_rad_s: np.ndarray, accel_m_s2: np.ndarray, stamp_s: float | np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(clipped, in a burst) per sample. Clipped at the sensor's range: an axis above the clip
        thresholds

        - at a standard full scale (±250 … 4000 °/s, ±2 … 32 g, within FULL_SCALE_TOLERANCE:
          an int16 reading at its end is 1 − 2⁻¹⁵ of it) and at the value of the previous sample
          (a clipped register repeats; a fast real signal passes through a full-scale value, a
          foot's gyro through 500 °/s, and one of its samples may land within the tolerance);
        - or at exactly the value of its IMU's two previous samples (held at a range of another
          value: a real signal at speed repeats to the last bit at most once, at a peak, by
          quantisation); that value is then the IMU's range, every later sample at it clipped;

        In a burst: not clipped, but within gating.clip_holdoff_s after a clipped sample of its
        IMU (a burst's samples between its clipped ones are the burst, not the segment's motion).
        """
        cfg = self.config
        raw = np.hstack([gyro_rad_s, accel_m_s2])
        magnitude = np.abs(raw)
        repeats = np.where(raw == self._last_raw_imu[imus], self._imu_repeats[imus] + 1, 0)
        self._imu_repeats[imus] = repeats
        self._last_raw_imu[imus] = raw
        above = magnitude >= self._clip_threshold
        if not above.any():  # the usual stamp: nothing near a range, nothing clipped
            clipped = np.zeros(len(imus), dtype=bool)
            return clipped, stamp_s - self._last_clipped_s[imus] <= cfg.clip_holdoff_s
        held = above & (repeats >= 2)
        if held.any():  # the level it is held at, per IMU and axis kind (gyro, accelerometer)
            level = np.where(held, magnitude, np.inf).reshape(-1, 2, 3).min(axis=2)
            self._clip_level[imus] = np.minimum(self._clip_level[imus], level)
        at_level = magnitude >= (1.0 - FULL_SCALE_TOLERANCE) * np.repeat(self._clip_level[imus], 3, axis=1)
        full_scale = np.abs(magnitude[..., None] / self._full_scales - 1.0) <= FULL_SCALE_TOLERANCE
        clipped = np.any(above & (held | at_level | (full_scale.any(axis=2) & (repeats >= 1))), axis=1)
        in_burst = ~clipped & (stamp_s - self._last_clipped_s[imus] <= cfg.clip_holdoff_s)
        self._last_clipped_s[imus[clipped]] = stamp_s[clipped] if isinstance(stamp_s, np.ndarray) else stamp_s
        return clipped, in_burst

    def _imu_covariance(
        self, imus: np.ndarray, samples: list[ImuSample], with_accel: bool, sources: list[str]
    ) -> np.ndarray:
        """(s, d, d) noise: the configured std, or where the message has a valid covariance that
        covariance with its variances raised to the configured ones where below them.

        A message covariance states the sensor's own noise; the configured std (a floor) also
        covers what the message cannot know: the strap on the skin, the mounting, the model's
        error. ``Σ = Σ_msg + diag(max(0, σ² − diag Σ_msg))`` keeps Σ_msg's correlations and stays
        positive definite. Counted per source: samples of each kind, and those raised. One batch
        of array operations for the stamp's samples."""
        count = len(samples)
        given = [sample.angular_velocity_covariance for sample in samples]
        if with_accel:
            given += [sample.linear_acceleration_covariance for sample in samples]
        use_message = self.config.filter.use_message_covariance and any(c is not None for c in given)
        stacked = np.array([_NO_COVARIANCE if c is None else c for c in given], dtype=float) if use_message else None
        # A driver sends the same covariance in every message: the noise of a stamp with these
        # IMUs and message covariances is remembered (one entry per IMU set of unsynchronised IMUs).
        key = (with_accel, imus.tobytes(), b"" if stacked is None else stacked.tobytes())
        memo = self._imu_noise_memo
        if key in memo:
            covariance, used, raised = memo[key]
        else:
            covariance, used, raised = self._imu_noise(imus, stacked, with_accel)
            covariance.flags.writeable = False  # shared with the next stamps' while unchanged
            if len(memo) >= _IMU_NOISE_MEMO_SIZE:  # message covariances that change every message
                memo.clear()
            memo[key] = (covariance, used, raised)
        for k in range(count):
            counters = self.stats.sources[sources[k]]
            counters.imu = self.model.imu_names[imus[k]]
            if used[k]:
                counters.message_covariance += 1
                counters.raised_to_floor += int(raised[k])
            else:
                counters.configured_std += 1
        return covariance

    def _imu_noise(
        self, imus: np.ndarray, stacked: np.ndarray | None, with_accel: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(covariance (s, d, d), used the message's (s,), raised to the floor (s,)) of
        :meth:`_imu_covariance`; ``stacked``: the gyro then the accelerometer message covariances
        (NaN where a message has none), None when no message covariance is used."""
        d = 6 if with_accel else 3
        count = imus.size
        floor = np.empty((count, d))
        floor[:, :3] = (self._gyro_std[imus] ** 2)[:, None]
        if with_accel:
            floor[:, 3:] = (self._accel_std[imus] ** 2)[:, None]
        covariance = np.zeros((count, d, d))
        used = np.zeros(count, dtype=bool)
        raised = np.zeros(count, dtype=bool)
        diagonal = np.arange(3)
        for kind in range(d // 3):
            block = slice(3 * kind, 3 * kind + 3)
            covariance[:, block, block][:, diagonal, diagonal] = floor[:, block]
            if stacked is None:
                continue
            message = stacked[kind * count : (kind + 1) * count]
            valid = _valid_covariances(message)
            if valid.any():
                message = message[valid]
                variance = message[:, diagonal, diagonal]
                shortfall = np.maximum(floor[valid, block] - variance, 0.0)
                message[:, diagonal, diagonal] = variance + shortfall
                covariance[valid, block, block] = message
                used |= valid
                raised[valid] |= (shortfall > 0.0).any(axis=1)
        return covariance, used, raised

    # ------------------------------------------------------------------ output
    def _estimate(self, stamp_s: float, indices: np.ndarray, measured: np.ndarray) -> Estimate | None:
        """The estimate to publish, or None when the state is not physical (then re-initialised)."""
        ekf = self.ekf
        z, zd, zdd = ekf.z, ekf.zd, ekf.zdd
        mm = self.measurement_model
        mm.update_positions(z)
        predicted = mm.marker_positions()
        # One RNEA pass: the torques, and with output.std their Jacobian for the std of τ.
        if self.config.with_std:
            effort, torque_jacobian = self.dynamics.torques_and_jacobian(z, zd, zdd)
        else:
            effort = self.dynamics.torques(z, zd, zdd)
        # The model's convention (the filter's charts converted, torques in it), before a
        # divergence below resets the charts.
        out = published_state(ekf, effort)
        if ekf.charts:
            self.stats.root_chart_recentrings = 0 if ekf.chart is None else ekf.chart.recentred
            self.stats.joint_chart_recentrings = sum(c.recentred for c in ekf.charts.joints)
            self.stats.singular_outputs = ekf.charts.singular_outputs
        self._published_z = out.position
        implausible = self._implausible(out)
        if implausible is not None:
            self._diverged(*implausible)
            return None
        if self.config.with_std:
            velocity_std, effort_std = output_std(ekf.charts, torque_jacobian, ekf.x, ekf.P, out)
        else:
            velocity_std = effort_std = np.zeros(0)
        estimate = Estimate(
            stamp_s=stamp_s,
            coordinate_names=self.model.coordinate_names,
            position=out.position,
            velocity=out.velocity,
            acceleration=out.acceleration,
            effort=out.effort,
            position_std=out.position_std,
            marker_labels=self._placed_labels,
            marker_positions_m=predicted if self.config.with_estimated_markers else np.zeros((0, 3)),
            velocity_std=velocity_std,
            effort_std=effort_std,
        )
        if self.smoother is not None:  # before a divergence below ends the filter's piece
            self.smoother.register(estimate)
        if indices.size:
            residual = predicted[mm.placed_row[indices]] - measured
            rms = math.sqrt(float(np.einsum("ij,ij->", residual, residual)) / residual.shape[0])
            self.stats.marker_rms_residual_m = rms
            self._check_divergence(rms)
        return estimate

    def _check_divergence(self, rms_m: float) -> None:
        if rms_m > self.config.divergence_rms_m:
            self._divergent_frames += 1
        else:
            self._divergent_frames = 0
            if self.state is not FilterState.WAITING:
                self.state = FilterState.RUNNING
        if self._divergent_frames >= self.config.divergence_frames:
            self._diverged("marker residual", f"{rms_m * 1000:.0f} mm for {self._divergent_frames} frames")

    def _implausible(self, out: OutputState) -> tuple[str, str] | None:
        """(kind, detail) of why the state is not physical: non-finite, or beyond a bound; None if it is."""
        cfg = self.config
        values = (out.position, out.velocity, out.acceleration, out.effort, out.position_std)
        # One reduction per array (a NaN or inf makes the sum non-finite); the elementwise check
        # only to tell a NaN from a sum beyond the float range (then a bound below catches it).
        if not math.isfinite(sum(float(v.sum()) for v in values)) and not all(np.isfinite(v).all() for v in values):
            return "non-finite state", "NaN or inf in the estimate"
        effort = np.abs(out.effort)
        # Rates in the filter's own coordinates: the charts' are bounded where the published
        # Euler rates are not (near the output convention's pole, see root_chart.py).
        checks = (
            ("speed", np.abs(self.ekf.zd).max(initial=0.0), cfg.max_speed, "rad/s or m/s"),
            ("acceleration", np.abs(self.ekf.zdd).max(initial=0.0), cfg.max_acceleration, "rad/s² or m/s²"),
            ("joint torque", effort[~self._root].max(initial=0.0), cfg.max_joint_torque_nm, "N·m"),
            ("root residual", effort[self._root].max(initial=0.0), cfg.max_root_residual, "N or N·m"),
        )
        for kind, value, bound, unit in checks:
            if value > bound:
                return kind, f"{value:.3g} > {bound:g} {unit}"
        return None

    def _diverged(self, kind: str, detail: str) -> None:
        """Re-initialise from the next marker frame near where the filter was; counted by kind."""
        self.state = FilterState.DIVERGED
        self.stats.divergences[kind] += 1
        self._warn_once(f"diverged {kind}", f"{kind} {detail}: filter diverged, re-initialising (first of its kind)")
        if np.isfinite(self._published_z).all():
            self._resume_near = self._published_z.copy()  # the model's convention, as IK gives it
        self.ekf.reset()
        if self._interpolation is not None:
            self._interpolation.reset()
        self.stats.resets += 1
        self.status_message = f"diverged ({kind} {detail}): re-initialising from the next marker frame"
        self._divergent_frames = 0


def _groups(
    released: list[tuple[str, Measurement]], make_followers: Callable[[int], _FrameFollowers] | None = None
) -> list[list[tuple[str, Measurement]]]:
    """Consecutive IMU samples of one stamp as one group; every other measurement alone, but a
    marker frame's group takes the IMU samples just after it that join its update
    (``make_followers``: Pipeline._frame_followers)."""
    groups: list[list[tuple[str, Measurement]]] = []
    followers: _FrameFollowers | None = None
    for index, item in enumerate(released):
        if followers is not None and followers.take(item):
            continue
        previous = groups[-1][-1][1] if groups else None
        measurement = item[1]
        if (
            isinstance(measurement, ImuSample)
            and isinstance(previous, ImuSample)
            and previous.stamp_s == measurement.stamp_s
        ):
            groups[-1].append(item)
        else:
            groups.append([item])
            if make_followers is not None and isinstance(measurement, MarkerFrame):
                followers = followers or make_followers(index)
                followers.start(groups[-1])
    return groups


class _FrameFollowers:
    """alignment.imu_after_frame_s, while released measurements are grouped: after a marker frame,
    each IMU's first sample stamped within ``after_s`` of it and nearer to it than that IMU's
    previous sample joins the frame's group (its update: predicted forward to its stamp), so the
    estimate at the frame has the sample nearest it. A tie keeps the sample before, fused at its own
    stamp: a synchronised IMU that lost its sample at the frame's stamp (before: the one after, moved to
    the frame without the jerk over a sample interval; 20 % of the samples lost at random, stress 2×,
    full variant: torque 0.37 → 0.29 N·m, 0.15 with none lost). Decided on the stamps alone (the previous
    sample: the last one updated with, one still in an open window, or one grouped before), so a
    recording groups alike live, in replay and re-filtered by smooth_lagged_data."""

    def __init__(
        self, model: BodyModel, after_s: float, last_imu_s: np.ndarray, earlier: list[tuple[str, Measurement]]
    ) -> None:
        """``last_imu_s``: each IMU's last sample updated with; ``earlier``: samples not yet (an
        open window)."""
        self._model = model
        self._after_s = after_s
        self._previous_s = last_imu_s.copy()
        self._group: list[tuple[str, Measurement]] | None = None
        self._frame_s = -math.inf
        self._taken: set[int] = set()
        for item in earlier:
            self._noted(item[1])

    def _noted(self, measurement: Measurement) -> tuple[int | None, float]:
        """The model IMU of an IMU sample (None: not one, or unknown) and the stamp of that IMU's
        sample before it; the sample is noted as its latest."""
        if not isinstance(measurement, ImuSample):
            return None, -math.inf
        imu = self._model.imu_index_of(measurement.source, measurement.frame_id)
        if imu is None:
            return None, -math.inf
        previous_s = float(self._previous_s[imu])
        self._previous_s[imu] = max(previous_s, measurement.stamp_s)
        return imu, previous_s

    def start(self, group: list[tuple[str, Measurement]]) -> None:
        """A marker frame's group (its first item) was just formed."""
        self._group, self._frame_s, self._taken = group, group[0][1].stamp_s, set()

    def take(self, item: tuple[str, Measurement]) -> bool:
        """Whether ``item`` joined the frame's group (every IMU sample is noted either way)."""
        measurement = item[1]
        imu, previous_s = self._noted(measurement)
        if imu is None or self._group is None:
            return False
        ahead_s = measurement.stamp_s - self._frame_s
        if ahead_s > self._after_s:
            self._group = None  # past the lookahead: nothing more joins this frame
            return False
        if imu in self._taken or ahead_s >= self._frame_s - previous_s - 1e-9:
            return False
        self._taken.add(imu)
        self._group.append(item)
        return True


@dataclass
class _HistoryStep:
    """What the filter was just before processing ``items`` (for smooth_lagged_data)."""

    stamp_s: float
    items: list[tuple[str, Measurement]]
    filter: FilterSnapshot
    wrenches: dict[str, np.ndarray]
    flags: tuple[FilterState, str, int, float, float]  # ..., last marker / output stamp
    last_imu_s: np.ndarray  # each IMU's last sample stamp (alignment.imu_after_frame_s)
    accel_waits: np.ndarray  # the IMUs not updated since the last initialisation
    accel_bias: tuple[np.ndarray, tuple] | None  # the accelerometer biases and their tracker's state (accel_bias.py)


@dataclass
class _CheckedImus:
    """The usable IMU samples of one stamp or window (Pipeline._checked_imu_samples, _fuse_window)."""

    stamp_s: float
    imus: np.ndarray  # model IMU indices
    gyro_rad_s: np.ndarray  # (s, 3), bias not removed
    accel_m_s2: np.ndarray  # (s, 3)
    covariance: np.ndarray  # (s, d, d)
    sources: list[str]
    # (s, 2): each gyro's and accelerometer's own stamp (≤ stamp_s, the last); None: all at stamp_s
    stamps_s: np.ndarray | None = None
    fused: int = 0  # samples fused with a later one of their IMU (_fuse_window)


def _fuse_window(parts: list[_CheckedImus]) -> _CheckedImus:
    """The stamps of one IMU window fused (Pipeline._process_imus): per IMU, in order of first
    appearance, the mean gyro at its mean stamp and the latest accelerometer at its own.

    The gyro's mean over k samples is its value at their mean stamp to second order, with the
    variance of a mean, ``Σ_j Σ_gyro,j / k²``. The accelerometer is not averaged: the plant's
    z̈ is constant between samples, so a mean predicted at its mean stamp misses the jerk
    over half the window (measured, ``docs/benchmarks.md``); its latest sample keeps its own noise.
    """
    last = parts[-1]
    if all(np.array_equal(p.imus, last.imus) for p in parts):  # synchronised IMUs: k samples each
        samples = float(len(parts))
        covariance = last.covariance.copy()
        covariance[:, :3, :3] = np.sum([p.covariance[:, :3, :3] for p in parts], axis=0) / (samples * samples)
        gyro_stamp = np.full(last.imus.size, sum(p.stamp_s for p in parts) / samples)
        stamps = np.column_stack([gyro_stamp, np.full(last.imus.size, last.stamp_s)])
        gyro = np.mean([p.gyro_rad_s for p in parts], axis=0)
        fused = (len(parts) - 1) * last.imus.size
        return _CheckedImus(last.stamp_s, last.imus, gyro, last.accel_m_s2, covariance, last.sources, stamps, fused)
    imus_all = np.concatenate([p.imus for p in parts])
    unique, first, inverse, counts = np.unique(imus_all, return_index=True, return_inverse=True, return_counts=True)
    order = np.argsort(first)  # first appearance, as a stamp's samples come
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    slot = rank[inverse]
    k = counts[order].astype(float)
    stamps_all = np.concatenate([np.full(p.imus.size, p.stamp_s) for p in parts])
    covariance_all = np.concatenate([p.covariance for p in parts])
    d = covariance_all.shape[1]
    gyro = np.zeros((order.size, 3))
    gyro_stamp = np.zeros(order.size)
    covariance = np.zeros((order.size, d, d))
    np.add.at(gyro, slot, np.concatenate([p.gyro_rad_s for p in parts]))
    np.add.at(gyro_stamp, slot, stamps_all)
    np.add.at(covariance[:, :3, :3], slot, covariance_all[:, :3, :3])
    covariance[:, :3, :3] /= (k * k)[:, None, None]
    latest = np.full(order.size, -1)
    np.maximum.at(latest, slot, np.arange(slot.size))  # each IMU's last sample (the parts are in stamp order)
    accel = np.concatenate([p.accel_m_s2 for p in parts])[latest]
    covariance[:, 3:, 3:] = covariance_all[latest, 3:, 3:]
    sources_all = [source for p in parts for source in p.sources]
    sources = [sources_all[int(first[j])] for j in order]
    stamps = np.column_stack([gyro_stamp / k, stamps_all[latest]])
    fused = imus_all.size - unique.size
    return _CheckedImus(last.stamp_s, unique[order], gyro / k[:, None], accel, covariance, sources, stamps, fused)


def _same_content(a: Measurement, b: Measurement) -> bool:
    """Two measurements of one sender carry the same data (a duplicated message)."""
    if isinstance(a, MarkerFrame) and isinstance(b, MarkerFrame):
        return a.labels == b.labels and np.array_equal(a.positions_m, b.positions_m, equal_nan=True)
    if isinstance(a, ImuSample) and isinstance(b, ImuSample):
        return np.array_equal(a.angular_velocity_rad_s, b.angular_velocity_rad_s, equal_nan=True) and np.array_equal(
            a.linear_acceleration_m_s2, b.linear_acceleration_m_s2, equal_nan=True
        )
    if isinstance(a, WrenchSample) and isinstance(b, WrenchSample):
        return np.array_equal(a.force_n, b.force_n, equal_nan=True) and np.array_equal(
            a.torque_nm, b.torque_nm, equal_nan=True
        )
    return False


#: Distinct (IMU set, message covariances) noise blocks remembered: one per IMU of unsynchronised IMUs.
_IMU_NOISE_MEMO_SIZE = 64

#: What an absent message covariance stacks as (never valid).
_NO_COVARIANCE = np.full((3, 3), np.nan)


def _valid_covariances(covariances: np.ndarray) -> np.ndarray:
    """Which (s, 3, 3) message covariances we may use: finite, positive diagonal, symmetric
    (|c_ij − c_ji| ≤ 1e-9 c_ii of the row's diagonal)."""
    c = covariances.reshape(-1, 9)
    with np.errstate(invalid="ignore"):
        return (
            np.isfinite(c).all(axis=1)
            & (c[:, 0] > 0.0)
            & (c[:, 4] > 0.0)
            & (c[:, 8] > 0.0)
            & (np.abs(c[:, 1] - c[:, 3]) <= 1e-9 * c[:, 0])
            & (np.abs(c[:, 2] - c[:, 6]) <= 1e-9 * c[:, 0])
            & (np.abs(c[:, 5] - c[:, 7]) <= 1e-9 * c[:, 4])
        )


def _clock_label(names: tuple[str, ...]) -> str:
    """An IMU clock by its IMUs: ``a`` or ``a+b+c`` (``a+4 more`` beyond three)."""
    return "+".join(names) if len(names) <= 3 else f"{names[0]}+{len(names) - 1} more"
