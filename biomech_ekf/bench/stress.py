"""Stress suite (GitHub issue 8, "Robust tracking on any human motion"): the filter, with its
default tuning, on simulated motion unlike the gait it was tuned on, and on BROAD.

Table A, simulated sessions (:func:`run_stress`). Every session: 3 s of still standing, a 1 s
C² onset, then the ``"stress"`` motion style (:class:`~biomech_ekf.simulation.motion.Motion`):
every coordinate a seeded random multi-sine, joints up to 0.4–0.9 rad about a random posture,
0.3–1.2 Hz × the speed factor, the truth allowed up to 20° past the URDF joint limits; 1 mm
marker noise, 1 % random marker dropouts, IMU noise and gyro biases as
:class:`~biomech_ekf.simulation.session.SimulationConfig` defaults. Cases:

* ``stress``: the default full-body model at speed factors 1×, 2× (and 3× in full mode), two
  seeds (one in quick mode); in full mode also 1× seed 1 with 3 mm marker noise, above the default
  2 mm std the filter assumes (``stress 1× s1 3mm``), and 2× seed 1 with accelerometers whose
  sensitivity and cross-axis errors are 2 % (``stress 2× s1 acc2%``: a MEMS part's, where every other
  session's accelerometers are exact);
* ``stand``: the full body standing still with a small sway (stress style at amplitude × 0.05,
  frequencies × 0.3, no progression, inside the limits);
* ``hand-held``: the ``rigid_body`` model (a hand-held object) in the stress style at 2×: fast
  rotation about all three axes. It has no joints: read its root columns.

The IMUs are mounted off their nominal poses (:func:`perturbed_imus`: 20–60° about a random axis,
2–4 cm in a random direction); the session is simulated with those true poses, the model's
own static calibration (:func:`~biomech_ekf.calibration.static.calibrate_static`, from the IMU
case clusters over the still stand 0.2–2.8 s) finds them and the gyro biases, and the filter
runs on the calibrated model. Methods: the standard pipeline (:func:`.baselines.standard_pipeline`:
IK + 6 Hz Butterworth + RNEA) and the EKF variants markers / gyro / full through the real
:class:`~biomech_ekf.pipeline.Pipeline` with the default ``PipelineConfig()`` (no tuning).

Scored (:func:`biomech_ekf.evaluation.score`, as :mod:`.experiments`) on the marker stamps of the
moving phase (``still_s`` to 0.5 s before the end; stand: 0.5 s from each end): joint RMS (root
excluded) of the angle (°), acceleration (°/s²) and torque (N·m); the root rotation RMS (°,
per-coordinate RMS of its three angles) and root translation RMS (mm); the largest |τ| the
method published on a joint (N·m; the truth's in the case line). Per EKF run, from
``pipeline.stats``: re-initialisations, gated markers (marker × frame), gated IMU samples,
numerical rejections, down-weighted markers ("-" when the pipeline does not count them); every other
non-zero integer counter of ``pipeline.stats`` is listed under the table. Per case: the share
of joint-coordinate samples past the URDF limits after the onset (target ≈ 5 % at 1×) and the
largest excursion, and the calibration errors (largest over the IMUs: orientation °, position
mm, gyro bias rad/s).

Table B: BROAD trials 02 and 15 (:func:`.broad.run_broad`) with the *default* ``FilterConfig()``
instead of :data:`.broad.BROAD_FILTER`, gaps 1, 2, 5 and 10 s; skipped when the data is absent.

Table C, total marker loss without IMUs (:func:`run_total_loss`): the hand-held rigid body in the
stress style at 1×–4× (up to ≈ 9 rad/s), markers only, every marker gone for 0.25, 0.5, 1 and 2 s,
three times each, three seeds; the rotation RMS inside the gaps against holding the filter's own
last estimate from each gap's start (what the issue asks the decay to stay within).

Table D, an IMU whose strap slips (:func:`run_slips`): stress 1× seed 1, the full variant; from
``SLIP_AT_S`` one IMU's samples are those of the same session simulated with that IMU turned by 30°
or 10° on its segment; joint RMS from 2 s after the slip to the end, with the check's realignment
(``imu_check.realign_deg``, the default) and without it (0), and when and how far it was found.

Table E, an IMU clock off the markers' (:func:`run_clock_offsets`): stress 1× s1, stress 2× s2 and
gait s3, 12 s, every IMU stamp late by 0, ±5, ±20, ±50 ms; the full variant (and the gyro variant
at 1×) with the online search for the offset (``alignment.imu_clock_window_s``, the default) and
without it (0): joint RMS over the motion and from 6 s, re-initialisations, the offset found.

``python -m biomech_ekf.bench.stress [--quick]`` prints the five tables (quick: about a minute on
two cores, full: about four); :func:`biomech_ekf.bench.run_benchmarks` runs it as the section ``stress``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from biomech_ekf.bench import broad
from biomech_ekf.bench.baselines import ekf_series, standard_pipeline
from biomech_ekf.bench.results import write_json
from biomech_ekf.calibration import calibrate_static, collect_window
from biomech_ekf.estimation.ekf import FilterConfig
from biomech_ekf.evaluation import Score, TimeSeries, score
from biomech_ekf.geometry import quaternion_xyzw, rotation_angle_deg
from biomech_ekf.measurements import ImuSample
from biomech_ekf.model.body_model import GROUP_JOINT, GROUP_ROOT_ROTATION, BodyModel, ImuSpec
from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant
from biomech_ekf.pipeline.imu_check import ImuCheckConfig
from biomech_ekf.pipeline.parameters import default_model_file
from biomech_ekf.pipeline.time_alignment import AlignmentConfig
from biomech_ekf.simulation.session import SimulatedSession, SimulationConfig, simulate_session

STILL_S = 3.0
BEYOND_LIMITS_RAD = math.radians(20.0)
MARKER_NOISE_M = 0.001
IMU_ROTATION_DEG = (20.0, 60.0)
IMU_OFFSET_M = (0.02, 0.04)
CALIBRATION_TRIM_S = 0.2  # the static window is the still stand less this at each end
METHODS = ("pipeline", "markers", "gyro", "full")
SMOOTHED = "sm. full"  # replay --smooth, full variant, default smoothing.* (not in --quick)
TOTAL_LOSS_GAPS_S = (0.25, 0.5, 1.0, 2.0)
TOTAL_LOSS_SPACING_S = 3.0  # a gap starts every 3 s, the first at 2 s
BROAD_TRIALS = ("02", "15")
BROAD_GAPS_S = (1.0, 2.0, 5.0, 10.0)
SLIP_AT_S = 6.0
SLIP_AXIS = np.array([0.6, 0.8, 0.0])  # in the IMU frame


@dataclass(frozen=True)
class StressCase:
    """One simulated session of the suite."""

    name: str  # "stress", "stand" or "hand-held"
    model_path: Path
    speed_factor: float
    seed: int
    amplitude_scale: float = 1.0
    beyond_limits_rad: float = BEYOND_LIMITS_RAD
    speed_m_s: float | None = None  # None: the stress style's default drift
    marker_noise_m: float = MARKER_NOISE_M
    motion_style: str = "stress"
    imu_stamp_delay_s: float = 0.0  # every IMU stamp this much later than its sample (Table E)
    accel_axis_error: float = 0.0  # the accelerometers' sensitivity / cross-axis error std (docs 6m)
    accel_bias_m_s2: float = 0.0  # the accelerometers' largest constant bias (docs 6n)

    @property
    def label(self) -> str:
        noise = "" if self.marker_noise_m == MARKER_NOISE_M else f" {self.marker_noise_m * 1000:g}mm"
        axes = f" acc{self.accel_axis_error * 100:g}%" if self.accel_axis_error else ""
        bias = f" accb{self.accel_bias_m_s2:g}" if self.accel_bias_m_s2 else ""
        return f"{self.name} {self.speed_factor:g}× s{self.seed}{noise}{axes}{bias}"


@dataclass(frozen=True)
class CalibrationErrors:
    """Largest static-calibration error over the IMUs."""

    orientation_deg: float
    position_mm: float
    gyro_bias_rad_s: float


def _rigid_body_file() -> Path:
    """The shipped rigid-body model (the hand-held object)."""
    return default_model_file().parent / "rigid_body" / "rigid_body.yaml"


def stress_cases(quick: bool) -> list[StressCase]:
    """The suite's sessions (see the module docstring)."""
    full_body = default_model_file()
    rigid = _rigid_body_file()
    speeds = (1.0, 2.0) if quick else (1.0, 2.0, 3.0)
    seeds = (1,) if quick else (1, 2)
    cases = [StressCase("stress", full_body, speed, seed) for speed in speeds for seed in seeds]
    if not quick:  # markers noisier than the configured std
        cases.append(StressCase("stress", full_body, 1.0, 1, marker_noise_m=0.003))
        cases.append(StressCase("stress", full_body, 2.0, 1, accel_axis_error=0.02))
    cases.append(StressCase("stand", full_body, 0.3, 1, amplitude_scale=0.05, beyond_limits_rad=0.0, speed_m_s=0.0))
    cases.append(StressCase("hand-held", rigid, 2.0, 1))
    return cases


