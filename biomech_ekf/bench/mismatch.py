"""Subject/model mismatch (GitHub issue 9): what a real subject brings, and what ``scale`` recovers.

Every case simulates a *subject* that differs from the default full-body model
(:mod:`biomech_ekf.simulation.subject`): markers placed off the model's positions (RMS
``marker_placement_m``), segment lengths within ±``segment_scale_fraction``, soft-tissue artefact
of RMS ``soft_tissue_m`` (×1.8 thigh, ×1.4 shank, IMU straps 30 % of it plus a small rotation),
and IMUs mounted off their nominal poses (:func:`.stress.perturbed_imus`: 20–60°, 2–4 cm). The
session: :data:`STILL_S` s of still standing (the static trial), a 1 s onset, then gait
(:class:`~biomech_ekf.simulation.motion.Motion`, the default style), 1 mm marker noise, 1 %
dropouts, IMU noise and biases as the simulator's defaults.

Each case is processed with three models:

* ``nominal``: the default model as shipped;
* ``scaled``: ``biomech-ekf scale`` (:func:`~biomech_ekf.lab_import.scaling.scale_model`, marker
  map ``config/marker_maps/plug_in_gait_full_body.yaml``, the subject's 75 kg, stature from the
  markers) on the mean marker positions of the still stand: segment lengths from joint-centre
  distances, every marker placed from the static pose in the landmark frames;
* ``ref``: the same with the still stand as the reference posture (``reference_pose={}``: the
  subject stood in the template's neutral stance, as the simulated one does), markers placed in
  that posture's segment frames (:func:`~biomech_ekf.lab_import.scaling.place_in_reference_pose`).

With each model: the static calibration (:func:`~biomech_ekf.calibration.static.calibrate_static`
over the still stand less 0.2 s at each end) and its error against the subject's true IMU poses
(IMU-in-segment orientation °, position mm; largest and RMS over the IMUs); then the standard
pipeline (IK + 6 Hz Butterworth + RNEA, :func:`.baselines.standard_pipeline`) and the EKF variants
markers / gyro / full through the :class:`~biomech_ekf.pipeline.Pipeline` with the default
``PipelineConfig()`` on the calibrated model. Scored against the subject's truth (same
coordinates) over the gait (from ``STILL_S`` to 0.5 s before the end), joint RMS as in
:mod:`.stress`: angle °, acceleration °/s², torque N·m, and the re-initialisations. Per model
also the *model error*: the RMS of the segment-length errors (thigh, shank, upper arm, torso:
joint-centre distances) against the subject's, and the IK marker residual (mm per coordinate)
on the subject's bone-fixed markers (no noise, no soft tissue) at :data:`IK_FRAMES` moving frames.

Cases: ``all`` (10 mm placement, ±5 % lengths, 10 mm soft tissue: the issue's subject); full mode
adds ``none`` (the subject is the model), ``sta`` (soft tissue only) and ``all-rs`` (``all`` with
rigid IMU straps: the skin moves the markers but not the IMUs) and ``all-st`` (``all`` with the
subject standing 3° RMS per joint off the neutral stance during the static trial: what ``ref``
then inherits). Full mode ends with :func:`run_functional_hips`: the hip centres of
``scale --functional-hips`` (SCoRE on a stress-motion trial of the same subject) against the
regression's, for every case and ``pl`` (placement and lengths, no soft tissue).

``python -m biomech_ekf.bench.mismatch [--quick]`` prints the table (quick: the ``all`` case,
8 s); :func:`biomech_ekf.bench.run_benchmarks` runs it as the section ``mismatch``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from biomech_ekf.bench.baselines import ekf_series, standard_pipeline
from biomech_ekf.bench.results import write_json
from biomech_ekf.bench.stress import perturbed_imus, pipeline_counters, score_row
from biomech_ekf.calibration.static import calibrate_static, rotation_angle_deg
from biomech_ekf.calibration.windows import collect_window
from biomech_ekf.estimation.initialisation import solve_ik
from biomech_ekf.lab_import.scaling import read_marker_map, scale_model
from biomech_ekf.model.body_model import GROUP_JOINT, BodyModel
from biomech_ekf.observation.measurement_model import MeasurementModel
from biomech_ekf.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.parameters import default_model_file
from biomech_ekf.simulation.session import SimulatedSession, SimulationConfig, simulate_session
from biomech_ekf.simulation.subject import STRAP_FRACTION, joint_centre_distances_m

STILL_S = 3.0
CALIBRATION_TRIM_S = 0.2
MARKER_NOISE_M = 0.001
SUBJECT_MASS_KG = 75.0
MARKER_MAP = "plug_in_gait_full_body.yaml"
IK_FRAMES = 10
METHODS = ("pipeline", "markers", "gyro", "full")
#: nominal: the shipped model; scaled: ``scale`` (landmark frames); ref: ``scale`` with the
#: static trial as the reference posture (``reference_pose={}``, the neutral stance).
MODELS = ("nominal", "scaled", "ref")
#: (segment, child segment) pairs whose joint-centre distance is a segment length.
LENGTHS = (
    ("l_thigh", "l_shank"),
    ("r_thigh", "r_shank"),
    ("l_shank", "l_foot"),
    ("r_shank", "r_foot"),
    ("l_upper_arm", "l_forearm"),
    ("r_upper_arm", "r_forearm"),
    ("torso", "head"),
)


@dataclass(frozen=True)
class MismatchCase:
    """One simulated subject."""

    name: str
    marker_placement_m: float
    segment_scale_fraction: float
    soft_tissue_m: float
    strap_fraction: float = STRAP_FRACTION
    stance_rms_deg: float = 0.0  # the stand's joint angles: N(0, this) off the neutral stance
    seed: int = 1


def mismatch_cases(quick: bool) -> list[MismatchCase]:
    """The bench's subjects (module docstring)."""
    everything = MismatchCase("all", 0.010, 0.05, 0.010)
    if quick:
        return [everything]
    return [
        MismatchCase("none", 0.0, 0.0, 0.0),
        MismatchCase("sta", 0.0, 0.0, 0.010),
        everything,
        MismatchCase("all-rs", 0.010, 0.05, 0.010, strap_fraction=0.0),
        MismatchCase("all-st", 0.010, 0.05, 0.010, stance_rms_deg=3.0),
    ]


