"""Real gait against OpenSim: the Gait10dof18musc example (subject01), markers + force plates.

The lab path end to end, as a user runs it (``biomech-ekf import``, ``scale``, ``replay``):

1. import ``subject01_static.trc``, ``subject01_walk.trc`` and ``subject01_walk_grf.mot`` (Y up →
   Z up; the two plates named and put on the feet by ``subject01_walk_grf.xml``: ``right`` on
   ``calcn_r`` → ``r_foot``, ``left`` on ``calcn_l`` → ``l_foot``);
2. scale the full-body template from the static trial with ``config/marker_maps/opensim_gait10dof.yaml``
   (72.6 kg, the mass of OpenSim's scaled ``subject01.osim``);
3. replay the walk, markers only, with the force plates, through the project's ``Pipeline`` with
   the default configuration (the node's; causal); and the standard offline pipeline (per-frame
   IK, 6 Hz zero-lag Butterworth, central differences, RNEA with the same plates) as a third line;
4. compare with OpenSim's own ``subject01_walk_IK.mot`` and ``subject01_walk_ID.sto``: hip, knee
   and ankle flexion angles and moments, both sides — RMS difference, Pearson correlation, a PNG
   over the gait cycle — and the root residual force in % body weight.

Sign conventions (OpenSim Gait10dof18musc → ours): ``hip_flexion_*`` + = flexion, same;
``knee_angle_*`` + = *extension* (flexion is negative, range −120°..10°), ours
``*_knee_flexion`` + = flexion: OpenSim's knee angle and knee moment are negated; ``ankle_angle_*``
+ = dorsiflexion, same as ``*_ankle_dorsiflexion``. Moments are generalised forces along each
coordinate in both (N·m, + in the coordinate's positive direction: a hip flexor, a knee flexor
(ours; OpenSim's knee moment is an extensor moment), an ankle dorsiflexor moment), divided by the
body mass here. OpenSim's model is planar (pelvis tilt and translations, 1-DOF hips, knees, ankles,
lumbar); ours is 3-D (34 DOF, arms dropped and lumped into the torso as OpenSim does); its hip
centres come from OpenSim's scaled generic model, ours from Harrington et al. (2007).
``run_opensim_gait(out_dir, data_dir=None)`` returns ``{"skipped": reason}`` when the data is absent.
"""

from __future__ import annotations

import itertools
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

#: The issue's targets: angles RMS ≤ 5°, r ≥ 0.95; moments RMS ≤ 0.15 N·m/kg, r ≥ 0.9.
TARGETS = {"angle_rms_deg": 5.0, "angle_r": 0.95, "moment_rms_nm_kg": 0.15, "moment_r": 0.9}
MASS_KG = 72.6  # subject01.osim: sum of its body masses
GRAVITY = 9.80665
JOINTS = ("hip", "knee", "ankle")
SIDES = ("r", "l")
OURS = {"hip": "hip_flexion", "knee": "knee_flexion", "ankle": "ankle_dorsiflexion"}
#: OpenSim coordinate → (our coordinate, sign): ours = sign × OpenSim's.
COORDINATES = {
    f"{opensim}_{side}": (f"{side}_{ours}", sign)
    for side in SIDES
    for opensim, ours, sign in (
        ("hip_flexion", "hip_flexion", 1.0),
        ("knee_angle", "knee_flexion", -1.0),
        ("ankle_angle", "ankle_dorsiflexion", 1.0),
    )
}
#: The lines compared with OpenSim: the causal EKF, ``replay --smooth``, the standard pipeline.
METHODS = ("ekf", "ekf_smoothed", "ik_butterworth")
#: The first and last seconds left out of the scores (the filter's start, filtfilt's ends).
EDGE_S = 0.1


def default_data_dir() -> Path:
    """``$BIOMECH_EKF_OPENSIM_DIR``, else ``../shared/data/opensim_gait10dof`` beside the repository."""
    env = os.environ.get("BIOMECH_EKF_OPENSIM_DIR")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2].parent / "shared" / "data" / "opensim_gait10dof"


FILES = (
    "subject01_static.trc",
    "subject01_walk.trc",
    "subject01_walk_grf.mot",
    "subject01_walk_grf.xml",
    "subject01_walk_IK.mot",
    "subject01_walk_ID.sto",
)


def _table(path: Path) -> dict[str, np.ndarray]:
    from biomech_ekf.lab_import.grf_mot import read_mot_table

    _, columns, data = read_mot_table(path)
    return {c: data[:, i] for i, c in enumerate(columns)}