def perturbed_imus(model: BodyModel, rng: np.random.Generator) -> tuple[ImuSpec, ...]:
    """The model's IMUs mounted off their nominal poses: rotated by U(20°, 60°) about a random
    axis (in the IMU frame) and moved by U(2, 4) cm in a random direction (segment frame)."""
    specs = []
    for spec in model.imus:
        axis = rng.normal(size=3)
        angle_rad = math.radians(rng.uniform(*IMU_ROTATION_DEG))
        direction = rng.normal(size=3)
        offset_m = rng.uniform(*IMU_OFFSET_M) * direction / np.linalg.norm(direction)
        rotation = spec.rotation @ pin.exp3(angle_rad * axis / np.linalg.norm(axis))
        specs.append(
            dataclasses.replace(
                spec,
                position_m=np.asarray(spec.position_m, dtype=float) + offset_m,
                orientation_xyzw=quaternion_xyzw(rotation),
            )
        )
    return tuple(specs)


def simulate_case(case: StressCase, duration_s: float) -> tuple[BodyModel, BodyModel, SimulatedSession]:
    """(nominal model, model with the true IMU poses, its simulated session)."""
    nominal = BodyModel.load(case.model_path)
    true_model = nominal.with_imus(perturbed_imus(nominal, np.random.default_rng(1000 + case.seed)))
    config = SimulationConfig(
        duration_s=duration_s,
        seed=case.seed,
        marker_noise_m=case.marker_noise_m,
        still_s=STILL_S,
        motion_style=case.motion_style,
        speed_m_s=case.speed_m_s,
        amplitude_scale=case.amplitude_scale,
        speed_factor=case.speed_factor,
        beyond_limits_rad=case.beyond_limits_rad,
        imu_stamp_delay_s=case.imu_stamp_delay_s,
        accel_axis_error=case.accel_axis_error,
        accel_bias_m_s2=case.accel_bias_m_s2,
    )
    return nominal, true_model, simulate_session(true_model, config)