def marker_map_file() -> Path:
    """The marker map of the project's own marker set."""
    return default_model_file().parents[1] / "marker_maps" / MARKER_MAP


def simulate_case(case: MismatchCase, duration_s: float, **overrides: Any) -> tuple[BodyModel, SimulatedSession]:
    """(the nominal model, the subject's session; ``session.subject`` holds the true model).
    ``overrides``: SimulationConfig fields for another session of the same subject (the motion)."""
    nominal = BodyModel.load(default_model_file())
    mounted = nominal.with_imus(perturbed_imus(nominal, np.random.default_rng(1000 + case.seed)))
    joints = [n for n, g in zip(nominal.coordinate_names, nominal.coordinate_groups, strict=True) if g == GROUP_JOINT]
    stance = np.random.default_rng(2000 + case.seed).normal(0.0, math.radians(case.stance_rms_deg), len(joints))
    config = SimulationConfig(
        duration_s=duration_s,
        seed=case.seed,
        marker_noise_m=MARKER_NOISE_M,
        still_s=STILL_S,
        marker_placement_m=case.marker_placement_m,
        segment_scale_fraction=case.segment_scale_fraction,
        soft_tissue_m=case.soft_tissue_m,
        strap_fraction=case.strap_fraction,
        start_pose=dict(zip(joints, stance.tolist(), strict=True)) if case.stance_rms_deg > 0.0 else None,
    )
    return nominal, simulate_session(mounted, dataclasses.replace(config, **overrides))


def _still_window(session: SimulatedSession) -> tuple[float, float]:
    start, end = session.still_window
    return start + CALIBRATION_TRIM_S, end - CALIBRATION_TRIM_S