def _stats(ours: np.ndarray, reference: np.ndarray) -> dict[str, float]:
    good = np.isfinite(ours) & np.isfinite(reference)
    a, b = ours[good], reference[good]
    return {
        "rms": float(np.sqrt(np.mean((a - b) ** 2))),
        "r": float(np.corrcoef(a, b)[0, 1]),
        "bias": float(np.mean(a - b)),
    }


def _heel_strikes(times: np.ndarray, vertical_n: np.ndarray, threshold: float = 20.0) -> np.ndarray:
    loaded = vertical_n > threshold
    rising = np.flatnonzero(loaded[1:] & ~loaded[:-1]) + 1
    return times[rising]


def opensim_hip_centre_mm(osim_path: Path) -> tuple[float, float, float]:
    """The hip centres of an OpenSim model (``hip_r``/``hip_l`` in the pelvis) as offsets from the
    mid-ASIS in the ASIS-sacrum frame of its own ``R.ASIS``/``L.ASIS``/``V.Sacral`` markers (the
    frame :func:`~biomech_ekf.lab_import.scaling.hip_centres` uses): (posterior, inferior,
    lateral) mm, both sides averaged — what ``hip_regression: given`` takes."""
    import xml.etree.ElementTree as ET

    from biomech_ekf.lab_import.scaling import hip_centres

    root = ET.parse(osim_path).getroot()

    def vector(element: ET.Element | None, what: str) -> np.ndarray:
        if element is None or element.text is None:
            raise ValueError(f"{osim_path}: no {what}")
        return np.array([float(v) for v in element.text.split()])

    markers = {
        m.get("name"): vector(m.find("location"), f"location of marker {m.get('name')}")
        for m in root.iter("Marker")
        if (m.findtext("socket_parent_frame") or "").endswith("/pelvis")
    }
    hips = {}
    for side in SIDES:
        joint = next((j for j in root.iter() if j.get("name") == f"hip_{side}"), None)
        frame = None if joint is None else joint.find(".//PhysicalOffsetFrame")
        if frame is None or not (frame.findtext("socket_parent") or "").endswith("/pelvis"):
            raise ValueError(f"{osim_path}: joint hip_{side} has no pelvis offset frame")
        hips[side] = vector(frame.find("translation"), f"hip_{side} translation")
    r_asis, l_asis, back = (markers[k] for k in ("R.ASIS", "L.ASIS", "V.Sacral"))
    _, frame_rotation, _ = hip_centres(r_asis, l_asis, back, "harrington2007")  # the frame only
    mid = 0.5 * (r_asis + l_asis)
    local = np.array([frame_rotation.T @ (hips[side] - mid) for side in SIDES]) * 1e3
    return float(-local[:, 0].mean()), float(-local[:, 2].mean()), float(np.abs(local[:, 1]).mean())