def calibrate(
    nominal: BodyModel, true_model: BodyModel, session: SimulatedSession
) -> tuple[BodyModel, dict[str, np.ndarray], CalibrationErrors]:
    """Static calibration over the still stand: (calibrated model, gyro biases, errors)."""
    start, end = session.still_window
    window = collect_window(session.measurements, start + CALIBRATION_TRIM_S, end - CALIBRATION_TRIM_S)
    calibration = calibrate_static(nominal, window.marker_frames, window.imu_samples).calibration()
    truth = {s.name: s for s in true_model.imus}
    errors = [
        (
            rotation_angle_deg(e.rotation.T @ truth[e.name].rotation),
            1000.0 * float(np.linalg.norm(e.position_m - truth[e.name].position_m)),
            float(np.linalg.norm(e.gyro_bias_rad_s - session.gyro_biases[e.name])),
        )
        for e in calibration.imus
    ]
    worst = np.max(np.array(errors), axis=0)
    calibrated, gyro_bias, _ = calibration.apply(nominal)
    return calibrated, gyro_bias, CalibrationErrors(*(float(x) for x in worst))


def beyond_limits(session: SimulatedSession) -> tuple[float, float]:
    """(share of joint-coordinate samples past the URDF limits after the onset, largest
    excursion past a limit in rad) at the marker stamps; (0, 0) without joints."""
    motion = session.motion
    assert motion is not None  # simulate_session always records its motion
    truth = session.marker_truth
    moving = truth.times >= motion.still_s + motion.onset_s
    joints = motion.joint_angles
    if not joints.any() or not moving.any():
        return 0.0, 0.0
    z = truth.z[moving]
    excursion = np.maximum(motion.lower - z, z - motion.upper)[:, joints]
    return float(motion.beyond_limits(z)[:, joints].mean()), float(max(excursion.max(), 0.0))