def static_marker_means(session: SimulatedSession) -> dict[str, np.ndarray]:
    """Mean position of every label over the still stand (what ``scale`` reads from a bag)."""
    start, end = _still_window(session)
    frames = [f for f in session.marker_frames if start <= f.stamp_s <= end]
    positions = np.array([f.positions_m for f in frames])
    means = np.nanmean(positions, axis=0)
    return {label: means[i] for i, label in enumerate(session.marker_labels) if np.all(np.isfinite(means[i]))}


def scaled_model(session: SimulatedSession, out_dir: Path, reference_pose: dict[str, float] | None = None) -> BodyModel:
    """``scale`` on the session's still stand (module docstring); the model it writes."""
    result = scale_model(
        static_marker_means(session),
        read_marker_map(marker_map_file()),
        mass_kg=SUBJECT_MASS_KG,
        out_dir=out_dir,
        reference_pose=reference_pose,
    )
    return BodyModel.load(result.model_file)


@dataclass(frozen=True)
class CalibrationErrors:
    """Static-calibration error against the subject's true IMU poses (largest and RMS)."""

    max_deg: float
    max_mm: float
    rms_deg: float
    rms_mm: float


def calibrate(
    model: BodyModel, session: SimulatedSession
) -> tuple[BodyModel, dict[str, np.ndarray], CalibrationErrors]:
    """Static calibration of ``model`` over the still stand: (calibrated model, gyro biases, errors)."""
    start, end = _still_window(session)
    window = collect_window(session.measurements, start, end)
    calibration = calibrate_static(model, window.marker_frames, window.imu_samples).calibration()
    assert session.subject is not None  # simulate_session always records it
    truth = {s.name: s for s in session.subject.imus}
    errors = np.array(
        [
            (
                rotation_angle_deg(e.rotation.T @ truth[e.name].rotation),
                1000.0 * float(np.linalg.norm(e.position_m - truth[e.name].position_m)),
            )
            for e in calibration.imus
        ]
    )
    rms = np.sqrt(np.mean(errors**2, axis=0))
    worst = errors.max(axis=0)
    return (
        calibration.apply(model).model,
        calibration.gyro_bias,
        CalibrationErrors(float(worst[0]), float(worst[1]), float(rms[0]), float(rms[1])),
    )


def length_error_mm(model: BodyModel, subject: BodyModel) -> float:
    """RMS (mm) of the :data:`LENGTHS` joint-centre distances of ``model`` against ``subject``'s."""
    own, true = joint_centre_distances_m(model, LENGTHS), joint_centre_distances_m(subject, LENGTHS)
    return 1000.0 * float(np.sqrt(np.mean((own - true) ** 2)))


def ik_residual_mm(model: BodyModel, session: SimulatedSession, frames: int = IK_FRAMES) -> float:
    """RMS IK marker residual (mm per coordinate) of ``model`` on the subject's bone-fixed marker
    positions (truth less soft tissue, no noise) at ``frames`` evenly spread moving frames."""
    times = session.marker_truth.times
    moving = np.flatnonzero(times >= STILL_S + 1.0)
    picks = moving[np.linspace(0, moving.size - 1, frames).astype(int)]
    bone = session.marker_truth_m - (session.soft_tissue_m if session.soft_tissue_m.size else 0.0)
    column = {label: i for i, label in enumerate(session.marker_labels)}
    indices = np.array([i for i, m in enumerate(model.markers) if m.position_m is not None and m.label in column])
    measure = MeasurementModel(model)
    squares = [
        solve_ik(model, measure, indices, bone[k, [column[model.markers[i].label] for i in indices]]).rms_residual_m
        ** 2
        for k in picks
    ]
    return 1000.0 * math.sqrt(float(np.mean(squares)))


_COLUMNS = (
    ("length_mm", "len mm", ".1f"),
    ("ik_mm", "IK mm", ".1f"),
    ("cal_max_deg", "cal °", ".2f"),
    ("cal_max_mm", "cal mm", ".1f"),
    ("cal_rms_deg", "cal rms°", ".2f"),
    ("cal_rms_mm", "rms mm", ".1f"),
)
_METHOD_COLUMNS = (
    ("angle_deg", "angle °", ".2f"),
    ("acceleration_deg_s2", "acc °/s²", ".0f"),
    ("torque_nm", "τ N·m", ".2f"),
)


