"""Simulated recording sessions: noisy markers, IMUs and force plates with exact ground truth.

:func:`simulate_session` samples a :class:`~biomech_ekf.simulation.motion.Motion` of a body model
and produces what a lab would record, through the very sensor models the filter uses
(:class:`~biomech_ekf.observation.measurement_model.MeasurementModel`):

* markers at ``marker_rate_hz`` (stamps ``k / rate`` from 0): ``marker_positions()`` plus
  white Gaussian noise (``marker_noise_m`` per axis); occluded markers are NaN rows. Markers
  vanish at random (``dropout_probability`` per marker per frame) and during scheduled gaps.
  The cluster markers of the IMUs (``ImuSpec.cluster_m``) are simulated too (labels after the
  model's markers) unless ``include_cluster_markers`` is off; markers without a known
  position in their segment are not simulated.
* IMUs at ``imu_rate_hz`` (stamps ``imu_time_offset_s + k / rate``, shared by every IMU; with
  ``imu_phase_spread_s`` > 0 the IMUs are not synchronised: IMU s is sampled and stamped
  ``s · imu_phase_spread_s / len(imus)`` later than that; every IMU stamp ``imu_stamp_delay_s``
  later than the instant it samples, an IMU clock behind the mocap's):
  ``gyro()`` + a constant per-IMU bias + white noise, ``accel()`` + white noise (REP 145: at
  rest the accelerometer reads +9.81 m/s² along world-up).
* force plates (``force_plates``): one plate per foot, see :func:`plate_wrenches`.

Ground truth: z, ż, z̈ and τ at the marker stamps and at the IMU stamps (:class:`Trajectory`),
the true gyro biases, the gaps as (label set, start, end) and the still window.

Inverse dynamics and the root residual
--------------------------------------
τ = RNEA(q, ż, z̈, f_ext) is the generalised force that produces the motion. Its root entries
(the 6 coordinates of the massless root chain) are the *root residual*: the force and moment an
invisible actuator between the world and the pelvis would have to supply. Without external
forces the residual is the whole gravity + momentum-change wrench; with force plates that
explain the motion it is zero. In a real lab a non-zero residual measures the inconsistency of
kinematics, inertial parameters and measured ground reaction forces.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from biomech_ekf.errors import ConfigError
from biomech_ekf.evaluation import TimeSeries
from biomech_ekf.measurements import ImuSample, MarkerFrame, Measurement, WrenchSample
from biomech_ekf.model.body_model import GROUP_JOINT, BodyModel, ImuSpec
from biomech_ekf.observation.measurement_model import MeasurementModel
from biomech_ekf.simulation.motion import Motion
from biomech_ekf.simulation.subject import (
    STRAP_FRACTION,
    STRAP_ROTATION_RAD_PER_M,
    SoftTissue,
    perturbed_subject,
    soft_tissue,
)

_WORLD = pin.ReferenceFrame.WORLD

#: A scheduled marker gap: (what, start_s, duration_s); ``what`` is a segment name, a marker
#: label, ``"half"`` (a seeded random half of the model's markers), ``"all"``, or a list of
#: labels.
GapSpec = tuple[str | Sequence[str], float, float]


@dataclass(frozen=True)
class SimulationConfig:
    """What to simulate. Units: s, Hz, m, rad/s, m/s².

    ``gyro_bias_rad_s`` is the largest bias magnitude: each IMU gets a constant bias of random
    direction and a magnitude uniform in [0.5, 1] × this value (``gyro_bias=False``: none).
    ``force_plate_segments`` maps plate name → foot segment (default ``left: l_foot``,
    ``right: r_foot`` when both exist, else every segment whose name holds ``foot``).
    ``force_plate_rate_hz`` None samples the plates at the marker stamps.
    ``still_s``, ``onset_s``, ``stride_s``, ``speed_m_s``, ``motion_style`` (``"auto"``,
    ``"gait"``, ``"generic"`` or ``"stress"``), ``start_pose``, ``amplitude_scale``,
    ``speed_factor`` (multiplies every oscillation frequency) and ``beyond_limits_rad`` (how far
    past the URDF joint limits the truth may go) configure the :class:`Motion` (unless one is
    passed to :func:`simulate_session`). ``marker_placement_m`` (RMS marker placement error),
    ``segment_scale_fraction`` (segment lengths within ±this share) and ``soft_tissue_m``
    (soft-tissue artefact RMS; ``strap_fraction`` and ``strap_rotation_rad_per_m`` size the IMU
    straps' share of it) make the subject differ from the model
    (:mod:`biomech_ekf.simulation.subject`); all 0: the subject is the model.
    ``accel_axis_error`` gives each accelerometer a reading ``(I + E) a`` with E's entries drawn with
    this std (sensitivity on the diagonal, cross-axis off it: a MEMS part's 1-3 %; 0: exact);
    ``accel_bias_m_s2`` a constant bias of random direction and a magnitude uniform in [0.5, 1] × this
    value (a MEMS part's 0.05-0.2 m/s² after its factory calibration; 0: none).
    Every random stream (motion, biases, noises, dropouts, the ``"half"`` gaps, the subject, the
    soft tissue, the accelerometer axes) derives from ``seed``, each independently of the others.
    """

    duration_s: float = 10.0
    marker_rate_hz: float = 100.0
    imu_rate_hz: float = 200.0
    marker_noise_m: float = 0.001
    gyro_noise_rad_s: float = 0.005
    accel_noise_m_s2: float = 0.05
    accel_axis_error: float = 0.0  # std of each entry of an accelerometer's (I + E) a: scale and cross-axis errors
    accel_bias_m_s2: float = 0.0  # largest constant accelerometer bias (random direction)
    gyro_bias_rad_s: float = 0.02
    gyro_bias: bool = True
    dropout_probability: float = 0.01
    gaps: tuple[GapSpec, ...] = ()
    imu_time_offset_s: float = 0.0
    imu_phase_spread_s: float = 0.0
    # IMU header stamps this much later than the instant sampled: an IMU clock behind the mocap's
    # (calibrate --time-offsets finds -imu_stamp_delay_s; the truth keeps the sampling instants)
    imu_stamp_delay_s: float = 0.0
    force_plates: bool = False
    force_plate_segments: Mapping[str, str] | None = None
    force_plate_rate_hz: float | None = None
    include_cluster_markers: bool = True
    world_frame: str = "world"
    still_s: float = 2.5
    onset_s: float = 1.0
    stride_s: float = 1.1
    speed_m_s: float | None = None
    motion_style: str = "auto"
    start_pose: Mapping[str, float] | None = None
    amplitude_scale: float = 1.0
    speed_factor: float = 1.0
    beyond_limits_rad: float = 0.0
    marker_placement_m: float = 0.0
    segment_scale_fraction: float = 0.0
    soft_tissue_m: float = 0.0
    strap_fraction: float = STRAP_FRACTION
    strap_rotation_rad_per_m: float = STRAP_ROTATION_RAD_PER_M
    seed: int = 0

    def validate(self) -> None:
        """ConfigError for a value that cannot be simulated."""
        positive = {
            "duration_s": self.duration_s,
            "marker_rate_hz": self.marker_rate_hz,
            "imu_rate_hz": self.imu_rate_hz,
            "speed_factor": self.speed_factor,
        }
        if self.force_plate_rate_hz is not None:
            positive["force_plate_rate_hz"] = self.force_plate_rate_hz
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"simulation: {name} = {value} must be a positive number.")
        for name in (
            "marker_noise_m",
            "gyro_noise_rad_s",
            "accel_noise_m_s2",
            "accel_axis_error",
            "accel_bias_m_s2",
            "gyro_bias_rad_s",
            "amplitude_scale",
            "beyond_limits_rad",
            "marker_placement_m",
            "soft_tissue_m",
            "strap_fraction",
            "strap_rotation_rad_per_m",
            "imu_phase_spread_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"simulation: {name} = {value} must be >= 0.")
        if not 0.0 <= self.segment_scale_fraction < 0.5:
            raise ConfigError(
                f"simulation: segment_scale_fraction = {self.segment_scale_fraction} must be in [0, 0.5) "
                "(0.05: segment lengths within ±5 %)."
            )
        if not (math.isfinite(self.imu_stamp_delay_s) and abs(self.imu_stamp_delay_s) < 1.0):
            raise ConfigError(f"simulation: imu_stamp_delay_s = {self.imu_stamp_delay_s} must be within ±1 s.")
        if not 0.0 <= self.dropout_probability < 1.0:
            raise ConfigError(f"simulation: dropout_probability = {self.dropout_probability} must be in [0, 1).")
        for gap in self.gaps:
            if len(gap) != 3 or float(gap[2]) < 0.0:
                raise ConfigError(
                    f"simulation: gap {gap!r} must be (segment | 'half' | 'all' | labels, start_s, duration_s >= 0)."
                )


@dataclass
class Trajectory:
    """Ground truth at a set of stamps: (T,) times, (T, n) z, ż, z̈ and τ."""

    times: np.ndarray
    z: np.ndarray
    zd: np.ndarray
    zdd: np.ndarray
    tau: np.ndarray


@dataclass
class SimulatedSession:
    """A simulated recording and its ground truth (see the module docstring).

    ``wrench_times`` (P,), ``wrenches`` {plate: (P, 6) force then moment, world frame about the
    world origin}; ``marker_truth_m`` (T, k, 3): the noise-free marker positions of
    ``marker_labels``; ``gaps``: (label set, start_s, end_s), a frame at t is occluded for
    start ≤ t < end; ``still_window``: (start_s, end_s) of the motionless standing;
    ``subject``: the model the truth was simulated on (the given model unless the config makes
    the subject differ, :mod:`biomech_ekf.simulation.subject`; its IMUs are the true IMU poses);
    ``soft_tissue_m`` (T, k, 3): the part of ``marker_truth_m`` that is soft-tissue artefact
    (skin motion, and the strap motion of the cluster markers; world frame; (0, k, 3) without).
    """

    model_name: str
    config: SimulationConfig
    coordinate_names: tuple[str, ...]
    marker_labels: tuple[str, ...]
    imu_names: tuple[str, ...]
    imu_frame_ids: tuple[str, ...]
    imu_topics: tuple[str, ...]
    marker_truth: Trajectory
    imu_truth: Trajectory
    marker_truth_m: np.ndarray
    marker_frames: list[MarkerFrame]
    imu_samples: list[ImuSample]
    wrench_samples: list[WrenchSample]
    gyro_biases: dict[str, np.ndarray]
    gaps: list[tuple[frozenset[str], float, float]]
    still_window: tuple[float, float]
    plate_segments: dict[str, str] = field(default_factory=dict)
    wrench_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    wrenches: dict[str, np.ndarray] = field(default_factory=dict)
    accel_biases: dict[str, np.ndarray] = field(default_factory=dict)  # the accelerometers' constant biases
    motion: Motion | None = None
    subject: BodyModel | None = None
    soft_tissue_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))

    @property
    def measurements(self) -> list[Measurement]:
        """Every MarkerFrame, ImuSample and WrenchSample in stamp order (stable: markers, then
        IMUs in model order, then plates at equal stamps)."""
        items: list[Measurement] = [*self.marker_frames, *self.imu_samples, *self.wrench_samples]
        order = sorted(range(len(items)), key=lambda i: (items[i].stamp_s, i))
        return [items[i] for i in order]

    def truth_series(self) -> TimeSeries:
        """The truth (z, ż, z̈, τ) at the marker stamps, as a TimeSeries to score estimates against."""
        truth = self.marker_truth
        return TimeSeries(truth.times, self.coordinate_names, truth.z, truth.zd, truth.zdd, truth.tau)


# ---------------------------------------------------------------------- helpers
def _stamps(rate_hz: float, duration_s: float, offset_s: float = 0.0) -> np.ndarray:
    """offset + k / rate for every k with 0 <= stamp < duration."""
    first = math.ceil(-offset_s * rate_hz - 1e-9)
    last = math.ceil((duration_s - offset_s) * rate_hz - 1e-9)
    return offset_s + np.arange(first, last) / rate_hz


def default_plate_segments(model: BodyModel) -> dict[str, str]:
    """Plate name → segment: ``left``/``right`` on ``l_foot``/``r_foot``, else every ``*foot*``."""
    if "l_foot" in model.segments and "r_foot" in model.segments:
        return {"left": "l_foot", "right": "r_foot"}
    return {s: s for s in model.segments if "foot" in s.lower()}


def _plate_side(segment: str) -> int | None:
    """0 for a left segment (``l_``/``left_`` prefix), 1 for a right one, else None."""
    match = re.match(r"^(l|left|r|right)_", segment, re.IGNORECASE)
    if not match:
        return None
    return 1 if match.group(1).lower().startswith("r") else 0


class _Dynamics:
    """RNEA with plate wrenches that cancel the root residual (see :func:`plate_wrenches`)."""

    def __init__(self, model: BodyModel, motion: Motion, plates: Mapping[str, str]) -> None:
        self.model = model
        self.motion = motion
        self.pm = model.pin_model
        self.data = model.create_data()
        self.plates = dict(plates)
        self.root = np.array([i for i, g in enumerate(model.coordinate_groups) if g != GROUP_JOINT], dtype=int)
        self.plate_frames = [model.segments[s] for s in self.plates.values()]
        self.plate_joints = [int(self.pm.frames[f].parentJoint) for f in self.plate_frames]
        sides = [_plate_side(s) for s in self.plates.values()]
        two_feet = sorted(x for x in sides if x is not None) == [0, 1]
        self.sides = sides if two_feet else [None] * len(sides)

    def weights(self, t: float) -> np.ndarray:
        """Share of the total external wrench carried by each plate at ``t`` (sums to 1)."""
        count = len(self.plates)
        if not count:
            return np.zeros(0)
        if self.sides[0] is None:
            return np.full(count, 1.0 / count)
        left_right = self.motion.stance_weights(t)
        return np.array([left_right[side] for side in self.sides])

    def __call__(self, t: float, z: np.ndarray, zd: np.ndarray, zdd: np.ndarray) -> tuple:
        """(τ, plate wrenches (P, 6) in the world frame about its origin, force then moment)."""
        q = self.model.q_from_z(z)
        pm, data = self.pm, self.data
        tau0 = pin.rnea(pm, data, q, zd, zdd).copy()
        if not self.plates:
            return tau0, np.zeros((0, 6))
        if not self.root.size:  # fixed base: the world takes every load, the plates none
            return tau0, np.zeros((len(self.plates), 6))
        pin.computeJointJacobians(pm, data, q)
        pin.updateFramePlacements(pm, data)
        jacobian = pin.getFrameJacobian(pm, data, self.plate_frames[0], _WORLD)[:, self.root]
        total, *_ = np.linalg.lstsq(jacobian.T, tau0[self.root], rcond=None)
        force, moment = total[:3], total[3:]
        weights = self.weights(t)
        # Each plate takes its share of the force at the point on the floor below its foot; the
        # remaining moment is shared by the same weights, so the plates sum to the total.
        points = np.array([data.oMf[f].translation * (1.0, 1.0, 0.0) for f in self.plate_frames])
        shares = weights[:, None] * force[None]
        rest = moment - np.sum(np.cross(points, shares), axis=0)
        wrenches = np.hstack([shares, np.cross(points, shares) + weights[:, None] * rest[None]])
        fext = [pin.Force.Zero() for _ in range(pm.njoints)]
        for joint, wrench in zip(self.plate_joints, wrenches, strict=True):
            world = pin.Force(wrench[:3], wrench[3:])
            fext[joint] = fext[joint] + data.oMi[joint].actInv(world)
        tau = pin.rnea(pm, data, q, zd, zdd, fext).copy()
        return tau, wrenches


def plate_wrenches(
    model: BodyModel, motion: Motion, times: np.ndarray, plates: Mapping[str, str] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Plate wrenches consistent with the dynamics, and the joint torques they imply.

    At each time: τ₀ = RNEA(q, ż, z̈) without external forces; its root entries τ_root are
    explained by one total external wrench W (world frame, about the world origin) with
    J_rootᵀ W = τ_root, J_root the root columns of the WORLD-frame Jacobian of a foot (identical
    for every body below the root). W is shared between the plates by the stance weights of
    the gait phase (:meth:`Motion.stance_weights`; single support: one foot carries all,
    double support: a smooth blend; standing: half each; plates other than a left/right pair
    share equally): plate k gets force w_k F applied at the floor point below its foot plus
    the share w_k of the remaining moment, so the plates sum to W. Then
    τ = RNEA(q, ż, z̈, f_ext) has a zero root residual (to rounding).

    Returns (τ (T, n), wrenches (T, P, 6): force (N) then moment (N·m) about the world origin,
    in the world frame, i.e. the force plate frame is the world frame).
    """
    plates = default_plate_segments(model) if plates is None else dict(plates)
    dynamics = _Dynamics(model, motion, plates)
    z, zd, zdd = motion(np.asarray(times, dtype=float))
    taus, wrenches = [], []
    for k, t in enumerate(np.asarray(times, dtype=float)):
        tau, wrench = dynamics(float(t), z[k], zd[k], zdd[k])
        taus.append(tau)
        wrenches.append(wrench)
    return np.array(taus).reshape(len(z), model.n), np.array(wrenches).reshape(len(z), len(plates), 6)


def _strap_placement(spec: ImuSpec, translation_m: np.ndarray, rotation_rad: np.ndarray) -> pin.SE3:
    """The IMU's pose in its segment with its strap moved: (exp(θ) A̅_s, r̅_s + d)."""
    return pin.SE3(pin.exp3(rotation_rad) @ spec.rotation, np.asarray(spec.position_m, dtype=float) + translation_m)


class _Straps:
    """Gyro and accelerometer of IMUs whose strap moves on the segment (soft tissue).

    The IMU pose in its segment is ``(E A̅_s, r̅_s + d)`` with ``E = exp(θ)``, ``d`` and ``θ``
    linear in z (:class:`~biomech_ekf.simulation.subject.SoftTissue`), so ḋ, d̈, θ̇ are exact.
    With the segment frame's LOCAL velocity ``(v, ω)`` and spatial acceleration ``(a, α)``, the
    point ``r = r̅_s + d`` has the classical acceleration (segment frame)
    ``a + ω×v + α×r + ω×(ω×r) + 2 ω×ḋ + d̈``; the accelerometer reads it minus gravity, in the
    IMU frame; the gyro reads ``(E A̅_s)ᵀ ω + A̅_sᵀ J_r(θ) θ̇`` (J_r the right Jacobian of exp,
    ``pin.Jexp3``).
    """

    def __init__(self, model: BodyModel, tissue: SoftTissue, z: np.ndarray, zd: np.ndarray, zdd: np.ndarray) -> None:
        self.model = model
        self.frames = [model.segments[spec.segment] for spec in model.imus]
        self.d = tissue.strap_translation_m(z)
        self.theta = tissue.strap_rotation_rad(z)
        self.dd, self.thetad = tissue.strap_rates(zd)
        self.ddd = tissue.strap_rates(zdd)[0]
        self.gravity = np.asarray(model.pin_model.gravity.linear, dtype=float)

    def readings(self, measure: MeasurementModel, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(gyro (s, 3), accel (s, 3)) at sample k, after ``measure.update`` at that sample."""
        pm, data = self.model.pin_model, measure.data
        gyro, accel = [], []
        for s, (spec, frame) in enumerate(zip(self.model.imus, self.frames, strict=True)):
            velocity = pin.getFrameVelocity(pm, data, frame, pin.LOCAL)
            acceleration = pin.getFrameAcceleration(pm, data, frame, pin.LOCAL)
            rotation = data.oMi[pm.frames[frame].parentJoint].rotation @ pm.frames[frame].placement.rotation
            v, w, a, alpha = velocity.linear, velocity.angular, acceleration.linear, acceleration.angular
            r = np.asarray(spec.position_m, dtype=float) + self.d[k, s]
            point = a + np.cross(w, v) + np.cross(alpha, r) + np.cross(w, np.cross(w, r))
            point = point + 2.0 * np.cross(w, self.dd[k, s]) + self.ddd[k, s]
            imu_rotation = pin.exp3(self.theta[k, s]) @ spec.rotation
            accel.append(imu_rotation.T @ (point - rotation.T @ self.gravity))
            gyro.append(imu_rotation.T @ w + spec.rotation.T @ (pin.Jexp3(self.theta[k, s]) @ self.thetad[k, s]))
        return np.array(gyro), np.array(accel)


def _resolve_gaps(
    config: SimulationConfig,
    model: BodyModel,
    labels: tuple[str, ...],
    segment_of: dict[str, str],
    rng: np.random.Generator,
) -> list[tuple[frozenset[str], float, float]]:
    gaps = []
    model_labels = [m.label for m in model.placed_markers()]
    for what, start, duration in config.gaps:
        if isinstance(what, str):
            if what == "half":
                chosen = rng.choice(len(model_labels), size=len(model_labels) // 2, replace=False)
                selected = {model_labels[i] for i in chosen}
            elif what == "all":
                selected = set(labels)
            elif what in model.segments:
                selected = {lb for lb in labels if segment_of[lb] == what}
            elif what in labels:
                selected = {what}
            else:
                raise ConfigError(
                    f"simulation: gap {what!r} is neither a segment, a marker label, 'half' nor "
                    f"'all'; segments: {', '.join(sorted(model.segments))}."
                )
        else:
            selected = {str(x) for x in what}
            unknown = sorted(selected - set(labels))
            if unknown:
                raise ConfigError(f"simulation: gap labels {unknown} are not simulated markers.")
        gaps.append((frozenset(selected), float(start), float(start) + float(duration)))
    return gaps


# ---------------------------------------------------------------------- simulation
def simulate_session(
    model: BodyModel, config: SimulationConfig | None = None, motion: Motion | None = None
) -> SimulatedSession:
    """Simulate a recording of ``model`` (see the module docstring); ``motion`` overrides the
    motion configured in ``config``."""
    config = SimulationConfig() if config is None else config
    config.validate()
    streams = np.random.SeedSequence(config.seed).spawn(11)  # a child's stream does not depend on the count
    (
        motion_rng,
        bias_rng,
        marker_rng,
        dropout_rng,
        gyro_rng,
        accel_rng,
        gap_rng,
        subject_rng,
        tissue_rng,
        axis_rng,
        accel_bias_rng,
    ) = (np.random.default_rng(s) for s in streams)
    if config.segment_scale_fraction > 0.0 or config.marker_placement_m > 0.0:
        # from here on ``model`` is the subject: truth and sensors come from it
        model = perturbed_subject(model, config.segment_scale_fraction, config.marker_placement_m, subject_rng).model
    if motion is None:
        motion = Motion(
            model,
            still_s=config.still_s,
            onset_s=config.onset_s,
            stride_s=config.stride_s,
            speed_m_s=config.speed_m_s,
            style=config.motion_style,
            start_pose=config.start_pose,
            amplitude_scale=config.amplitude_scale,
            seed=int(motion_rng.integers(2**31)),
            speed_factor=config.speed_factor,
            beyond_limits_rad=config.beyond_limits_rad,
        )
    plates: dict[str, str] = {}
    if config.force_plates:
        plates = (
            default_plate_segments(model) if config.force_plate_segments is None else dict(config.force_plate_segments)
        )
        if not plates:
            raise ConfigError(
                f"simulation: force_plates is on but model {model.name!r} has no foot segment; "
                "give force_plate_segments {plate name: segment}."
            )
        missing = sorted(s for s in plates.values() if s not in model.segments)
        if missing:
            raise ConfigError(
                f"simulation: force plate segments {missing} are not segments of {model.name!r}; "
                f"use some of: {', '.join(sorted(model.segments))}."
            )
    dynamics = _Dynamics(model, motion, plates)
    measure = MeasurementModel(model)
    pm = model.pin_model

    # --- marker set: model markers with a position, then IMU cluster markers
    placed = [model.markers[i] for i in measure.placed_marker_indices]
    labels = [m.label for m in placed]
    segment_of = {m.label: m.segment for m in placed}
    # (joint, joint→IMU placement, IMU index, point)
    clusters: list[tuple[int, pin.SE3, int, np.ndarray]] = []
    if config.include_cluster_markers:
        for s, spec in enumerate(model.imus):
            frame = pm.frames[model.segments[spec.segment]]
            placement = frame.placement * spec.placement
            for label, point in spec.cluster_m.items():
                if label in segment_of:
                    raise ConfigError(f"simulation: cluster marker {label!r} is also a model marker.")
                labels.append(label)
                segment_of[label] = spec.segment
                clusters.append((int(frame.parentJoint), placement, s, np.asarray(point, dtype=float)))
    labels_t = tuple(labels)
    gaps = _resolve_gaps(config, model, labels_t, segment_of, gap_rng)

    # --- truth at the marker stamps
    t_markers = _stamps(config.marker_rate_hz, config.duration_s)
    z, zd, zdd = motion(t_markers)
    tissue = None
    if config.soft_tissue_m > 0.0:
        steady = t_markers >= motion.still_s + motion.onset_s
        z_start = motion(np.zeros(1))[0][0]
        z_steady = z[steady] if steady.any() else z
        tissue = soft_tissue(
            model,
            [m.segment for m in placed],
            z_start,
            z_steady,
            config.soft_tissue_m,
            tissue_rng,
            config.strap_fraction,
            config.strap_rotation_rad_per_m,
        )
        skin = tissue.marker_displacements_m(z)
        strap_d, strap_theta = tissue.strap_translation_m(z), tissue.strap_rotation_rad(z)
        marker_joints = [int(pm.frames[model.segments[m.segment]].parentJoint) for m in placed]
        marker_frame_rotations = np.array([pm.frames[model.segments[m.segment]].placement.rotation for m in placed])
        imu_frames = [pm.frames[model.segments[spec.segment]].placement for spec in model.imus]
    tau_m = np.empty_like(z)
    truth_m = np.empty((len(t_markers), len(labels_t), 3))
    tissue_m = np.zeros_like(truth_m) if tissue is not None else np.zeros((0, len(labels_t), 3))
    same_plate_stamps = config.force_plate_rate_hz is None
    marker_wrenches = np.zeros((len(t_markers), len(plates), 6))
    for k, t in enumerate(t_markers):
        measure.update(z[k], zd[k], zdd[k])
        positions = measure.marker_positions()
        extra = [(measure.data.oMi[j] * placement).act(p) for j, placement, _, p in clusters]
        if tissue is not None:
            joint_rotations = np.array([measure.data.oMi[j].rotation for j in marker_joints]).reshape(-1, 3, 3)
            skin_world = np.einsum("kab,kbc,kc->ka", joint_rotations, marker_frame_rotations, skin[k])
            strap = [_strap_placement(spec, strap_d[k, s], strap_theta[k, s]) for s, spec in enumerate(model.imus)]
            strapped = [(measure.data.oMi[j] * imu_frames[s] * strap[s]).act(p) for j, _, s, p in clusters]
            tissue_m[k] = np.vstack([skin_world, np.array(strapped).reshape(-1, 3) - np.array(extra).reshape(-1, 3)])
            positions, extra = positions + skin_world, strapped
        if clusters:
            positions = np.vstack([positions, np.array(extra)])
        truth_m[k] = positions
        tau_m[k], marker_wrenches[k] = dynamics(float(t), z[k], zd[k], zdd[k])
    marker_truth = Trajectory(t_markers, z, zd, zdd, tau_m)

    noisy = truth_m + marker_rng.normal(0.0, config.marker_noise_m, truth_m.shape)
    occluded = dropout_rng.random(truth_m.shape[:2]) < config.dropout_probability
    column = {label: i for i, label in enumerate(labels_t)}
    for selected, start, end in gaps:
        rows = (t_markers >= start) & (t_markers < end)
        cols = np.array([column[lb] for lb in selected], dtype=np.intp)
        occluded[np.ix_(rows, cols)] = True
    noisy[occluded] = np.nan
    marker_frames = [
        MarkerFrame(float(t), labels_t, noisy[k].copy(), frame_id=config.world_frame) for k, t in enumerate(t_markers)
    ]

    # --- IMUs
    n_imu = len(model.imus)
    t_imu = _stamps(config.imu_rate_hz, config.duration_s, config.imu_time_offset_s)
    zi, zdi, zddi = motion(t_imu)
    tau_i = np.array([dynamics(float(t), zi[k], zdi[k], zddi[k])[0] for k, t in enumerate(t_imu)])
    imu_truth = Trajectory(t_imu, zi, zdi, zddi, tau_i.reshape(zi.shape))
    # Each IMU's sample times: shared, or (unsynchronised) its own phase; one pass per phase.
    phase = np.arange(n_imu) * (config.imu_phase_spread_s / max(n_imu, 1))
    imu_times = t_imu[:, None] + phase[None, :]  # (samples, s)
    gyro = np.empty((len(t_imu), n_imu, 3))
    accel = np.empty((len(t_imu), n_imu, 3))
    for offset in np.unique(phase) if n_imu else ():
        columns = np.flatnonzero(phase == offset)
        zk, zdk, zddk = (zi, zdi, zddi) if offset == 0.0 else motion(t_imu + offset)
        straps = _Straps(model, tissue, zk, zdk, zddk) if tissue is not None else None
        for k in range(len(t_imu)):
            measure.update(zk[k], zdk[k], zddk[k])
            if straps is not None:
                g, a = straps.readings(measure, k)
            else:
                g, a = measure.gyro(), measure.accel()
            gyro[k, columns], accel[k, columns] = g[columns], a[columns]
    biases = np.zeros((n_imu, 3))
    if config.gyro_bias and n_imu:
        direction = bias_rng.normal(size=(n_imu, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        magnitude = bias_rng.uniform(0.5, 1.0, n_imu) * config.gyro_bias_rad_s
        biases = direction * magnitude[:, None]
    gyro_meas = gyro + biases[None] + gyro_rng.normal(0.0, config.gyro_noise_rad_s, gyro.shape)
    if config.accel_axis_error > 0.0 and n_imu:  # a MEMS part's sensitivity and cross-axis errors
        gain = np.eye(3) + axis_rng.normal(0.0, config.accel_axis_error, (n_imu, 3, 3))
        accel = np.einsum("sij,ksj->ksi", gain, accel)
    accel_biases = np.zeros((n_imu, 3))
    if config.accel_bias_m_s2 > 0.0 and n_imu:
        direction = accel_bias_rng.normal(size=(n_imu, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        accel_biases = direction * (accel_bias_rng.uniform(0.5, 1.0, n_imu) * config.accel_bias_m_s2)[:, None]
    accel_meas = accel + accel_biases[None] + accel_rng.normal(0.0, config.accel_noise_m_s2, accel.shape)
    gyro_cov = np.eye(3) * config.gyro_noise_rad_s**2 if config.gyro_noise_rad_s > 0 else None
    accel_cov = np.eye(3) * config.accel_noise_m_s2**2 if config.accel_noise_m_s2 > 0 else None
    topics = tuple("/" + spec.input_topic.lstrip("/") for spec in model.imus)  # bag topics are absolute
    imu_samples = [
        ImuSample(
            stamp_s=float(imu_times[k, s]) + config.imu_stamp_delay_s,
            frame_id=model.imus[s].frame_id,
            angular_velocity_rad_s=gyro_meas[k, s],
            linear_acceleration_m_s2=accel_meas[k, s],
            angular_velocity_covariance=gyro_cov,
            linear_acceleration_covariance=accel_cov,
            source=topics[s],
        )
        for k in range(len(t_imu))
        for s in range(n_imu)
    ]

    # --- force plates
    if not plates:
        t_plates = np.zeros(0)
        plate_array = np.zeros((0, 0, 6))
    elif same_plate_stamps:
        t_plates = t_markers
        plate_array = marker_wrenches
    else:
        t_plates = _stamps(float(config.force_plate_rate_hz), config.duration_s)  # type: ignore[arg-type]
        _, plate_array = plate_wrenches(model, motion, t_plates, plates)
    wrench_samples = [
        WrenchSample(
            stamp_s=float(t),
            plate=plate,
            force_n=plate_array[k, p, :3].copy(),
            torque_nm=plate_array[k, p, 3:].copy(),
            frame_id=config.world_frame,
        )
        for k, t in enumerate(t_plates)
        for p, plate in enumerate(plates)
    ]

    return SimulatedSession(
        model_name=model.name,
        config=config,
        coordinate_names=model.coordinate_names,
        marker_labels=labels_t,
        imu_names=model.imu_names,
        imu_frame_ids=tuple(s.frame_id for s in model.imus),
        imu_topics=topics,
        marker_truth=marker_truth,
        imu_truth=imu_truth,
        marker_truth_m=truth_m,
        marker_frames=marker_frames,
        imu_samples=imu_samples,
        wrench_samples=wrench_samples,
        gyro_biases={name: biases[s].copy() for s, name in enumerate(model.imu_names)},
        accel_biases={name: accel_biases[s].copy() for s, name in enumerate(model.imu_names)},
        gaps=gaps,
        still_window=(0.0, min(motion.still_s, config.duration_s)),
        plate_segments=plates,
        wrench_times=t_plates,
        wrenches={plate: plate_array[:, p].copy() for p, plate in enumerate(plates)},
        motion=motion,
        subject=model,
        soft_tissue_m=tissue_m,
    )