def _largest_joint_torque(model: BodyModel, effort: np.ndarray) -> float:
    joints = np.array([g == GROUP_JOINT for g in model.coordinate_groups])
    return float(np.nanmax(np.abs(effort[:, joints]))) if joints.any() and effort.size else float("nan")


def _root_rotation_deg(result: Score) -> float:
    values = result.rms["position"][np.array([g == GROUP_ROOT_ROTATION for g in result.groups])]
    return float(np.sqrt(np.mean(values**2))) if values.size else float("nan")


def pipeline_counters(pipeline: Pipeline, imu_sources: set[str]) -> dict[str, int]:
    """Gated markers (marker × frame) and gated IMU samples, plus every integer counter of
    ``pipeline.stats`` (re-initialisations ``resets``, ``numerical_rejections``,
    ``downweighted_markers``, ... whichever the pipeline keeps)."""
    stats = pipeline.stats
    counters = {
        "gated_markers": sum(stats.gated_markers.values()),
        "gated_imu": sum(c.gated for source, c in stats.sources.items() if source in imu_sources),
    }
    for item in dataclasses.fields(stats):
        value = getattr(stats, item.name)
        if isinstance(value, int):
            counters[item.name] = value
    return counters


def run_method(
    method: str,
    nominal: BodyModel,
    calibrated: BodyModel,
    gyro_bias: dict[str, np.ndarray],
    session: SimulatedSession,
) -> tuple[TimeSeries, dict[str, int] | None]:
    """One method on a session: (its series, the pipeline counters; None for the standard pipeline)."""
    if method == "pipeline":
        return standard_pipeline(nominal, session.marker_frames), None
    smoothed = method == SMOOTHED
    variant = Variant.FULL if smoothed else Variant(method)
    series, pipeline = ekf_series(
        calibrated, session.marker_frames, session.imu_samples, variant, gyro_bias, PipelineConfig(), smoothed
    )
    return series, pipeline_counters(pipeline, set(session.imu_topics))


def score_row(series: TimeSeries, truth: TimeSeries, model: BodyModel, mask_fn) -> dict:
    """The scored figures of one run (see the module docstring)."""
    result = score(series, truth, model.coordinate_kinds, model.coordinate_groups, mask=mask_fn(series.times_s))
    return {
        "angle_deg": result.overall("position"),
        "acceleration_deg_s2": result.overall("acceleration"),
        "torque_nm": result.overall("effort"),
        "root_rotation_deg": _root_rotation_deg(result),
        "root_translation_mm": result.root_translation_mm(),
        "max_abs_torque_nm": _largest_joint_torque(model, series.effort),
        "samples": result.samples,
    }


COUNTERS = ("resets", "gated_markers", "gated_imu", "numerical_rejections", "downweighted_markers")
_COLUMNS = (
    ("angle_deg", "angle °", ".2f"),
    ("acceleration_deg_s2", "acc °/s²", ".0f"),
    ("torque_nm", "τ N·m", ".2f"),
    ("root_rotation_deg", "root °", ".2f"),
    ("root_translation_mm", "root mm", ".1f"),
    ("max_abs_torque_nm", "max|τ|", ".0f"),
)
_COUNTER_HEADS = ("resets", "gated mk", "gated imu", "num rej", "dw mk")
#: Integer fields of PipelineStats that are levels, not counts (left out of the extra counters).
_LEVELS = ("visible_markers",)


def other_counters(row: dict) -> dict[str, int]:
    """The non-zero pipeline counters of a row that the table has no column for."""
    known = {"case", "method", "samples", *COUNTERS, *_LEVELS}
    return {k: v for k, v in row.items() if k not in known and isinstance(v, int) and v}