def _header() -> str:
    text = f"{'case':<8}{'model':<8}" + "".join(f"{head:>9}" for _, head, _ in _COLUMNS)
    text += f"  {'method':<9}" + "".join(f"{head:>10}" for _, head, _ in _METHOD_COLUMNS) + f"{'resets':>8}"
    return text + "\n" + "-" * len(text)


def _format(value: float, spec: str, width: int) -> str:
    return f"{value:>{width}{spec}}" if math.isfinite(value) else f"{'-':>{width}}"


def _format_row(row: dict, first: bool) -> str:
    if first:
        text = f"{row['case']:<8}{row['model']:<8}" + "".join(_format(row[k], s, 9) for k, _, s in _COLUMNS)
    else:
        text = " " * (16 + 9 * len(_COLUMNS))
    text += f"  {row['method']:<9}"
    if "error" in row:
        return text + row["error"]
    text += "".join(_format(row[k], s, 10) for k, _, s in _METHOD_COLUMNS)
    return text + (f"{row['resets']:>8}" if "resets" in row else f"{'-':>8}")


def run_case(case: MismatchCase, duration_s: float, work_dir: Path) -> list[dict]:
    """Simulate one subject; calibrate and run every method with the nominal and the scaled model."""
    nominal, session = simulate_case(case, duration_s)
    assert session.subject is not None
    truth = session.truth_series()

    def mask(t: np.ndarray) -> np.ndarray:
        return (t >= STILL_S) & (t <= duration_s - 0.5)

    rows = []
    for name in MODELS:
        if name == "nominal":
            model = nominal
        else:
            model = scaled_model(session, work_dir / f"{case.name}_{name}", {} if name == "ref" else None)
        calibrated, gyro_bias, errors = calibrate(model, session)
        base = {
            "case": case.name,
            "model": name,
            "length_mm": length_error_mm(model, session.subject),
            "ik_mm": ik_residual_mm(model, session),
            "cal_max_deg": errors.max_deg,
            "cal_max_mm": errors.max_mm,
            "cal_rms_deg": errors.rms_deg,
            "cal_rms_mm": errors.rms_mm,
        }
        for index, method in enumerate(METHODS):
            started = time.perf_counter()
            row = base | {"method": method}
            try:
                if method == "pipeline":
                    series = standard_pipeline(model, session.marker_frames)
                else:
                    series, pipeline = ekf_series(
                        calibrated,
                        session.marker_frames,
                        session.imu_samples,
                        Variant(method),
                        gyro_bias,
                        PipelineConfig(),
                    )
                    row |= pipeline_counters(pipeline, set(session.imu_topics))
                row |= score_row(series, truth, model, mask)
            except RuntimeError as exc:  # the filter never initialised
                row["error"] = str(exc)
            row["wall_s"] = time.perf_counter() - started
            rows.append(row)
            print(_format_row(row, index == 0))
    return rows


def true_hip_centres(session: SimulatedSession) -> dict[str, np.ndarray]:
    """The subject's hip joint centres (side → lab position) in the still stand."""
    import pinocchio as pin

    subject = session.subject
    assert subject is not None
    data = subject.create_data()
    pin.forwardKinematics(subject.pin_model, data, subject.q_from_z(session.marker_truth.z[0]))
    return {side: data.oMi[subject.pin_model.getJointId(f"{side}_hip_flexion")].translation.copy() for side in "lr"}