def run_opensim_gait(out_dir: str | Path, data_dir: str | Path | None = None) -> dict[str, Any]:
    """The comparison; prints its tables, writes ``opensim_gait.png`` into ``out_dir``.

    With ``subject01.osim`` beside the data, the comparison runs a second time on a model scaled
    with OpenSim's own hip centres (``hip_regression: given``, :func:`opensim_hip_centre_mm`):
    ``results["opensim_hip_centres"]``, the share of the difference that is the hip centre."""
    from biomech_ekf.bag.reader import read_measurements
    from biomech_ekf.dynamics.inverse_dynamics import ForcePlate
    from biomech_ekf.lab_import import import_files
    from biomech_ekf.lab_import.bag_out import segment_of_body
    from biomech_ekf.lab_import.scaling import scale_from_bag
    from biomech_ekf.pipeline.parameters import config_dir

    directory = Path(data_dir) if data_dir is not None else default_data_dir()
    print("\n## Real gait vs OpenSim (Gait10dof18musc subject01: markers + 2 force plates)")
    missing = [f for f in FILES if not (directory / f).is_file()]
    if missing:
        reason = (
            f"OpenSim example data not found in {directory} (missing {', '.join(missing)}; set "
            "BIOMECH_EKF_OPENSIM_DIR): skipped"
        )
        print(reason)
        return {"skipped": reason}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    marker_map = config_dir() / "marker_maps" / "opensim_gait10dof.yaml"
    osim = directory / "subject01.osim"
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="opensim_gait_") as tmp:
        tmp_path = Path(tmp)
        static_bag, _ = import_files([directory / "subject01_static.trc"], tmp_path / "static")
        walk_bag, recording = import_files(
            [directory / "subject01_walk.trc", directory / "subject01_walk_grf.mot"], tmp_path / "walk"
        )
        scaled = scale_from_bag(static_bag, marker_map, mass_kg=MASS_KG, out_dir=out / "opensim_subject01")
        given = None
        if osim.is_file():
            given = opensim_hip_centre_mm(osim)
            posterior, inferior, lateral = given
            map_text = marker_map.read_text(encoding="utf-8").replace(
                "\nhip_regression: harrington2007\n",
                f"\nhip_regression: given\nhip_centre_mm: {{posterior: {posterior}, inferior: {inferior}, "
                f"lateral: {lateral}}}\n",
            )
            if "\nhip_regression: given\n" not in map_text:
                raise RuntimeError(f"{marker_map}: no 'hip_regression: harrington2007' line to replace")
            given_map = tmp_path / "opensim_gait10dof_given_hips.yaml"
            given_map.write_text(map_text, encoding="utf-8")
            scaled_given = scale_from_bag(
                static_bag, given_map, mass_kg=MASS_KG, out_dir=out / "opensim_subject01_opensim_hips"
            )
        plates = tuple(
            ForcePlate(p.name, segment_of_body(p.applied_to_body) or "", np.zeros(3), np.eye(3))
            for p in recording.plates
        )
        topics = {f"/force_plate/{p.name}": p.name for p in recording.plates}
        measurements = [m for _, m in read_measurements(walk_bag, "/markers", [], topics, require_imus=False)]
    prep_s = time.perf_counter() - started
    knee_translation = opensim_knee_translation(osim) if osim.is_file() else None
    lines, times, wall_s = _run_methods(scaled.model_file, measurements, plates, knee_translation)
    results: dict[str, Any] = {
        "model": str(scaled.model_file),
        "segment_lengths_m": scaled.lengths_m,
        "estimates": len(lines["ekf"][0]),
        "frames": len(times),
        "targets": TARGETS,
        "wall_s": {"import_scale": prep_s, **wall_s},
    }
    scores, curves = _score(directory, times, lines)
    results.update(scores)
    _print(results)
    if "ik_butterworth_knee" in results:
        print(
            "ik_butterworth, each knee moment as OpenSim's generalised force (+ F·dp/dθ of its translating knee, "
            "read from subject01.osim):"
        )
        for name, row in results["ik_butterworth_knee"]["joints"].items():
            if "knee" in name:
                print(
                    f"{'ik_bw + knee':15s} {name:20s} {'':>8s} {'':>6s} {'':>7s} {row['moment_rms_nm_kg']:7.3f} "
                    f"{row['moment_r']:6.3f} {row['moment_bias_nm_kg']:6.3f}"
                )
    results["plot"] = str(_plot(out / "opensim_gait.png", times, curves, recording))
    if given is not None:
        print(
            f"\nthe same on a model scaled with OpenSim's hip centres (read from subject01.osim: "
            f"{given[0]:.1f} mm posterior, {given[1]:.1f} inferior, {given[2]:.1f} lateral of the mid-ASIS; "
            f"Harrington's here: {_harrington_mm(scaled)})"
        )
        given_lines, given_times, _ = _run_methods(scaled_given.model_file, measurements, plates)
        given_scores, _ = _score(directory, given_times, given_lines)
        results["opensim_hip_centres"] = {"hip_centre_mm": list(given), **given_scores}
        _print_rows(given_scores)
    return results


def _harrington_mm(scaled: Any) -> str:
    """Harrington's offsets on the scaled subject's pelvis (its width and depth from ``scaling.yaml``)."""
    import yaml

    from biomech_ekf.lab_import.scaling import hip_centres

    report = yaml.safe_load((scaled.model_file.parent / "scaling.yaml").read_text(encoding="utf-8"))
    half_width, depth = 0.5 * report["pelvis_width_m"], report["pelvis_depth_m"]
    hips, _, _ = hip_centres(
        np.array([0.0, -half_width, 0.0]),
        np.array([0.0, half_width, 0.0]),
        np.array([-depth, 0.0, 0.0]),
        "harrington2007",
    )
    x, y, z = 1e3 * hips["l"]
    return f"{-x:.1f} posterior, {-z:.1f} inferior, {y:.1f} lateral"


