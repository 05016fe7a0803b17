"""Smooth, physiological ground-truth motions with analytic derivatives, for any body model.

A :class:`Motion` is a callable ``t -> (z, ż, z̈)``. Every coordinate follows

    z(t) = z₀ + b(t) · D(t − t₀) + v · B(t)

* ``z₀``: the start pose, held perfectly still for ``t < t₀ = still_s`` (ż = z̈ = 0 exactly);
* ``b``: the quintic smoothstep ``6s⁵ − 15s⁴ + 10s³`` of ``s = (t − t₀) / onset_s`` (0 before
  the onset, 1 after): C², with b' = b'' = 0 at both ends, so z, ż and z̈ are continuous;
* ``D(τ) = d₀ + Σₖ aₖ sin(ωₖ τ + φₖ)``: the periodic motion relative to the start pose;
* ``v · B(t)``: progression at constant speed ``v`` along the root's x translation, with
  ``B(t) = ∫ b`` (velocity blends in as v·b, acceleration as v·b').

Derivatives are the exact product-rule expressions, never finite differences.

Three styles:

* ``"gait"`` (chosen automatically when a hip or knee flexion coordinate exists, e.g. the
  ``full_body`` and ``leg`` templates): joints by name follow gait-like Fourier waveforms of the
  gait phase (stride ``stride_s``, heel strike of the left foot at phase 0, right foot half a
  stride later): hip flexion +30/−10°, knee flexion 2–60°, ankle ±15°, arm swing opposite to
  the ipsilateral leg, elbow flexion 15–35°, small trunk and pelvis rotations; the pelvis
  progresses along +x at ``speed_m_s`` (default 1.0 m/s), bobs ±2 cm vertically at twice the
  stride frequency and sways ±2 cm sideways. Any other coordinate gets a small periodic motion
  at harmonics of the stride frequency with seeded random phases.
* ``"generic"``: every coordinate gets 2–3 sinusoids at incommensurate frequencies around the
  stride frequency (seeded random frequencies, phases and amplitude ratios), with amplitudes by
  group: root translation ``0.03`` m (plus progression at ``speed_m_s``, default 0.2 m/s),
  root rotation 25° and joints 25° each. A free rigid body thus rotates about all three axes by
  up to ~±30° at ~2–4 rad/s, which excites gyros, accelerometers and the IMU calibration.
* ``"stress"`` (never chosen automatically; the stress suite, :mod:`biomech_ekf.bench.stress`):
  motion unlike gait, to test robustness. Every coordinate is a random multi-sine
  (:meth:`Motion._multisine`): 2–3 sinusoids, one in each of the frequency bands
  :data:`STRESS_BANDS_HZ` (0.3–0.55, 0.55–0.85, 0.85–1.2 Hz, seeded: incommensurate almost
  surely), weights decreasing with frequency and summing to the coordinate's amplitude, drawn
  per coordinate: joints uniform in [0.4, 0.9] rad, root rotations in [0.3, 0.5] rad, root
  translations in [0.02, 0.05] m (other prismatic joints 0.01 m); the pelvis drifts along +x at
  ``speed_m_s`` (default 0.1 m/s). The start pose is the standing one, as in the gait style.

``speed_factor`` multiplies every oscillation frequency (gait and generic: the stride is
``stride_s / speed_factor``; stress: the bands), never the progression speed; the random draws
do not depend on it, so a seed gives the same motion, only faster.

Every coordinate is kept inside its URDF limits: the oscillation's centre is moved inside and
its amplitude shrunk when needed. Since z₀ and z₀ + D(τ) are both inside, so is every blend.
With ``beyond_limits_rad`` = m > 0 the joint (non-prismatic) limits the oscillation is fitted
into are widened by m on both sides: the truth may go up to m past the URDF limits, as real
subjects' joints do past a model's nominal ranges (the stress suite uses 20°). The start pose
stays inside the URDF limits; :meth:`Motion.beyond_limits` tells which samples are outside.

The start pose: by default all coordinates zero, except in the gait style the vertical root
translation, set so that the lowest foot point touches z = 0 (:func:`standing_root_height`).
``start_pose`` (a mapping coordinate name → value, or a full vector) overrides it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from xml.etree import ElementTree

import numpy as np
import pinocchio as pin

from biomech_ekf.errors import ConfigError
from biomech_ekf.model.body_model import (
    GROUP_JOINT,
    GROUP_ROOT_ROTATION,
    GROUP_ROOT_TRANSLATION,
    BodyModel,
)

DEG = math.pi / 180.0

#: Fraction of the gait cycle a foot is on the ground (heel strike at 0, toe off at 0.6).
STANCE_FRACTION = 0.6
#: Duration of each double-support period as a fraction of the stride.
DOUBLE_SUPPORT_FRACTION = 0.1
#: Frequency bands (Hz, at speed factor 1) of the stress style's sinusoids, with their weights.
STRESS_BANDS_HZ: tuple[tuple[float, float], ...] = ((0.3, 0.55), (0.55, 0.85), (0.85, 1.2))
STRESS_WEIGHTS: tuple[float, ...] = (1.0, 0.6, 0.35)
#: Stress-style amplitude ranges: joints (rad), root rotations (rad), root translations (m).
STRESS_JOINT_RAD = (0.4, 0.9)
STRESS_ROOT_ROTATION_RAD = (0.3, 0.5)
STRESS_ROOT_TRANSLATION_M = (0.02, 0.05)
#: Stress style: a joint oscillates about its start value + U(−x, x) rad (a posture change).
STRESS_POSTURE_RAD = 0.6
STYLES = ("gait", "generic", "stress")


# ---------------------------------------------------------------------- smooth blend
def smoothstep(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Quintic smoothstep S(s) on [0, 1] (0 before, 1 after) with S', S'' and ∫₀ˢ S.

    S = 6s⁵ − 15s⁴ + 10s³ has S' = S'' = 0 at s = 0 and s = 1 (C² joins); the integral is
    s⁶ − 3s⁵ + 2.5s⁴ on [0, 1] and 0.5 + (s − 1) beyond.
    """
    s = np.asarray(s, dtype=float)
    c = np.clip(s, 0.0, 1.0)
    value = c**3 * (10.0 - 15.0 * c + 6.0 * c**2)
    inside = (s > 0.0) & (s < 1.0)
    first = np.where(inside, 30.0 * c**2 * (1.0 - c) ** 2, 0.0)
    second = np.where(inside, 60.0 * c * (1.0 - c) * (1.0 - 2.0 * c), 0.0)
    integral = np.where(s < 1.0, c**4 * (2.5 - 3.0 * c + c**2), 0.5 + (s - 1.0))
    return value, first, second, integral