def _header() -> str:
    text = f"{'case':<20}{'method':<9}" + "".join(f"{head:>10}" for _, head, _ in _COLUMNS)
    text += "".join(f"{head:>10}" for head in _COUNTER_HEADS) + f"{'wall s':>8}"
    return text + "\n" + "-" * len(text)


def _format_row(row: dict) -> str:
    text = f"{row['case']:<20}{row['method']:<9}"
    for key, _, spec in _COLUMNS:
        value = row.get(key, float("nan"))
        text += f"{value:>10{spec}}" if math.isfinite(value) else f"{'-':>10}"
    for key in COUNTERS:
        text += f"{row[key]:>10}" if key in row else f"{'-':>10}"
    return text + f"{row['wall_s']:>8.1f}"


def run_case(case: StressCase, duration_s: float, methods: tuple[str, ...] = METHODS) -> tuple[dict, list[dict]]:
    """Simulate, calibrate and run every method on one case: (case summary, rows)."""
    nominal, true_model, session = simulate_case(case, duration_s)
    calibrated, gyro_bias, errors = calibrate(nominal, true_model, session)
    fraction, excursion_rad = beyond_limits(session)
    truth = session.truth_series()
    summary: dict[str, Any] = {
        "case": case.label,
        "model": nominal.name,
        "speed_factor": case.speed_factor,
        "seed": case.seed,
        "duration_s": duration_s,
        "beyond_limits_fraction": fraction,
        "beyond_limits_max_deg": math.degrees(excursion_rad),
        "calibration": dataclasses.asdict(errors),
        "truth_max_abs_torque_nm": _largest_joint_torque(nominal, truth.effort),
    }
    joints = ""
    if GROUP_JOINT in nominal.coordinate_groups:
        past_deg = math.degrees(excursion_rad)
        joints = f"{100.0 * fraction:.1f} % of joint samples past the URDF limits (up to {past_deg:.1f}°); "
    truth_torque = summary["truth_max_abs_torque_nm"]
    print(
        f"# {case.label} ({nominal.name}, {duration_s:g} s): {joints}calibration errors "
        f"{errors.orientation_deg:.2f}°, {errors.position_mm:.1f} mm, {errors.gyro_bias_rad_s:.4f} rad/s"
        + (f"; truth max|τ| {truth_torque:.0f} N·m" if math.isfinite(truth_torque) else "")
    )
    start = 0.5 if case.name == "stand" else STILL_S

    def mask(t: np.ndarray) -> np.ndarray:
        return (t >= start) & (t <= duration_s - 0.5)

    rows = []
    for method in methods:
        started = time.perf_counter()
        base = {"case": case.label, "method": method}
        try:
            series, counters = run_method(method, nominal, calibrated, gyro_bias, session)
        except RuntimeError as exc:  # the filter never initialised
            row = base | {"error": str(exc), "wall_s": time.perf_counter() - started}
            print(f"{case.label:<20}{method:<9}{exc}")
            rows.append(row)
            continue
        row = base | score_row(series, truth, nominal, mask) | (counters or {})
        row["wall_s"] = time.perf_counter() - started
        rows.append(row)
        print(_format_row(row))
    return summary, rows