def _run_methods(
    model_file: Path, measurements: list, plates: tuple, knee_translation: dict[str, tuple[Any, Any]] | None = None
) -> tuple[dict[str, tuple], np.ndarray, dict[str, float]]:
    """The three lines on one model: (method → (times, names, position, effort)), frame times, wall s.
    With ``knee_translation`` (:func:`opensim_knee_translation`) a fourth, ``ik_butterworth_knee``:
    the standard pipeline's with each knee moment as OpenSim's generalised force (:func:`_knee_term`)."""
    from biomech_ekf.bench.baselines import fill_gaps, lowpass_derivatives, marker_array, per_frame_ik
    from biomech_ekf.dynamics.inverse_dynamics import InverseDynamics
    from biomech_ekf.evaluation import series_from_estimates
    from biomech_ekf.measurements import MarkerFrame, WrenchSample
    from biomech_ekf.model.body_model import BodyModel
    from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant
    from biomech_ekf.pipeline.smoothing import FixedIntervalSmoother, SmoothingConfig, smoothing_pipeline_config

    model = BodyModel.load(model_file)
    frames = [m for m in measurements if isinstance(m, MarkerFrame)]
    wrenches = [m for m in measurements if isinstance(m, WrenchSample)]
    order = sorted(range(len(measurements)), key=lambda i: (measurements[i].stamp_s, i))
    # --- our filter, default configuration, markers only, plates on the feet
    config = PipelineConfig(
        variant=Variant.MARKERS, force_plates=plates, plate_by_source={p.name: p.name for p in plates}
    )
    pipeline = Pipeline(model, config)
    started = time.perf_counter()
    estimates = []
    for i in order:
        estimates += pipeline.push(measurements[i], measurements[i].stamp_s)
    estimates += pipeline.flush()
    ekf_s = time.perf_counter() - started
    ekf = series_from_estimates(estimates)
    # --- the same, offline: replay --smooth (the smoothing prior, a backward RTS pass)
    smoothing_pipeline = Pipeline(model, smoothing_pipeline_config(config, model, SmoothingConfig()))
    smoother = FixedIntervalSmoother(smoothing_pipeline)
    started = time.perf_counter()
    for i in order:
        smoothing_pipeline.push(measurements[i], measurements[i].stamp_s)
    smoothing_pipeline.flush()
    smoothed = series_from_estimates(smoother.smoothed())
    smoothed_s = time.perf_counter() - started
    # --- standard pipeline: IK, 6 Hz Butterworth, differences, RNEA with the plates at the frames
    started = time.perf_counter()
    times, markers = marker_array(model, frames)
    z, known = per_frame_ik(model, markers)
    zf, zd, zdd = lowpass_derivatives(times, fill_gaps(times, z, known))
    dynamics = InverseDynamics(model, plates)
    by_plate = {p.name: [w for w in wrenches if w.plate == p.name] for p in plates}
    tau = np.zeros_like(zf)
    knee_tau = np.zeros_like(zf)
    for k, t in enumerate(times):
        for name, samples in by_plate.items():
            stamps = np.array([w.stamp_s for w in samples])
            j = int(np.argmin(np.abs(stamps - t)))
            dynamics.set_wrench(name, samples[j].force_n, samples[j].torque_nm)
        tau[k] = dynamics.torques(zf[k], zd[k], zdd[k])
        if knee_translation is not None:
            knee_tau[k] = tau[k] + _knee_term(model, dynamics, zf[k], knee_translation)
    std_s = time.perf_counter() - started
    lines = {
        "ekf": (ekf.times_s, ekf.names, ekf.position, ekf.effort),
        "ekf_smoothed": (smoothed.times_s, smoothed.names, smoothed.position, smoothed.effort),
        "ik_butterworth": (times, model.coordinate_names, zf, tau),
    }
    if knee_translation is not None:
        lines["ik_butterworth_knee"] = (times, model.coordinate_names, zf, knee_tau)
    return lines, times, {"ekf": ekf_s, "ekf_smoothed": smoothed_s, "ik_butterworth": std_s}