@dataclass(frozen=True)
class _Wave:
    """One coordinate's periodic part: d₀ + Σ a sin(ω τ + φ) (relative to the start pose)."""

    offset: float
    amplitudes: tuple[float, ...]
    omegas: tuple[float, ...]
    phases: tuple[float, ...]


def _harmonics(stride_s: float, terms: list[tuple[int, float, float]], shift: float) -> tuple:
    """(amplitudes, omegas, phases) of Σ A_h cos(2πh(φ − φ_h)) with φ = τ/stride + shift."""
    amplitudes, omegas, phases = [], [], []
    for h, amplitude, peak in terms:
        amplitudes.append(float(amplitude))
        omegas.append(2.0 * math.pi * h / stride_s)
        phases.append(2.0 * math.pi * h * (shift - peak) + math.pi / 2.0)
    return tuple(amplitudes), tuple(omegas), tuple(phases)


# Gait waveforms: (name pattern, mean, [(harmonic h, amplitude, phase of that harmonic's peak)]),
# radians: A_h cos(2πh(φ − peak)); φ = 0 at heel strike of the ipsilateral foot. Knee and ankle
# are least-squares Fourier fits of normative sagittal curves (Winter 2009 / Perry 1992 shape).
_GAIT_JOINTS: tuple[tuple[str, float, list[tuple[int, float, float]]], ...] = (
    # hip flexion: +30° at heel strike, −10° at 50 % (terminal stance)
    (r"hip_flex(ion)?", 10.0 * DEG, [(1, 20.0 * DEG, 0.0)]),
    # knee flexion: ~3° at heel strike, 18° loading response (15 %), 3° at 37 %, 60° at 70 %
    (
        r"knee_flex(ion)?|knee(_angle)?",
        23.7 * DEG,
        [(1, 22.1 * DEG, 0.692), (2, 15.5 * DEG, 0.184), (3, 1.4 * DEG, 0.133)],
    ),
    # ankle dorsiflexion: −5° after heel strike, +13° at 42 % (late stance), −15° at 66 % (toe off)
    (
        r"ankle(_dorsi)?_flex(ion)?|ankle_angle|ankle_dorsiflexion|ankle",
        -0.9 * DEG,
        [(1, 5.5 * DEG, 0.325), (2, 8.6 * DEG, 0.405), (3, 2.6 * DEG, 0.148)],
    ),
    # hip adduction peaks in single stance (contralateral pelvic drop)
    (r"hip_add(uction)?", 0.0, [(1, 4.0 * DEG, 0.2)]),
    (r"hip_(int(ernal)?_)?rot(ation)?", 0.0, [(1, 4.0 * DEG, 0.6)]),
    # arm swing: the shoulder flexes when the ipsilateral hip extends (opposite to the leg)
    (r"shoulder_flex(ion)?", 0.0, [(1, 15.0 * DEG, 0.5)]),
    (r"shoulder_abd(uction)?", 6.0 * DEG, [(1, 3.0 * DEG, 0.5)]),
    (r"shoulder_add(uction)?", -6.0 * DEG, [(1, 3.0 * DEG, 0.0)]),
    (r"elbow_flex(ion)?|elbow", 25.0 * DEG, [(1, 10.0 * DEG, 0.5)]),
)
_TRUNK = r"(lumbar|trunk|thorax|spine|back|torso|abdomen)\w*_"
_GAIT_TRUNK: tuple[tuple[str, float, list[tuple[int, float, float]]], ...] = (
    # the thorax counter-rotates against the pelvis (pelvis yaw peaks to the left at 50 %)
    (_TRUNK + r"rot(ation)?", 0.0, [(1, 5.0 * DEG, 0.0)]),
    (_TRUNK + r"(bend(ing)?|lat\w*)", 0.0, [(1, 3.0 * DEG, 0.25)]),
    (_TRUNK + r"(flex|ext)\w*", 2.0 * DEG, [(2, 2.0 * DEG, 0.1)]),
)
_SIDE = re.compile(r"^(?P<side>l|r|left|right)_(?P<rest>.+)$", re.IGNORECASE)
_GAIT_TRIGGER = re.compile(r"^((l|r|left|right)_)?(hip_flex(ion)?|knee_flex(ion)?)$", re.IGNORECASE)


