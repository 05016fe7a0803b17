"""Static-pose calibration: the subject stands still for a second or more.

From the window's marker frames and IMU samples:

1. **Stillness.** Each marker track is smoothed by a moving average over ``smoothing_s``
   and its largest distance from its mean, beyond what its own noise explains, is taken (the
   noise σ from the track's second differences, robustly; ``NOISE_ALLOWANCE_SIGMAS`` × σ/√k allowed
   for a k-frame average, so noisy cameras do not read as a moving subject); the largest per segment
   (and per IMU cluster) must stay below ``max_marker_motion_m``. Each
   IMU's gyro spread (largest per-axis standard deviation of the raw readings) must stay below
   ``max_gyro_std_rad_s``. Otherwise CalibrationError with the numbers.
2. **Pose.** Marker means → IK of the model (:func:`~biomech_ekf.estimation.initialisation.solve_ik`)
   → every segment's world pose ``(A_i, r_i)``.
3. **IMU pose, with a cluster** (``ImuSpec.cluster_m``: ≥ 3 non-collinear markers fixed on the
   IMU case, positions in the IMU frame): the IMU's world pose ``(A_s, r_s)`` is the least-squares
   rigid fit (Kabsch/Horn, SVD) of the cluster geometry to the cluster's mean marker positions;
   its pose in the segment is ``(A_i, r_i)⁻¹ ∘ (A_s, r_s)``: ``A̅_s = A_iᵀ A_s``,
   ``r̅_s = A_iᵀ (r_s − r_i)``. Method ``static-cluster``. Its residuals give the fit's RMS and
   ``cluster_orientation_std_deg``, the orientation's std that the cluster markers' noise over the
   window's frames leaves (:func:`~biomech_ekf.geometry.rigid_fit_rotation_std`): 3 markers 3 cm from
   the centre at 1 mm over 2.6 s, ≈ 0.1°, the largest part of the full variant's error on fast motion
   (docs/benchmarks.md 6t).
4. **IMU orientation, without a cluster** (the position stays the model's, ``position_calibrated``
   False; a functional calibration can find it):

   * ``heading="message"``: the IMU's own orientation (``sensor_msgs/Imu.orientation``, the IMU
     frame in the IMU's reference frame) is taken as its orientation in the **mocap world**:
     ``A̅_s = A_iᵀ A_imu``. This assumes the reference frame's z is up (REP 145 ENU/NWU-like) *and*
     that its heading coincides with the mocap world's — true only if the IMU's heading reference
     was aligned with the mocap frame (magnetometer-free IMUs drift in heading; magnetic north is
     not the mocap x axis). Method ``static-imu-orientation``.
   * ``heading="segment"`` (default; also the fallback when a message has no orientation):
     gravity fixes two of the three angles: the mean accelerometer direction ``u`` (IMU frame)
     must map to up in the segment, ``A̅_s u = A_iᵀ e_z``. The third angle (heading about that
     vertical) is kept from the model's nominal ``A̅_s``: the calibrated rotation is the smallest
     rotation correcting the nominal one onto gravity. Method ``static-gravity+segment-heading``,
     flagged ``ill_conditioned`` for the heading.
5. **Gyro bias** = mean gyro reading (the subject is still, so the true rate is zero).
6. **Gravity check**: the angle between the mean accelerometer reading and the up direction the
   calibration predicts in the IMU frame, ``(A_i A̅_s)ᵀ e_z``. Above ``gravity_warn_deg`` a
   warning (misplaced cluster, wrong cluster geometry, IMU frame not REP 145); above
   ``gravity_max_deg`` CalibrationError.
7. **Markers without a position** (``position_m: null``) are placed at their mean position mapped
   into their segment frame: ``p = A_iᵀ (ȳ − r_i)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin

from biomech_ekf.calibration.calibration_file import Calibration, ImuCalibration, MarkerPlacement
from biomech_ekf.calibration.functional import FunctionalResult
from biomech_ekf.calibration.windows import ImuData, nonfinite_counts, split_imu_samples, stack_markers
from biomech_ekf.errors import CalibrationError
from biomech_ekf.estimation.initialisation import solve_ik
from biomech_ekf.geometry import (
    angle_deg,
    mean_quaternion,
    quaternion_xyzw,
    rigid_fit_rotation_std,
    rotation_between,
    rotation_from_xyzw,
)
from biomech_ekf.geometry import fit_rigid as fit_rigid  # re-exported (biomech_ekf.calibration)
from biomech_ekf.geometry import rotation_angle_deg as rotation_angle_deg  # re-exported
from biomech_ekf.measurements import ImuSample, MarkerFrame
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.observation.measurement_model import MeasurementModel

UP = np.array([0.0, 0.0, 1.0])
HEADINGS = ("segment", "message")


@dataclass(frozen=True)
class StaticConfig:
    """Limits of the static calibration (units in the names)."""

    min_duration_s: float = 0.5  # marker frames spanning less: refused
    recommended_duration_s: float = 1.0  # less than this (a short still phase, late optical data): a warning
    max_marker_motion_m: float = 0.005
    max_gyro_std_rad_s: float = 0.02
    smoothing_s: float = 0.1  # moving average applied to marker tracks before the motion test
    min_visible_fraction: float = 0.5  # a marker seen in fewer frames counts as not seen
    min_imu_samples: int = 10
    max_ik_rms_m: float = 0.015
    max_cluster_rms_m: float = 0.003
    min_cluster_spread_m: float = 0.005  # second singular value of the centred cluster geometry
    gravity_warn_deg: float = 5.0
    gravity_max_deg: float = 20.0
    accel_norm_tolerance_m_s2: float = 0.5
    heading: str = "segment"  # IMUs without cluster: "segment" or "message", see the module docstring

    def validate(self) -> None:
        if self.heading not in HEADINGS:
            raise CalibrationError(f"static calibration heading '{self.heading}' is unknown; use one of {HEADINGS}.")


@dataclass
class StaticResult:
    """What the static window gave; :meth:`calibration` makes the file record."""

    model_name: str
    window_start_s: float
    window_end_s: float
    z: np.ndarray
    ik_rms_m: float
    imus: list[ImuCalibration]
    markers: dict[str, MarkerPlacement]
    segment_rotations: dict[str, np.ndarray]  # A_i of every segment at the static pose
    mean_accel: dict[str, np.ndarray]  # IMU name -> mean accelerometer reading (IMU frame)
    marker_motion_m: dict[str, float] = field(default_factory=dict)  # group -> largest motion
    gyro_std_rad_s: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def gyro_bias(self) -> dict[str, np.ndarray]:
        return {e.name: e.gyro_bias_rad_s.copy() for e in self.imus}

    def without_cluster(self) -> tuple[str, ...]:
        """IMUs whose pose did not come from a cluster (candidates for functional calibration)."""
        return tuple(e.name for e in self.imus if e.method != "static-cluster")

    def apply_markers(self, model: BodyModel) -> BodyModel:
        """The model with the markers this window placed."""
        if not self.markers:
            return model
        return model.with_marker_positions({k: p.position_m for k, p in self.markers.items()})

    def calibration(self) -> Calibration:
        return Calibration(
            model_name=self.model_name,
            imus=[_copy(e) for e in self.imus],
            markers=dict(self.markers),
            window_start_s=self.window_start_s,
            window_end_s=self.window_end_s,
            ik_rms_m=self.ik_rms_m,
            warnings=list(self.warnings),
        )


def _copy(entry: ImuCalibration) -> ImuCalibration:
    return replace(
        entry,
        residuals=dict(entry.residuals),
        time_offset_fit=dict(entry.time_offset_fit),
        ill_conditioned=list(entry.ill_conditioned),
        warnings=list(entry.warnings),
    )


#: Noise allowed for in the stillness test: this many σ/√k on a k-frame average's distance from the
#: mean (the largest of a few hundred χ₃ draws stays below it).
NOISE_ALLOWANCE_SIGMAS = 4.5


def _noise_std_m(track: np.ndarray) -> float:
    """A (T, 3) track's white noise σ per axis (m), from its second differences, which a still or
    slowly moving marker leaves at noise only: ``Var(x_{t+1} − 2 x_t + x_{t−1}) = 6 σ²``; robust
    (median absolute value, × 1.4826). 0 with fewer than 10 second differences."""
    second = track[2:] - 2.0 * track[1:-1] + track[:-2]
    second = second[np.all(np.isfinite(second), axis=1)]
    if len(second) < 10:
        return 0.0
    return float(1.4826 * np.median(np.abs(second)) / np.sqrt(6.0))


def _smoothed(stamps: np.ndarray, track: np.ndarray, smoothing_s: float) -> tuple[np.ndarray, np.ndarray]:
    """NaN-aware moving average of a (T, 3) track over about ``smoothing_s``, and how many frames
    each average is of."""
    ones = np.all(np.isfinite(track), axis=1).astype(float)
    if len(stamps) < 2 or smoothing_s <= 0.0:
        return track, ones
    dt = float(np.median(np.diff(stamps)))
    width = max(1, int(np.rint(smoothing_s / dt))) if dt > 0 else 1
    if width <= 1:
        return track, ones
    visible = np.all(np.isfinite(track), axis=1)
    values = np.where(visible[:, None], track, 0.0)
    kernel = np.ones(width)
    sums = np.stack([np.convolve(values[:, k], kernel, mode="same") for k in range(3)], axis=1)
    counts = np.convolve(visible.astype(float), kernel, mode="same")
    out = np.full_like(track, np.nan)
    ok = visible & (counts > 0.5 * width)
    out[ok] = sums[ok] / counts[ok, None]
    return out, counts


def _names(labels: list[str], limit: int = 8) -> str:
    shown = ", ".join(f"'{x}'" for x in labels[:limit])
    return shown + (f" and {len(labels) - limit} more" if len(labels) > limit else "")


# ---------------------------------------------------------------------- the calibration
def calibrate_static(
    model: BodyModel,
    marker_frames: list[MarkerFrame],
    imu_samples: list[ImuSample],
    config: StaticConfig | None = None,
    imus: tuple[str, ...] | None = None,
    window_label: str | None = None,
) -> StaticResult:
    """Calibrate the IMUs (``imus``: names, default all) from a still window; see the module
    docstring. CalibrationError, with the numbers, for anything that makes the result unusable.
    ``window_label``: the window as the user gave it, quoted in the messages (default: the
    stamps of its marker frames)."""
    cfg = config or StaticConfig()
    cfg.validate()
    selected = list(model.imu_names if imus is None else imus)
    unknown_imus = [name for name in selected if name not in model.imu_names]
    if unknown_imus:
        raise CalibrationError(
            f"IMUs {unknown_imus} are not in model '{model.name}' (IMUs: {', '.join(model.imu_names)})."
        )
    frames = sorted(marker_frames, key=lambda f: f.stamp_s)
    if not frames:
        raise CalibrationError("static calibration: the window holds no marker frame; is the mocap streaming?")
    start_s, end_s = frames[0].stamp_s, frames[-1].stamp_s
    window = window_label or f"{start_s:.2f}..{end_s:.2f} s"
    span = end_s - start_s
    frames_text = f"its marker frames span {span:.2f} s ({len(frames)} frames, stamps {start_s:.3f}..{end_s:.3f} s)"
    if span < cfg.min_duration_s:
        raise CalibrationError(
            f"static calibration: the window {window} is too short: {frames_text}; stand still for at least "
            f"{cfg.recommended_duration_s:.1f} s (a shorter window of at least {cfg.min_duration_s:.1f} s of marker "
            "frames is used with a warning)."
        )
    warnings: list[str] = []
    if span < cfg.recommended_duration_s:
        warnings.append(
            f"the static window {window} is short: {frames_text}, less than the {cfg.recommended_duration_s:.1f} s "
            "recommended (a short still phase, or optical data starting late); biases and poses are less precise"
        )

    # --- labels: model markers, then the selected IMUs' cluster markers
    model_labels = list(model.marker_labels)
    cluster_of: dict[str, str] = {}
    for spec in model.imus:
        if spec.name not in selected:
            continue
        for label in spec.cluster_m:
            if label in model.marker_index:
                raise CalibrationError(
                    f"IMU '{spec.name}' cluster marker '{label}' is also a marker of the model's marker set; "
                    "rename one of them."
                )
            cluster_of[label] = spec.name
    labels = model_labels + list(cluster_of)
    column = {label: i for i, label in enumerate(labels)}
    stamps, tracks, extra = stack_markers(frames, labels)
    seen_any = np.any(np.all(np.isfinite(tracks), axis=2), axis=0)
    if not seen_any.any():
        raise CalibrationError(
            f"static calibration: none of the {len(extra)} labels in the window ({_names(sorted(extra))}) "
            f"is a marker of model '{model.name}' or an IMU cluster marker; wrong model or marker set?"
        )
    if extra:
        warnings.append(
            f"{len(extra)} labels are neither model markers nor cluster markers and were ignored: "
            f"{_names(sorted(extra))}"
        )

    # --- stillness: markers
    visible = np.all(np.isfinite(tracks), axis=2)  # (T, L)
    fraction = visible.mean(axis=0)
    usable = fraction >= cfg.min_visible_fraction
    means = np.full((len(labels), 3), np.nan)
    motion = np.zeros(len(labels))
    noise = np.zeros(len(labels))
    for col in np.flatnonzero(usable).tolist():
        means[col] = np.nanmean(tracks[:, col], axis=0)
        smooth, counts = _smoothed(stamps, tracks[:, col], cfg.smoothing_s)
        noise[col] = _noise_std_m(tracks[:, col])
        allowed = NOISE_ALLOWANCE_SIGMAS * noise[col] / np.sqrt(np.maximum(counts, 1.0))
        deviation = np.linalg.norm(smooth - means[col], axis=1) - allowed
        motion[col] = max(0.0, float(np.nanmax(deviation))) if np.isfinite(deviation).any() else 0.0
    groups: dict[str, list[int]] = {}
    for label, col in column.items():
        group = f"IMU '{cluster_of[label]}' cluster" if label in cluster_of else model.markers[col].segment
        groups.setdefault(group, []).append(col)
    group_motion = {g: float(motion[cols].max()) for g, cols in groups.items() if usable[cols].any()}
    group_noise = {g: float(noise[cols].max()) for g, cols in groups.items()}
    still_problems = [
        f"{g if g.startswith('IMU') else repr(g)} markers moved {m * 1000:.1f} mm during the window "
        f"(limit {cfg.max_marker_motion_m * 1000:.1f} mm, beyond their {group_noise[g] * 1000:.1f} mm noise)"
        for g, m in sorted(group_motion.items(), key=lambda kv: -kv[1])
        if m > cfg.max_marker_motion_m
    ]

    # --- stillness: gyros, and IMUs that sent nothing
    data, unknown_frames = split_imu_samples(model, imu_samples)
    if unknown_frames:
        warnings.append(
            "IMU samples of frame_ids not in the model were ignored: "
            + ", ".join(f"'{k}' ({v})" for k, v in sorted(unknown_frames.items()))
        )
    silent = []
    nonfinite = nonfinite_counts(model, imu_samples)
    for name in selected:
        index = model.imu_names.index(name)
        count = data[index].count if index in data else 0
        if count < cfg.min_imu_samples:
            spec = model.imus[index]
            sent = "nothing" if count == 0 else f"only {count} samples"
            if nonfinite.get(index):
                finite = "no" if count == 0 else f"only {count}"
                sent = f"{finite} finite samples ({nonfinite[index]} with NaN/inf gyro or accelerometer)"
            silent.append(
                f"IMU '{name}' (frame_id '{spec.frame_id}'{f', topic {spec.topic}' if spec.topic else ''}) sent {sent}"
            )
    if silent:
        raise CalibrationError(
            f"static calibration, window {window}: {'; '.join(silent)}; check that it streams valid readings and "
            "that its frame_id / topic match the model's IMU set."
        )
    gyro_std = {}
    for name in selected:
        imu = data[model.imu_names.index(name)]
        gyro_std[name] = float(np.max(np.std(imu.gyro, axis=0)))
        if gyro_std[name] > cfg.max_gyro_std_rad_s:
            still_problems.append(
                f"IMU '{name}' gyro spread {gyro_std[name]:.3f} rad/s (limit {cfg.max_gyro_std_rad_s:.3f} rad/s)"
            )
    if still_problems:
        raise CalibrationError(
            f"static calibration: the subject was not still in the window {window}: "
            + "; ".join(still_problems)
            + ". Stand still and calibrate again, or choose a still part of the recording."
        )

    # --- pose by IK on the placed model markers
    mm = MeasurementModel(model)
    placed = np.array(
        [i for i in range(len(model_labels)) if usable[i] and model.markers[i].position_m is not None], dtype=int
    )
    if placed.size < 3:
        raise CalibrationError(
            f"static calibration: only {placed.size} placed model markers were visible in the window {window}; "
            "the pose needs the marker set (at least 3, and enough per segment)."
        )
    ik = solve_ik(model, mm, placed, means[placed])
    if ik.unobservable:
        missing = [lb for i, lb in enumerate(model_labels) if not usable[i] and model.markers[i].position_m is not None]
        raise CalibrationError(
            f"static calibration: coordinates {', '.join(ik.unobservable[:8])} cannot be determined from the "
            f"visible markers" + (f" (not seen: {_names(missing)})" if missing else "") + "."
        )
    if ik.rms_residual_m > cfg.max_ik_rms_m:
        raise CalibrationError(
            f"static calibration: the static pose fits the markers with an RMS residual of "
            f"{ik.rms_residual_m * 1000:.1f} mm (limit {cfg.max_ik_rms_m * 1000:.1f} mm): wrong labels, a marker "
            "set of another subject, or markers placed far from the model."
        )
    pm = model.pin_model
    pdata = model.create_data()
    pin.framesForwardKinematics(pm, pdata, model.q_from_z(ik.z))
    segment_pose = {name: pdata.oMf[fid] for name, fid in model.segments.items()}

    # --- markers without a position
    markers: dict[str, MarkerPlacement] = {}
    unplaced_unseen: list[str] = []
    for i, marker in enumerate(model.markers):
        if marker.position_m is not None:
            continue
        if not usable[i]:
            unplaced_unseen.append(marker.label)
            continue
        pose = segment_pose[marker.segment]
        markers[marker.label] = MarkerPlacement(marker.label, marker.segment, pose.actInv(means[i]))
    if unplaced_unseen:
        warnings.append(f"markers {_names(unplaced_unseen)} have no position and were not seen: they stay unplaced")

    # --- IMUs
    results = []
    mean_accel = {}
    for name in selected:
        index = model.imu_names.index(name)
        spec = model.imus[index]
        imu = data[index]
        pose = segment_pose[spec.segment]
        entry = _imu_static(model, spec, imu, pose, means, noise, visible.sum(axis=0), column, fraction, cfg, window)
        mean_accel[name] = imu.accel.mean(axis=0)
        results.append(entry)
    return StaticResult(
        model_name=model.name,
        window_start_s=start_s,
        window_end_s=end_s,
        z=ik.z,
        ik_rms_m=ik.rms_residual_m,
        imus=results,
        markers=markers,
        segment_rotations={name: p.rotation.copy() for name, p in segment_pose.items()},
        mean_accel=mean_accel,
        marker_motion_m=group_motion,
        gyro_std_rad_s=gyro_std,
        warnings=warnings,
    )


def _imu_static(
    model: BodyModel,
    spec,
    imu: ImuData,
    pose: pin.SE3,
    means: np.ndarray,
    noise_m: np.ndarray,
    frames: np.ndarray,
    column: dict[str, int],
    fraction: np.ndarray,
    cfg: StaticConfig,
    window: str,
) -> ImuCalibration:
    """One IMU's static calibration (see the module docstring, steps 3–6). ``noise_m``, ``frames``: each
    label's noise std and the frames it was seen in."""
    name = spec.name
    bias = imu.gyro.mean(axis=0)
    accel = imu.accel.mean(axis=0)
    warnings: list[str] = []
    ill: list[str] = []
    residuals: dict[str, float] = {"gyro_std_rad_s": float(np.max(np.std(imu.gyro, axis=0)))}
    norm = float(np.linalg.norm(accel))
    if abs(norm - 9.81) > cfg.accel_norm_tolerance_m_s2:
        warnings.append(
            f"mean accelerometer magnitude {norm:.2f} m/s² differs from 9.81 by more than "
            f"{cfg.accel_norm_tolerance_m_s2} m/s² (units, scale factor, or moving?)"
        )
    if norm < 1.0:
        raise CalibrationError(
            f"IMU '{name}': mean accelerometer reading {norm:.2f} m/s² in the window {window}; a still IMU reads "
            "about 9.81 m/s² (REP 145: gravity included). Is the accelerometer sent?"
        )
    R_seg = pose.rotation
    position_calibrated = True
    if spec.cluster_m:
        labels = list(spec.cluster_m)
        if len(labels) < 3:
            raise CalibrationError(
                f"IMU '{name}' has {len(labels)} cluster markers ({_names(labels)}); a pose needs at least 3 "
                "non-collinear ones."
            )
        missing = [lb for lb in labels if not np.all(np.isfinite(means[column[lb]]))]
        if missing:
            seen = ", ".join(f"'{lb}' in {fraction[column[lb]] * 100:.0f} % of the frames" for lb in missing)
            raise CalibrationError(
                f"IMU '{name}': cluster marker{'s' if len(missing) > 1 else ''} {seen} during the window {window} "
                f"(need {cfg.min_visible_fraction * 100:.0f} %); check the labels of the cluster "
                f"({_names(labels)}) in the mocap software."
            )
        local = np.array([spec.cluster_m[lb] for lb in labels], dtype=float)
        spread = np.linalg.svd(local - local.mean(axis=0), compute_uv=False)
        if spread[1] < cfg.min_cluster_spread_m:
            raise CalibrationError(
                f"IMU '{name}': the cluster geometry is (nearly) collinear (spread {spread[1] * 1000:.1f} mm); "
                "the IMU orientation about that line cannot be found. Give 3 markers forming a triangle."
            )
        measured = np.array([means[column[lb]] for lb in labels])
        R_world, t_world, fit_rms = fit_rigid(local, measured)
        rms = float(fit_rms)
        residuals["cluster_rms_m"] = rms
        # what the markers' noise leaves in the fitted orientation: the full variant's angle error grows
        # with it (docs/benchmarks.md 6t); a wider cluster or a longer stand makes it smaller
        mean_std_m = float(np.sqrt(np.mean([noise_m[column[lb]] ** 2 / frames[column[lb]] for lb in labels])))
        residuals["cluster_orientation_std_deg"] = math.degrees(rigid_fit_rotation_std(local, mean_std_m))
        if rms > cfg.max_cluster_rms_m:
            raise CalibrationError(
                f"IMU '{name}': the cluster markers fit the cluster geometry with {rms * 1000:.1f} mm RMS "
                f"(limit {cfg.max_cluster_rms_m * 1000:.1f} mm): swapped labels, a cluster geometry not in the "
                "IMU frame, or a marker that came loose."
            )
        rotation = R_seg.T @ R_world
        position = pose.actInv(t_world)
        method = "static-cluster"
    else:
        position = np.asarray(spec.position_m, dtype=float).copy()
        position_calibrated = False
        quaternion = mean_quaternion(imu.orientation_xyzw) if cfg.heading == "message" else None
        if quaternion is not None:
            R_imu = rotation_from_xyzw(quaternion)
            rotation = R_seg.T @ R_imu
            method = "static-imu-orientation"
            tilt = angle_deg(accel, R_imu.T @ UP)
            residuals["orientation_tilt_vs_accel_deg"] = tilt
            warnings.append(
                "orientation taken from the IMU's own estimate, assuming its reference frame is the mocap world "
                "(z up, same heading)"
            )
        else:
            if cfg.heading == "message":
                warnings.append("the IMU sent no orientation: orientation from gravity + the segment's heading")
            nominal = spec.rotation
            up_segment = R_seg.T @ UP
            rotation = rotation_between(nominal @ accel, up_segment) @ nominal
            method = "static-gravity+segment-heading"
            ill.append(
                "heading about the vertical is not observable from gravity: kept from the model's nominal orientation"
            )
        ill.append("position: not observable without a cluster, the model's nominal position is kept")
    predicted_up = (R_seg @ rotation).T @ UP
    gravity = angle_deg(accel, predicted_up)
    if gravity > cfg.gravity_max_deg:
        raise CalibrationError(
            f"IMU '{name}': the mean accelerometer points {gravity:.1f}° away from the up direction the "
            f"calibration predicts (limit {cfg.gravity_max_deg:.0f}°); wrong IMU frame (not REP 145), "
            "swapped cluster labels or a cluster geometry in another frame."
        )
    if gravity > cfg.gravity_warn_deg:
        warnings.append(
            f"mean accelerometer is {gravity:.1f}° from the predicted up direction (warning above "
            f"{cfg.gravity_warn_deg:.0f}°): check the cluster geometry and the IMU frame"
        )
    return ImuCalibration(
        name=name,
        segment=spec.segment,
        position_m=np.asarray(position, dtype=float),
        orientation_xyzw=quaternion_xyzw(rotation),
        gyro_bias_rad_s=bias,
        method=method,
        residuals=residuals,
        gravity_angle_deg=gravity,
        ill_conditioned=ill,
        warnings=warnings,
        position_calibrated=position_calibrated,
    )


# ---------------------------------------------------------------------- static + functional
def combine(model: BodyModel, static: StaticResult, functional: FunctionalResult | None = None) -> Calibration:
    """The calibration record: static results, with the IMUs of a functional result replaced by
    the functional orientation and lever arm (gyro bias stays the static one); their gravity
    angle is re-evaluated on the static window with the functional orientation."""
    calib = static.calibration()
    if functional is None:
        return calib
    by_name = {e.name: i for i, e in enumerate(calib.imus)}
    for entry in functional.imus:
        updated = _copy(entry)
        if entry.name in by_name:
            old = calib.imus[by_name[entry.name]]
            updated.gyro_bias_rad_s = old.gyro_bias_rad_s.copy()
            R_seg = static.segment_rotations[entry.segment]
            accel = static.mean_accel[entry.name]
            updated.gravity_angle_deg = angle_deg(accel, (R_seg @ entry.rotation).T @ UP)
            calib.imus[by_name[entry.name]] = updated
        else:
            calib.imus.append(updated)
    calib.functional_window_s = (functional.window_start_s, functional.window_end_s)
    calib.warnings.extend(functional.warnings)
    return calib