def _knee_term(model: Any, dynamics: Any, z: np.ndarray, knee_translation: dict[str, tuple[Any, Any]]) -> np.ndarray:
    """``F · ∂p/∂θ`` on each knee coordinate after an RNEA pass: OpenSim's knee_angle moves the
    tibia along ``p(θ)`` in the femur frame, so its generalised force is our moment about the axis
    plus the joint force F (thigh on shank, ``data.f`` of the knee joint) times that translation's
    rate. Frames: OpenSim's femur (x anterior, y proximal, z right) is our thigh's (x, z, −y); our
    knee flexion is −θ (module docstring), so ``∂p/∂(flexion) = −(x′(θ), 0, y′(θ))``."""
    pm, data = dynamics.pin_model, dynamics.data
    term = np.zeros(model.n)
    for side, (x_of, y_of) in knee_translation.items():
        index = model.coordinate_index(f"{side}_knee_flexion")
        joint = pm.getJointId(f"{side}_knee_flexion")
        rotation = data.oMi[pm.parents[joint]].rotation.T @ data.oMi[joint].rotation  # knee frame → thigh
        force_thigh = rotation @ data.f[joint].linear
        theta = -z[index]
        term[index] = force_thigh @ -np.array([float(x_of(theta, 1)), 0.0, float(y_of(theta, 1))])
    return term


def _score(
    directory: Path, times: np.ndarray, lines: dict[str, tuple]
) -> tuple[dict[str, Any], dict[str, dict[str, np.ndarray]]]:
    """Each line against OpenSim's IK / ID on the frames: (method → rows and residual, curves)."""
    ik = _table(directory / "subject01_walk_IK.mot")
    idt = _table(directory / "subject01_walk_ID.sto")
    mask = (times >= times[0] + EDGE_S) & (times <= times[-1] - EDGE_S)
    results: dict[str, Any] = {}
    curves: dict[str, dict[str, np.ndarray]] = {"opensim": {}}
    for method, (t_m, names, position, effort) in lines.items():
        rows = {}
        curves[method] = {}
        for opensim_name, (ours, sign) in COORDINATES.items():
            j = names.index(ours)
            angle = np.degrees(np.interp(times, t_m, position[:, j]))
            moment = np.interp(times, t_m, effort[:, j]) / MASS_KG
            ref_angle = sign * np.interp(times, ik["time"], ik[opensim_name])
            ref_moment = sign * np.interp(times, idt["time"], idt[f"{opensim_name}_moment"]) / MASS_KG
            curves[method][ours] = np.stack([angle, moment])
            curves["opensim"][ours] = np.stack([ref_angle, ref_moment])
            a, m = _stats(angle[mask], ref_angle[mask]), _stats(moment[mask], ref_moment[mask])
            rows[ours] = {
                "angle_rms_deg": a["rms"],
                "angle_r": a["r"],
                "angle_bias_deg": a["bias"],
                "moment_rms_nm_kg": m["rms"],
                "moment_r": m["r"],
                "moment_bias_nm_kg": m["bias"],
            }
        root_index = [names.index(n) for n in ("pelvis_tx", "pelvis_ty", "pelvis_tz")]
        residual = np.linalg.norm(np.array([np.interp(times, t_m, effort[:, j]) for j in root_index]).T, axis=1)
        bw = 100.0 * residual[mask] / (MASS_KG * GRAVITY)
        tilt = -np.degrees(np.interp(times, t_m, position[:, names.index("pelvis_ry")]))
        results[method] = {
            "joints": rows,
            "pelvis_tilt_deg": _stats(tilt[mask], np.interp(times, ik["time"], ik["pelvis_tilt"])[mask]),
            "root_residual_force_pct_bw": {"rms": float(np.sqrt(np.mean(bw**2))), "peak": float(bw.max())},
        }
    return results, curves


def opensim_knee_translation(osim_path: Path) -> dict[str, tuple[Any, Any]]:
    """Per side, the tibia's translation in the femur frame as functions of OpenSim's knee angle:
    the ``translation1`` (x, anterior) and ``translation2`` (y, proximal) splines of the CustomJoint
    ``knee_<side>`` (SimmSpline points as natural cubic splines, times their MultiplierFunction
    scale), (x(θ), y(θ)) in m."""
    import xml.etree.ElementTree as ET

    from scipy.interpolate import CubicSpline

    root = ET.parse(osim_path).getroot()
    out = {}
    for side in SIDES:
        joint = next((j for j in root.iter("CustomJoint") if j.get("name") == f"knee_{side}"), None)
        if joint is None:
            raise ValueError(f"{osim_path}: no CustomJoint knee_{side}")
        splines = {}
        for axis in joint.iter("TransformAxis"):
            spline = axis.find(".//SimmSpline")
            if axis.get("name") not in ("translation1", "translation2") or spline is None:
                continue
            scale = float(axis.findtext(".//MultiplierFunction/scale") or 1.0)
            x = [float(v) for v in (spline.findtext("x") or "").split()]
            y = [scale * float(v) for v in (spline.findtext("y") or "").split()]
            splines[axis.get("name")] = CubicSpline(x, y, bc_type="natural")
        if set(splines) != {"translation1", "translation2"}:
            raise ValueError(f"{osim_path}: knee_{side} has no translation1/translation2 splines")
        out[side] = (splines["translation1"], splines["translation2"])
    return out