def _side_of(name: str) -> tuple[float, str]:
    """(phase shift of the side: left 0, right 0.5, none 0; the name without side prefix)."""
    match = _SIDE.match(name)
    if not match:
        return 0.0, name
    side = match.group("side").lower()
    return (0.5 if side.startswith("r") else 0.0), match.group("rest")


def _joint_axis(model: BodyModel, index: int) -> int | None:
    """0/1/2 for a coordinate whose Pinocchio joint is aligned with x/y/z, else None."""
    pm = model.pin_model
    for joint_id in range(1, pm.njoints):
        joint = pm.joints[joint_id]
        if joint.idx_v == index:
            kind = joint.shortname()
            for axis, letter in enumerate("XYZ"):
                if kind.endswith(letter):
                    return axis
            return None
    return None


def _root_indices(model: BodyModel, group: str) -> dict[int, int]:
    """World axis (0/1/2) → coordinate index for the root coordinates of ``group``.

    Aligned joints give their axis; otherwise the root chain order (x, y, z) is assumed.
    """
    indices = [i for i, g in enumerate(model.coordinate_groups) if g == group]
    out: dict[int, int] = {}
    for order, index in enumerate(indices):
        axis = _joint_axis(model, index)
        axis = order if axis is None or axis in out else axis
        if axis < 3 and axis not in out:
            out[axis] = index
    return out