def run_functional_hips(cases: Sequence[MismatchCase], duration_s: float = 10.0) -> list[dict]:
    """SCoRE hip centres (``scale --functional-hips``) against the regression, per subject: the
    movement trial a second session of the same subject (same seed) in the stress motion."""
    from biomech_ekf.lab_import.functional_joints import check_fit, fit_hip_centre
    from biomech_ekf.lab_import.records import LabFileError

    print(
        f"\n## Functional hip centres (SCoRE) against the map's regression: the movement trial a {duration_s:g} s "
        "stress-motion session of the same subject; error = distance to the true static hip centre"
    )
    print(f"{'case':9s} {'side':4s} {'regression mm':>13s} {'functional mm':>13s}  {'scale':8s} fit")
    mapping = read_marker_map(marker_map_file())
    rows = []
    for case in cases:
        _, session = simulate_case(case, STILL_S + 1.0)
        static = static_marker_means(session)
        truth = true_hip_centres(session)
        with tempfile.TemporaryDirectory(prefix="biomech_ekf_hips_") as scratch:
            regression = scale_model(static, mapping, mass_kg=SUBJECT_MASS_KG, out_dir=scratch).joint_centres_m
        _, movement = simulate_case(
            case, duration_s, still_s=1.0, motion_style="stress", include_cluster_markers=False, start_pose=None
        )
        tracks = np.array([f.positions_m for f in movement.marker_frames])
        labels = list(movement.marker_labels)
        for side in "lr":
            row = {
                "case": case.name,
                "side": side,
                "regression_mm": 1e3 * float(np.linalg.norm(np.array(regression[f"{side}_hip"]) - truth[side])),
            }
            fit = fit_hip_centre(static, labels, tracks, mapping.markers, side)
            row["functional_mm"] = 1e3 * float(np.linalg.norm(fit.centre_m - truth[side]))
            row["fit"] = fit.summary()
            try:
                check_fit(fit, side)
            except LabFileError:
                row["refused"] = True
            rows.append(row)
            verdict = "refuses" if row.get("refused") else "uses it"
            print(
                f"{case.name:9s} {side:4s} {row['regression_mm']:13.1f} {row['functional_mm']:13.1f}  "
                f"{verdict:8s} {row['fit']}"
            )
    return rows


def run_mismatch(quick: bool, out_dir: Path | None = None) -> dict:
    """The mismatch table (module docstring); a JSON-able dict of its figures. ``out_dir``
    keeps the scaled models (default: a temporary folder)."""
    duration_s = 8.0 if quick else 12.0
    print(
        f"\n## Subject/model mismatch: {duration_s:g} s gait sessions with a {STILL_S:g} s still stand, "
        "IMUs mounted 20–60° and 2–4 cm off nominal; each case with the nominal model and after `scale` "
        "from its still stand, static calibration, default filter; scored over the gait"
    )
    print(_header())
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="biomech_ekf_mismatch_") as scratch:
        work_dir = Path(out_dir) / "mismatch_models" if out_dir is not None else Path(scratch)
        for case in mismatch_cases(quick):
            rows += run_case(case, duration_s, work_dir)
    print(
        "(cases: none = the subject is the model; sta = 10 mm soft tissue only; all = 10 mm placement, "
        "±5 % lengths, 10 mm soft tissue; all-rs = all with rigid IMU straps; all-st = all, the stand 3° RMS "
        "per joint off neutral. models: scaled = scale, landmark "
        "frames; ref = scale with the stand as reference posture. len mm: RMS segment-length error; "
        "IK mm: IK residual on the subject's bone-fixed markers; cal: static calibration vs the true IMU "
        "poses, largest and RMS over the IMUs; joint RMS, root excluded)"
    )
    result: dict = {"duration_s": duration_s, "rows": rows}
    if not quick:
        hip_cases = [*mismatch_cases(False), MismatchCase("pl", 0.010, 0.05, 0.0)]
        result["functional_hips"] = run_functional_hips(hip_cases)
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m biomech_ekf.bench.mismatch [--quick] [--out DIR] [--json FILE]``."""
    from biomech_ekf.runtime import limit_blas_threads

    parser = argparse.ArgumentParser(prog="python -m biomech_ekf.bench.mismatch", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the 'all' case only, 8 s")
    parser.add_argument("--out", help="keep the scaled models in this folder (default: a temporary one)")
    parser.add_argument("--json", help="write the results to this JSON file")
    args = parser.parse_args(argv)
    limit_blas_threads()
    started = time.perf_counter()
    result = run_mismatch(args.quick, Path(args.out) if args.out else None)
    result["wall_s"] = time.perf_counter() - started
    print(f"\nmismatch bench done in {result['wall_s']:.0f} s")
    if args.json:
        write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