def run_total_loss(quick: bool) -> list[dict]:
    """Table C (module docstring): rotation RMS (°) in total-loss gaps, markers only, against holding
    the filter's last estimate; one row per speed factor."""
    model = BodyModel.load(_rigid_body_file())
    rotation = [j for j, group in enumerate(model.coordinate_groups) if group == GROUP_ROOT_ROTATION]
    speeds, seeds = ((2.0, 4.0), (1,)) if quick else ((1.0, 2.0, 3.0, 4.0), (1, 2, 3))
    gaps = [(2.0 + TOTAL_LOSS_SPACING_S * k, TOTAL_LOSS_GAPS_S[k % 4]) for k in range(12)]
    duration_s = gaps[-1][0] + gaps[-1][1] + 2.0
    print(
        "\n## Stress C. Total marker loss, markers only: the hand-held rigid body in the stress style, "
        f"{duration_s:g} s sessions, every marker gone for {', '.join(f'{g:g}' for g in TOTAL_LOSS_GAPS_S)} s ×3, "
        f"seeds {', '.join(map(str, seeds))}; rotation RMS in the gaps (°), filter / holding its last estimate"
    )
    gap_columns = "".join(f"{f'{g:g} s gap':>17}" for g in TOTAL_LOSS_GAPS_S)
    print(f"{'speed':<8}{'peak rad/s':>11}{gap_columns}{'resets':>8}")
    rows = []
    for speed in speeds:
        errors: dict[float, tuple[list[np.ndarray], list[np.ndarray]]] = {g: ([], []) for g in TOTAL_LOSS_GAPS_S}
        peak, resets = 0.0, 0
        for seed in seeds:
            config = SimulationConfig(
                duration_s=duration_s, seed=seed, still_s=1.0, motion_style="stress", speed_factor=speed,
                include_cluster_markers=False, gaps=tuple(("all", start, length) for start, length in gaps),
            )  # fmt: skip
            session = simulate_session(model, config)
            truth = session.truth_series()
            peak = max(peak, max(float(np.linalg.norm(s.angular_velocity_rad_s)) for s in session.imu_samples))
            series, pipeline = ekf_series(model, session.marker_frames, [], Variant.MARKERS, None, PipelineConfig())
            resets += pipeline.stats.resets
            true_z = truth.position[np.searchsorted(truth.times_s, series.times_s)][:, rotation]
            for start, length in gaps:
                inside = (series.times_s >= start) & (series.times_s < start + length)
                last = np.flatnonzero(series.times_s < start)[-1]
                errors[length][0].append(series.position[inside][:, rotation] - true_z[inside])
                errors[length][1].append(series.position[last, rotation] - true_z[inside])
        row: dict[str, Any] = {"speed_factor": speed, "peak_gyro_rad_s": peak, "resets": resets}
        cells = []
        for length, (filtered, held) in errors.items():
            rms = [math.degrees(float(np.sqrt(np.mean(np.concatenate(e) ** 2)))) for e in (filtered, held)]
            row[f"gap_{length:g}_s"] = {"filter_deg": rms[0], "hold_deg": rms[1]}
            cells.append(f"{rms[0]:8.2f} /{rms[1]:6.2f}")
        rows.append(row)
        print(f"{speed:<8g}{peak:>11.1f}" + "".join(f"{c:>17}" for c in cells) + f"{resets:>8}")
    return rows


def slipped_samples(
    true_model: BodyModel, session: SimulatedSession, imu: str, turn_deg: float, at_s: float
) -> list[ImuSample]:
    """The session's IMU samples, those of ``imu`` from ``at_s`` on replaced by a simulation of the
    same session (same seed and motion) with that IMU turned by ``turn_deg`` about :data:`SLIP_AXIS`."""
    specs = list(true_model.imus)
    k = true_model.imu_names.index(imu)
    turned = specs[k].rotation @ pin.exp3(math.radians(turn_deg) * SLIP_AXIS / np.linalg.norm(SLIP_AXIS))
    specs[k] = dataclasses.replace(specs[k], orientation_xyzw=quaternion_xyzw(turned))
    slipped = simulate_session(true_model.with_imus(tuple(specs)), session.config)
    frame_id = specs[k].frame_id
    kept = [s for s in session.imu_samples if not (s.frame_id == frame_id and s.stamp_s >= at_s)]
    kept += [s for s in slipped.imu_samples if s.frame_id == frame_id and s.stamp_s >= at_s]
    return sorted(kept, key=lambda s: s.stamp_s)