def _print(results: dict[str, Any]) -> None:
    print(
        f"scaled model: {results['model']}; {results['estimates']} estimates for {results['frames']} frames; "
        f"RMS difference and correlation with OpenSim's IK / ID, t in [{EDGE_S}, end - {EDGE_S}] s"
    )
    _print_rows(results)
    t = results["targets"]
    print(
        f"targets: angles <= {t['angle_rms_deg']} deg RMS, r >= {t['angle_r']}; "
        f"moments <= {t['moment_rms_nm_kg']} N·m/kg RMS, r >= {t['moment_r']}"
    )


def _print_rows(results: dict[str, Any]) -> None:
    print(f"{'method':15s} {'coordinate':20s} {'angle °':>8s} {'r':>6s} {'bias °':>7s} ", end="")
    print(f"{'N·m/kg':>7s} {'r':>6s} {'bias':>6s}")
    for method in METHODS:
        for name, row in results[method]["joints"].items():
            print(
                f"{method:15s} {name:20s} {row['angle_rms_deg']:8.2f} {row['angle_r']:6.3f} "
                f"{row['angle_bias_deg']:7.2f} {row['moment_rms_nm_kg']:7.3f} {row['moment_r']:6.3f} "
                f"{row['moment_bias_nm_kg']:6.3f}"
            )
        res = results[method]["root_residual_force_pct_bw"]
        print(f"{method:15s} root residual force: {res['rms']:.1f} % BW RMS, {res['peak']:.1f} % BW peak")
        tilt = results[method]["pelvis_tilt_deg"]
        print(
            f"{method:15s} pelvis tilt (-pelvis_ry, + = posterior) vs OpenSim's pelvis_tilt: {tilt['rms']:.2f}° RMS, "
            f"r {tilt['r']:.3f}, bias {tilt['bias']:.2f}°"
        )


def _plot(path: Path, times: np.ndarray, curves: dict[str, dict[str, np.ndarray]], recording: Any) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plates = {p.name: p for p in recording.plates}
    style = {
        "opensim": ("k", "-", "OpenSim IK/ID"),
        "ekf": ("C0", "-", "EKF (markers + plates)"),
        "ekf_smoothed": ("C2", "-", "EKF smoothed (replay --smooth)"),
        "ik_butterworth": ("C1", "--", "IK + 6 Hz Butterworth"),
    }
    fig, axes = plt.subplots(4, 3, figsize=(13, 12), sharex=True)
    for r, side in enumerate(SIDES):
        plate = plates["right" if side == "r" else "left"]
        strikes = _heel_strikes(plate.times_s, plate.force_n[:, 2])
        cycles = list(itertools.pairwise(strikes))
        for c, joint in enumerate(JOINTS):
            name = f"{side}_{OURS[joint]}"
            for q in range(2):
                ax = axes[2 * r + q, c]
                for method, (color, ls, label) in style.items():
                    values = curves[method][name][q]
                    for n, (t0, t1) in enumerate(cycles):
                        sel = (times >= t0) & (times <= t1)
                        pct = 100.0 * (times[sel] - t0) / (t1 - t0)
                        ax.plot(pct, values[sel], color=color, ls=ls, lw=1.2, label=label if n == 0 else None)
                unit = "deg" if q == 0 else "N·m/kg"
                ax.set_title(f"{name} {'angle' if q == 0 else 'moment'} ({unit})", fontsize=9)
                ax.grid(alpha=0.3)
                if 2 * r + q == 3:
                    ax.set_xlabel("% gait cycle (heel strike to heel strike, from the plate)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("OpenSim Gait10dof18musc subject01: ours vs OpenSim (knee: + = flexion; OpenSim's negated)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


if __name__ == "__main__":
    import sys

    run_opensim_gait(sys.argv[1] if len(sys.argv) > 1 else "bench_results")