_FOOT = re.compile(r"foot|toe|calc|heel", re.IGNORECASE)


def _lowest_geometry_point(link: ElementTree.Element, pose: pin.SE3) -> float | None:
    """Lowest world z of a URDF link's collision (else visual) boxes, spheres and cylinders."""
    lowest: float | None = None
    elements = link.findall("collision") or link.findall("visual")
    for element in elements:
        origin = element.find("origin")
        xyz = np.array((origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split(), float)
        rpy = np.array((origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split(), float)
        placement = pose * pin.SE3(pin.rpy.rpyToMatrix(*rpy), xyz)
        centre, rotation = placement.translation, placement.rotation
        geometry = element.find("geometry")
        if geometry is None:
            continue
        z: float | None = None
        if (box := geometry.find("box")) is not None:
            half = 0.5 * np.array(box.get("size", "0 0 0").split(), float)
            z = centre[2] - float(np.abs(rotation[2]) @ half)
        elif (sphere := geometry.find("sphere")) is not None:
            z = centre[2] - float(sphere.get("radius", "0"))
        elif (cylinder := geometry.find("cylinder")) is not None:
            radius, length = float(cylinder.get("radius", "0")), float(cylinder.get("length", "0"))
            axis_z = rotation[2, 2]
            z = centre[2] - 0.5 * length * abs(axis_z) - radius * math.sqrt(max(0.0, 1.0 - axis_z**2))
        if z is not None:
            lowest = z if lowest is None else min(lowest, z)
    return lowest


def standing_root_height(model: BodyModel, z: np.ndarray | None = None) -> float:
    """Vertical root translation that puts the lowest foot point of pose ``z`` at z = 0.

    Foot segments: those whose name holds ``foot``, ``toe``, ``calc`` or ``heel``. Their
    lowest point is the bottom of their URDF collision (else visual) geometry (boxes, spheres,
    cylinders; the ``full_body`` template's foot boxes are the soles, so its neutral pose gives
    0). Without such geometry: the lowest of the foot segments' placed markers and frame
    origins (markers sit ~1–2 cm above the floor, so the feet then sink by that much); without
    foot segments, the lowest placed marker. Returns 0 when the model has no vertical root
    translation.
    """
    roots = _root_indices(model, GROUP_ROOT_TRANSLATION)
    if 2 not in roots:
        return 0.0
    z = model.neutral_z() if z is None else np.array(z, dtype=float)
    z[roots[2]] = 0.0
    pm = model.pin_model
    data = model.create_data()
    pin.framesForwardKinematics(pm, data, model.q_from_z(z))
    feet = [s for s in model.segments if _FOOT.search(s)]
    links = {link.get("name"): link for link in ElementTree.fromstring(model.urdf_xml).iter("link")}
    lowest = [_lowest_geometry_point(links[s], data.oMf[model.segments[s]]) for s in feet if s in links]
    geometric = [x for x in lowest if x is not None]
    if geometric:
        return -float(min(geometric))
    points = [data.oMf[model.segments[s]].translation[2] for s in feet]
    for marker in model.placed_markers():
        if not feet or marker.segment in feet:
            pose = data.oMf[model.segments[marker.segment]]
            points.append(pose.act(np.asarray(marker.position_m, dtype=float))[2])
    if not points:
        return 0.0
    return -float(min(points))


def _margins(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Distance kept from each limit: 2 % of the range, at most 0.02 (rad or m)."""
    span = upper - lower
    return np.where(np.isfinite(span), np.minimum(0.02 * span, 0.02), 0.0)


class Motion:
    """Ground-truth motion of ``model``: ``motion(t) -> (z, ż, z̈)``, analytic derivatives.

    Args:
        model: the body model.
        still_s: duration of the initial motionless standing (ż = z̈ = 0 exactly).
        onset_s: duration of the C² blend from standing into the periodic motion.
        stride_s: stride (gait cycle) duration at speed factor 1; the generic style's base period.
        speed_m_s: progression speed along the root x translation (None: 1.0 m/s for the gait
            style, 0.2 m/s for the generic style, 0.1 m/s for the stress style; 0 disables).
        style: ``"auto"`` (gait when hip/knee flexion coordinates exist, else generic),
            ``"gait"``, ``"generic"`` or ``"stress"``.
        start_pose: mapping coordinate name → value (others keep their default) or a full
            vector of size n; default as described in the module docstring.
        amplitude_scale: multiplies every oscillation amplitude (not the progression).
        seed: seed of the np.random.Generator for phases, frequencies and amplitude ratios.
        speed_factor: multiplies every oscillation frequency (> 0; see the module docstring).
        beyond_limits_rad: margin (>= 0, rad) by which the joint limits are widened for the
            oscillation: the truth may exceed the URDF limits by up to this much.
    """

    def __init__(
        self,
        model: BodyModel,
        *,
        still_s: float = 2.5,
        onset_s: float = 1.0,
        stride_s: float = 1.1,
        speed_m_s: float | None = None,
        style: str = "auto",
        start_pose: Mapping[str, float] | np.ndarray | list[float] | None = None,
        amplitude_scale: float = 1.0,
        seed: int | None = 0,
        speed_factor: float = 1.0,
        beyond_limits_rad: float = 0.0,
    ) -> None:
        if still_s < 0.0 or onset_s <= 0.0 or stride_s <= 0.0:
            raise ConfigError(
                f"motion: still_s = {still_s} must be >= 0, onset_s = {onset_s} and stride_s = {stride_s} > 0."
            )
        if not (math.isfinite(speed_factor) and speed_factor > 0.0):
            raise ConfigError(f"motion: speed_factor = {speed_factor} must be a positive number.")
        if not (math.isfinite(beyond_limits_rad) and beyond_limits_rad >= 0.0):
            raise ConfigError(f"motion: beyond_limits_rad = {beyond_limits_rad} must be >= 0.")
        if style == "auto":
            style = "gait" if any(_GAIT_TRIGGER.match(n) for n in model.coordinate_names) else "generic"
        if style not in STYLES:
            raise ConfigError(f"motion: style = {style!r}; use 'auto', {', '.join(repr(s) for s in STYLES)}.")
        self.model = model
        self.n = model.n
        self.still_s = float(still_s)
        self.onset_s = float(onset_s)
        self.speed_factor = float(speed_factor)
        self.stride_s = float(stride_s) / self.speed_factor
        self.style = style
        self.amplitude_scale = float(amplitude_scale)
        self.beyond_limits_rad = float(beyond_limits_rad)
        self.rng = np.random.default_rng(seed)
        default_speed = {"gait": 1.0, "generic": 0.2, "stress": 0.1}[style]
        self.speed_m_s = float(speed_m_s if speed_m_s is not None else default_speed)
        self.lower = np.asarray(model.lower_limits, dtype=float)
        self.upper = np.asarray(model.upper_limits, dtype=float)
        #: The joint (non-prismatic) coordinates: those whose limits ``beyond_limits_rad`` widens.
        self.joint_angles = np.array(
            [
                g == GROUP_JOINT and k != "prismatic"
                for g, k in zip(model.coordinate_groups, model.coordinate_kinds, strict=True)
            ],
            dtype=bool,
        ).reshape(self.n)
        #: The limits the oscillation is fitted into: the URDF ones, joints widened by the margin.
        self.motion_lower = np.where(self.joint_angles, self.lower - self.beyond_limits_rad, self.lower)
        self.motion_upper = np.where(self.joint_angles, self.upper + self.beyond_limits_rad, self.upper)
        self.z0 = self._start_pose(start_pose)
        builders = {"gait": self._gait_waves, "generic": self._generic_waves, "stress": self._stress_waves}
        waves = [self._fit_limits(i, w) for i, w in enumerate(builders[style]())]
        self.waves = tuple(waves)
        k = max(1, max(len(w.amplitudes) for w in waves) if waves else 1)
        self._offset = np.array([w.offset for w in waves]).reshape(self.n)
        self._amp = np.zeros((self.n, k))
        self._omega = np.zeros((self.n, k))
        self._phase = np.zeros((self.n, k))
        for i, w in enumerate(waves):
            m = len(w.amplitudes)
            self._amp[i, :m] = w.amplitudes
            self._omega[i, :m] = w.omegas
            self._phase[i, :m] = w.phases
        self._progression = np.zeros(self.n)
        x_root = _root_indices(model, GROUP_ROOT_TRANSLATION).get(0)
        if x_root is not None:
            self._progression[x_root] = self.speed_m_s

    # ------------------------------------------------------------------ set-up
    def _start_pose(self, start_pose: Mapping[str, float] | np.ndarray | list[float] | None) -> np.ndarray:
        model = self.model
        z0 = model.neutral_z()
        if isinstance(start_pose, Mapping):
            for name, value in start_pose.items():
                z0[model.coordinate_index(name)] = float(value)
        elif start_pose is not None:
            z0 = np.array(start_pose, dtype=float).reshape(-1)
            if z0.size != self.n:
                raise ConfigError(f"motion: start_pose has {z0.size} values; the model has {self.n}.")
        margin = _margins(self.lower, self.upper)
        z0 = np.clip(z0, self.lower + margin, self.upper - margin)
        roots = _root_indices(model, GROUP_ROOT_TRANSLATION)
        height_given = (start_pose is not None and not isinstance(start_pose, Mapping)) or (
            isinstance(start_pose, Mapping)
            and 2 in roots
            and any(model.coordinate_index(name) == roots[2] for name in start_pose)
        )
        if self.style in ("gait", "stress") and 2 in roots and not height_given:
            z0[roots[2]] = standing_root_height(model, z0)
        return z0

    def _fit_limits(self, index: int, wave: _Wave) -> _Wave:
        """Move the centre inside the (widened) limits and shrink the amplitudes so z₀ + D stays
        inside ``motion_lower`` .. ``motion_upper``."""
        margin = _margins(self.motion_lower, self.motion_upper)[index]
        lo = self.motion_lower[index] + margin
        hi = self.motion_upper[index] - margin
        if not (np.isfinite(lo) or np.isfinite(hi)):
            return wave
        amplitude = float(np.sum(np.abs(wave.amplitudes)))
        centre = self.z0[index] + wave.offset
        span = hi - lo
        scale = 1.0
        if np.isfinite(span) and 2.0 * amplitude > 0.8 * span and amplitude > 0.0:
            scale = 0.4 * span / amplitude
            amplitude *= scale
        if hi - lo >= 2.0 * amplitude:
            centre = float(np.clip(centre, lo + amplitude, hi - amplitude))
        else:
            centre = 0.5 * (lo + hi)
        return _Wave(
            centre - self.z0[index],
            tuple(a * scale for a in wave.amplitudes),
            wave.omegas,
            wave.phases,
        )

    def _random_wave(self, amplitude: float, count: int | None = None) -> _Wave:
        """2–3 sinusoids at incommensurate frequencies near the stride frequency."""
        rng = self.rng
        count = int(rng.integers(2, 4)) if count is None else count
        base = 2.0 * math.pi / self.stride_s
        ratios = [rng.uniform(0.6, 1.3), rng.uniform(1.5, 2.3), rng.uniform(2.6, 3.4)][:count]
        weights = np.array([0.65, 0.3, 0.15][:count]) * rng.uniform(0.8, 1.2, count)
        return _Wave(
            0.0,
            tuple(float(amplitude * self.amplitude_scale * w) for w in weights),
            tuple(float(base * r) for r in ratios),
            tuple(float(p) for p in rng.uniform(0.0, 2.0 * math.pi, count)),
        )

    def _multisine(self, amplitude: float, offset: float = 0.0) -> _Wave:
        """Stress style: 2–3 sinusoids, one per band of :data:`STRESS_BANDS_HZ` (× speed
        factor), weights :data:`STRESS_WEIGHTS` × U(0.8, 1.2) normalised so the amplitudes sum
        to ``amplitude`` × ``amplitude_scale`` (the largest possible excursion), about the
        centre ``offset`` × ``amplitude_scale`` from the start pose."""
        rng = self.rng
        count = int(rng.integers(2, 4))
        bands = STRESS_BANDS_HZ[:count]
        frequencies_hz = np.array([rng.uniform(lo, hi) for lo, hi in bands])
        weights = np.array(STRESS_WEIGHTS[:count]) * rng.uniform(0.8, 1.2, count)
        weights /= weights.sum()
        phases = rng.uniform(0.0, 2.0 * math.pi, count)
        return _Wave(
            offset * self.amplitude_scale,
            tuple(float(amplitude * self.amplitude_scale * w) for w in weights),
            tuple(float(2.0 * math.pi * f * self.speed_factor) for f in frequencies_hz),
            tuple(float(p) for p in phases),
        )

    def _stress_waves(self) -> list[_Wave]:
        """Stress style: a multi-sine per coordinate, amplitude drawn by group (module docstring)."""
        waves = []
        for i in range(self.n):
            group = self.model.coordinate_groups[i]
            if group == GROUP_ROOT_TRANSLATION:
                amplitude = float(self.rng.uniform(*STRESS_ROOT_TRANSLATION_M))
            elif self.model.coordinate_kinds[i] == "prismatic":
                amplitude = 0.01
            elif group == GROUP_ROOT_ROTATION:
                amplitude = float(self.rng.uniform(*STRESS_ROOT_ROTATION_RAD))
            else:
                amplitude = float(self.rng.uniform(*STRESS_JOINT_RAD))
                offset = float(self.rng.uniform(-STRESS_POSTURE_RAD, STRESS_POSTURE_RAD))
                waves.append(self._multisine(amplitude, offset))
                continue
            waves.append(self._multisine(amplitude))
        return waves

    def _generic_waves(self) -> list[_Wave]:
        amplitude = {GROUP_ROOT_TRANSLATION: 0.03, GROUP_ROOT_ROTATION: 25.0 * DEG, GROUP_JOINT: 25.0 * DEG}
        waves = []
        for i in range(self.n):
            kind = self.model.coordinate_kinds[i]
            group = self.model.coordinate_groups[i]
            base = amplitude[group] if kind != "prismatic" or group == GROUP_ROOT_TRANSLATION else 0.03
            waves.append(self._random_wave(base))
        return waves

    def _gait_waves(self) -> list[_Wave]:
        model = self.model
        s = self.amplitude_scale
        stride = self.stride_s
        waves: list[_Wave | None] = [None] * self.n
        # pelvis / root
        trans = _root_indices(model, GROUP_ROOT_TRANSLATION)
        rot = _root_indices(model, GROUP_ROOT_ROTATION)
        root_terms = {
            ("t", 0): (0.0, [(2, 0.01, 0.1)]),  # forward speed fluctuation ±1 cm
            ("t", 1): (0.0, [(1, 0.02, 0.25)]),  # sideways sway toward the stance foot
            ("t", 2): (-0.01, [(2, 0.02, 0.3)]),  # vertical bob ±2 cm, highest at mid-stance
            ("r", 0): (0.0, [(1, 4.0 * DEG, 0.2)]),  # obliquity (list)
            ("r", 1): (0.0, [(2, 2.0 * DEG, 0.1)]),  # tilt
            # rotation (yaw, + = to the left, i.e. the left side backward): the left hip is
            # forward at left heel strike, backward at right heel strike
            ("r", 2): (0.0, [(1, 4.0 * DEG, 0.5)]),
        }
        for (kind, axis), (mean, terms) in root_terms.items():
            index = (trans if kind == "t" else rot).get(axis)
            if index is None:
                continue
            amplitudes, omegas, phases = _harmonics(stride, terms, 0.0)
            waves[index] = _Wave(mean, tuple(a * s for a in amplitudes), omegas, phases)
        for i, name in enumerate(model.coordinate_names):
            if waves[i] is not None or model.coordinate_groups[i] != GROUP_JOINT:
                continue
            shift, rest = _side_of(name)
            for pattern, mean, terms in _GAIT_JOINTS + _GAIT_TRUNK:
                if re.fullmatch(pattern, rest, re.IGNORECASE):
                    amplitudes, omegas, phases = _harmonics(stride, terms, shift)
                    # the wave is absolute: its offset is relative to the start pose
                    waves[i] = _Wave(mean - self.z0[i], tuple(a * s for a in amplitudes), omegas, phases)
                    break
        for i in range(self.n):
            if waves[i] is not None:
                continue
            group = model.coordinate_groups[i]
            if group == GROUP_ROOT_TRANSLATION:
                amplitude = 0.01
            elif model.coordinate_kinds[i] == "prismatic":
                amplitude = 0.005
            else:
                amplitude = 4.0 * DEG
            count = int(self.rng.integers(1, 3))
            terms = [(h + 1, amplitude / (h + 1), float(self.rng.uniform())) for h in range(count)]
            amplitudes, omegas, phases = _harmonics(stride, terms, 0.0)
            waves[i] = _Wave(0.0, tuple(a * s for a in amplitudes), omegas, phases)
        return [w for w in waves if w is not None]

    # ------------------------------------------------------------------ evaluation
    def beyond_limits(self, z: np.ndarray) -> np.ndarray:
        """(..., n) boolean: where a joint (non-prismatic) coordinate of ``z`` is outside its
        URDF limits (root coordinates and prismatic joints: always False)."""
        z = np.asarray(z, dtype=float)
        return self.joint_angles & ((z < self.lower) | (z > self.upper))

    def blend(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(b, ḃ, b̈, B = ∫b dt) of the onset blend at times ``t``."""
        value, first, second, integral = smoothstep((np.asarray(t, dtype=float) - self.still_s) / self.onset_s)
        return value, first / self.onset_s, second / self.onset_s**2, integral * self.onset_s

    def gait_phase(self, t: np.ndarray | float) -> np.ndarray:
        """Gait phase in [0, 1) of the left foot (0 = left heel strike); 0 before the onset."""
        tau = np.maximum(np.asarray(t, dtype=float) - self.still_s, 0.0)
        return np.mod(tau / self.stride_s, 1.0)

    def stance_weights(self, t: np.ndarray | float) -> np.ndarray:
        """Share of the body weight on the (left, right) foot at ``t``: (..., 2), rows sum to 1.

        Standing: 0.5 each. Gait: left stance on phase [0, 0.6] with smooth (C²) loading over
        [0, 0.1] and unloading over [0.5, 0.6]; the right foot takes the rest. The onset blends
        from standing to gait with the same smoothstep as the motion.
        """
        phase = self.gait_phase(t)
        ds = DOUBLE_SUPPORT_FRACTION
        loading = smoothstep(phase / ds)[0]
        unloading = smoothstep((phase - (0.5)) / ds)[0]
        left_gait = loading * (1.0 - unloading)
        b = self.blend(t)[0]
        left = 0.5 * (1.0 - b) + b * left_gait
        return np.stack([left, 1.0 - left], axis=-1)

    def __call__(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z, ż, z̈) at ``t``: shape (n,) each for a scalar ``t``, (len(t), n) for an array."""
        scalar = np.ndim(t) == 0
        times = np.atleast_1d(np.asarray(t, dtype=float))
        tau = (times - self.still_s)[:, None, None]
        arg = self._omega[None] * tau + self._phase[None]
        sin, cos = np.sin(arg), np.cos(arg)
        d = self._offset[None] + np.sum(self._amp[None] * sin, axis=-1)
        dd = np.sum(self._amp[None] * self._omega[None] * cos, axis=-1)
        ddd = -np.sum(self._amp[None] * self._omega[None] ** 2 * sin, axis=-1)
        b, bd, bdd, integral = (x[:, None] for x in self.blend(times))
        z = self.z0[None] + b * d + self._progression[None] * integral
        zd = bd * d + b * dd + self._progression[None] * b
        zdd = bdd * d + 2.0 * bd * dd + b * ddd + self._progression[None] * bd
        if scalar:
            return z[0], zd[0], zdd[0]
        return z, zd, zdd