def run_slips(quick: bool) -> list[dict]:
    """Table D (module docstring)."""
    duration_s = 10.0 if quick else 12.0
    imus = ("l_thigh_imu", "pelvis_imu") if quick else ("l_thigh_imu", "pelvis_imu", "r_forearm_imu", "l_foot_imu")
    turns = (30.0,) if quick else (30.0, 10.0)
    nominal, true_model, session = simulate_case(StressCase("stress", default_model_file(), 1.0, 1), duration_s)
    calibrated, bias, _ = calibrate(nominal, true_model, session)
    truth = session.truth_series()
    after_s = SLIP_AT_S + 2.0
    print(
        f"\n## Stress D. An IMU whose strap slips: stress 1× s1, {duration_s:g} s, full variant; one IMU turned on its "
        f"segment at {SLIP_AT_S:g} s for good; joint RMS from {after_s:g} s, realignment off "
        "(imu_check.realign_deg 0) / on"
    )
    print(f"{'IMU':<16}{'turn °':>7}{'off °':>9}{'resets':>8}{'on °':>9}{'resets':>8}  found")
    rows = []
    for imu in imus:
        for turn in turns:
            samples = slipped_samples(true_model, session, imu, turn, SLIP_AT_S)
            row: dict[str, Any] = {"imu": imu, "turn_deg": turn}
            for label, realign in (("off", 0.0), ("on", ImuCheckConfig().realign_deg)):
                config = PipelineConfig(imu_check=ImuCheckConfig(realign_deg=realign))
                series, pipeline = ekf_series(calibrated, session.marker_frames, samples, Variant.FULL, bias, config)
                result = score_row(series, truth, nominal, lambda t: (t >= after_s) & (t <= duration_s - 0.5))
                row[label] = {
                    "angle_deg": result["angle_deg"],
                    "resets": pipeline.stats.resets,
                    "realigned": pipeline.stats.realigned_imus.get(imu, []),
                }
            found = ", ".join(f"{deg:.1f}° at {t:.2f} s" for t, deg in row["on"]["realigned"]) or "not found"
            print(
                f"{imu:<16}{turn:>7g}{row['off']['angle_deg']:>9.2f}{row['off']['resets']:>8}"
                f"{row['on']['angle_deg']:>9.2f}{row['on']['resets']:>8}  {found}"
            )
            rows.append(row)
    return rows


def _between(start_s: float, end_s: float) -> Callable[[np.ndarray], np.ndarray]:
    """The mask of the stamps from ``start_s`` to ``end_s`` (score_row's ``mask_fn``)."""
    return lambda t: (t >= start_s) & (t <= end_s)


def run_clock_offsets(quick: bool) -> list[dict]:
    """Table E (module docstring); quick: stress 1× s1 at 0 and +20 ms, full variant, 10 s."""
    duration_s = 10.0 if quick else 12.0
    sessions = [("stress", 1.0, 1, ("full",) if quick else ("full", "gyro"))]
    if not quick:
        sessions += [("stress", 2.0, 2, ("full",)), ("gait", 1.0, 3, ("full",))]
    late_ms = (0.0, 20.0) if quick else (0.0, 5.0, 20.0, -20.0, 50.0, -50.0)
    settled_s = 6.0
    print(
        f"\n## Stress E. An IMU clock off the markers': {duration_s:g} s, every IMU stamp late by the given ms; joint "
        f"RMS over the motion and from {settled_s:g} s, the IMU clock search off (alignment.imu_clock_window_s 0) / on"
    )
    head = f"{'session':<14}{'method':<7}{'late ms':>8}{'off °':>8}{'from 6 s':>9}{'resets':>7}"
    print(head + f"{'on °':>8}{'from 6 s':>9}{'resets':>7}{'found ms':>10}{'applied':>9}")
    rows = []
    for style, speed, seed, methods in sessions:
        for late in late_ms:
            case = StressCase(
                style,
                default_model_file(),
                speed,
                seed,
                beyond_limits_rad=BEYOND_LIMITS_RAD if style == "stress" else 0.0,
                motion_style=style,
                imu_stamp_delay_s=late / 1000.0,
            )
            nominal, true_model, session = simulate_case(case, duration_s)
            calibrated, bias, _ = calibrate(nominal, true_model, session)
            truth = session.truth_series()
            for method in methods:
                row: dict[str, Any] = {"session": f"{style} {speed:g}× s{seed}", "method": method, "late_ms": late}
                for label, window_s in (("off", 0.0), ("on", AlignmentConfig().imu_clock_window_s)):
                    pipeline_config = PipelineConfig(alignment=AlignmentConfig(imu_clock_window_s=window_s))
                    series, pipeline = ekf_series(
                        calibrated, session.marker_frames, session.imu_samples, Variant(method), bias, pipeline_config
                    )
                    end_s = duration_s - 0.5
                    row[label] = {
                        "angle_deg": score_row(series, truth, nominal, _between(STILL_S, end_s))["angle_deg"],
                        "settled_deg": score_row(series, truth, nominal, _between(settled_s, end_s))["angle_deg"],
                        "resets": pipeline.stats.resets,
                        "found_ms": pipeline.stats.imu_clock_offset_s * 1000.0,
                        "applied": pipeline.stats.imu_clock_offset_applied,
                    }
                off, on = row["off"], row["on"]
                print(
                    f"{row['session']:<14}{method:<7}{late:>+8.0f}{off['angle_deg']:>8.2f}{off['settled_deg']:>9.2f}"
                    f"{off['resets']:>7}{on['angle_deg']:>8.2f}{on['settled_deg']:>9.2f}{on['resets']:>7}"
                    f"{on['found_ms']:>+10.2f}{'yes' if on['applied'] else 'no':>9}"
                )
                rows.append(row)
    return rows


def run_stress(quick: bool, out_dir: Path, broad_dir: Path | None = None) -> dict:
    """The five tables of the stress suite (module docstring); a JSON-able dict of their figures."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    duration_s = 8.0 if quick else 12.0
    print(
        f"\n## Stress A. Motion unlike gait, default filter (no tuning): {duration_s:g} s sessions, {STILL_S:g} s "
        f"still stand, truth up to {math.degrees(BEYOND_LIMITS_RAD):.0f}° past the joint limits, "
        "1 mm markers (3 mm where named); "
        f"IMUs mounted {IMU_ROTATION_DEG[0]:.0f}–{IMU_ROTATION_DEG[1]:.0f}° and "
        f"{IMU_OFFSET_M[0] * 100:.0f}–{IMU_OFFSET_M[1] * 100:.0f} cm off nominal, statically calibrated; "
        "scored over the motion"
    )
    print(_header())
    cases, rows = [], []
    for case in stress_cases(quick):
        summary, case_rows = run_case(case, duration_s, METHODS if quick else (*METHODS, SMOOTHED))
        cases.append(summary)
        rows += case_rows
    print(
        "(joint RMS: root excluded; root °: RMS of the 3 root angles; max|τ|: largest joint torque published; "
        "gated mk: marker × frame; hand-held: rigid body, no joints; sm. full: replay --smooth, full variant, "
        "counters of its forward pass)"
    )
    extra = [(row, other_counters(row)) for row in rows if other_counters(row)]
    if extra:
        print("other non-zero pipeline counters:")
    for row, counters in extra:
        print(f"  {row['case']} {row['method']}: " + ", ".join(f"{k} {v}" for k, v in counters.items()))
    broad_result = broad.run_broad(
        quick,
        out_dir,
        broad_dir,
        filter_config=FilterConfig(),
        trials=BROAD_TRIALS,
        gap_lengths_s=BROAD_GAPS_S,
        title="Stress B. BROAD with the default filter (not BROAD_FILTER)",
        png_name="bench_stress_broad.png",
        smoothed=not quick,
    )
    total_loss = run_total_loss(quick)
    slips = run_slips(quick)
    clocks = run_clock_offsets(quick)
    return {
        "duration_s": duration_s,
        "cases": cases,
        "rows": rows,
        "broad": broad_result,
        "total_loss": total_loss,
        "slips": slips,
        "clock_offsets": clocks,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m biomech_ekf.bench.stress [--quick] [--out DIR] [--broad-dir DIR] [--json FILE]``."""
    from biomech_ekf.runtime import limit_blas_threads

    parser = argparse.ArgumentParser(prog="python -m biomech_ekf.bench.stress", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer, shorter sessions (about a minute)")
    parser.add_argument("--out", default="bench_results", help="folder for the plots (default bench_results)")
    parser.add_argument("--broad-dir", help="folder of the BROAD .mat trials (default: ../shared/data/broad)")
    parser.add_argument("--json", help="write the results to this JSON file")
    args = parser.parse_args(argv)
    limit_blas_threads()
    started = time.perf_counter()
    result = run_stress(args.quick, Path(args.out), Path(args.broad_dir) if args.broad_dir else None)
    result["wall_s"] = time.perf_counter() - started
    print(f"\nstress suite done in {result['wall_s']:.0f} s")
    if args.json:
        write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
