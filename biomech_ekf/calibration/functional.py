"""Functional calibration: IMU orientation and lever arm from a short movement seen by the markers.

1. **Segment kinematics from the markers.** The markers-only filter (``Pipeline`` with
   ``Variant.MARKERS``) runs over the window forwards, and again backwards in time (stamps
   negated; ż changes sign). Their estimates are blended with weights that ramp in over
   ``edge_s`` from each pass's start (so neither start-up transient counts) and are 1 : 1 in the
   middle, which cancels the lag of either causal pass to first order. z, ż, z̈ are interpolated
   to each IMU sample time, and Pinocchio gives, in the segment frame: the angular velocity
   ``ω = W̅_i ż``, the angular acceleration ``α``, and ``f = A_iᵀ (r̈_i + g)`` (classical
   acceleration of the segment origin minus gravity, g = +9.81 up as the accelerometer sees it).
2. **Orientation (Wahba's problem).** ``ω ≈ A̅_s (ω_s − b)``: with the gyro bias b known (from a
   static window) ``B = Σ ω (ω_s − b)ᵀ``; otherwise both sides are centred and
   ``b = mean(ω_s) − A̅_sᵀ mean(ω)`` (the bias is estimated too). ``B = U S Vᵀ``,
   ``A̅_s = U diag(1, 1, det U det V) Vᵀ``. Two non-parallel rotation axes determine A̅_s (the
   third by the right-hand rule), so the conditioning is ``s₂ / s₁``: below ``min_condition`` the
   movement rotated about one axis only and CalibrationError names it. ``s₃ / s₁`` is reported.
3. **Lever arm (linear least squares).** ``A̅_s a_s = f + ([α]× + [ω]×²) r̅_s`` (the IMU's
   classical acceleration minus gravity, segment frame), linear in r̅_s; ω here is the
   bias-corrected gyro rotated into the segment (less noisy than the markers'). The stacked
   3T × 3 system is solved by SVD: directions whose singular value is below
   ``min_condition`` × the largest are not excited (e.g. the component along the only rotation
   axis) — they keep the model's nominal value and are flagged ``ill_conditioned`` with the
   direction in the segment frame.

Residuals: RMS gyro residual (rad/s) and RMS accelerometer residual (m/s²); conditioning:
``wahba_s2_s1``, ``wahba_s3_s1``, ``lever_smin_smax``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin

from biomech_ekf.calibration.calibration_file import ImuCalibration
from biomech_ekf.calibration.rate_correlation import smooth_rate
from biomech_ekf.calibration.windows import split_imu_samples
from biomech_ekf.errors import CalibrationError
from biomech_ekf.estimation.ekf import FilterConfig
from biomech_ekf.estimation.initialisation import solve_ik
from biomech_ekf.geometry import quaternion_xyzw, skew
from biomech_ekf.measurements import ImuSample, MarkerFrame
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.observation.measurement_model import MeasurementModel

_LOCAL = pin.ReferenceFrame.LOCAL


@dataclass(frozen=True)
class FunctionalConfig:
    """Limits and settings of the functional calibration."""

    min_duration_s: float = 2.0
    edge_s: float = 0.3  # filter start-up ramp at each end of the window
    min_condition: float = 0.05  # s2/s1 of Wahba, s_i/s_max of the lever arm
    min_rate_rad_s: float = 0.3  # RMS angular rate below which the movement is too small
    max_gyro_rms_rad_s: float = 0.3  # gyro residual above which the result is refused
    kinematics: str = "ik"  # "ik": per-frame IK + Savitzky-Golay; "filter": markers-only EKF passes
    smoothing_s: float = 0.15  # Savitzky-Golay window (kinematics="ik")
    gyro_smoothing_s: float = 0.1  # Savitzky-Golay window of the gyro for ω and α (lever arm)
    max_ik_rms_m: float = 0.015
    filter: FilterConfig | None = None  # markers-only filter settings (kinematics="filter")
    min_imu_samples: int = 50
    max_lever_std_m: float = 0.005  # lever-arm standard error above which a direction is flagged


@dataclass
class FunctionalResult:
    """Per-IMU functional calibrations; biases are the given ones or the estimated ones."""

    model_name: str
    window_start_s: float
    window_end_s: float
    imus: list[ImuCalibration]
    warnings: list[str] = field(default_factory=list)


@dataclass
class SegmentKinematics:
    """Segment-frame ω, α (rad/s, rad/s²) and f = A_iᵀ(r̈_i + g) (m/s²) at (T,) stamps."""

    stamps: np.ndarray
    omega: np.ndarray
    alpha: np.ndarray
    specific_force: np.ndarray


def _run_filter(model: BodyModel, frames: list[MarkerFrame], cfg: FunctionalConfig, backwards: bool) -> tuple:
    """Markers-only filter estimates (stamps, z, ż, z̈) over the frames, in forward time."""
    # here, not at the top: the pipeline imports the calibration package (its IMU clock search)
    from biomech_ekf.pipeline.pipeline import Pipeline, PipelineConfig, Variant

    config = PipelineConfig(variant=Variant.MARKERS, with_estimated_markers=False)
    if cfg.filter is not None:
        config.filter = cfg.filter
    pipeline = Pipeline(model, config)
    ordered = list(reversed(frames)) if backwards else frames
    estimates = []
    for frame in ordered:
        item = replace(frame, stamp_s=-frame.stamp_s) if backwards else frame
        estimates.extend(pipeline.push(item, item.stamp_s))
    estimates.extend(pipeline.flush())
    if not estimates:
        raise CalibrationError(
            f"functional calibration: the markers-only filter never initialised ({pipeline.status_message})."
        )
    sign = -1.0 if backwards else 1.0
    stamps = np.array([sign * e.stamp_s for e in estimates])
    z = np.array([e.position for e in estimates])
    zd = np.array([sign * e.velocity for e in estimates])
    zdd = np.array([e.acceleration for e in estimates])
    if backwards:
        stamps, z, zd, zdd = stamps[::-1], z[::-1], zd[::-1], zdd[::-1]
    return stamps, z, zd, zdd


def ik_trajectory(
    model: BodyModel, frames: list[MarkerFrame], cfg: FunctionalConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame IK (warm-started, so the Euler branch never jumps), resampled on a uniform grid
    and smoothed by a Savitzky–Golay filter (cubic, ``smoothing_s`` wide) that also gives ż, z̈."""
    from scipy.signal import savgol_filter

    mm = MeasurementModel(model)
    placed = mm.placed_marker_indices
    index = model.marker_index
    stamps, poses = [], []
    z_prev = None
    for frame in frames:
        values = np.asarray(frame.positions_m, dtype=float).reshape(-1, 3)
        rows = [(index[lb], r) for r, lb in enumerate(frame.labels) if lb in index and mm.placed_row[index[lb]] >= 0]
        rows = [(i, r) for i, r in rows if np.all(np.isfinite(values[r]))]
        if len(rows) < 3:
            continue
        indices = np.array([i for i, _ in rows], dtype=int)
        result = solve_ik(model, mm, indices, values[[r for _, r in rows]], z_start=z_prev, iterations=30)
        if result.unobservable or result.rms_residual_m > cfg.max_ik_rms_m:
            continue
        z_prev = result.z
        stamps.append(frame.stamp_s)
        poses.append(result.z)
    del placed
    if len(stamps) < 10:
        raise CalibrationError("functional calibration: IK failed on almost every frame; are the markers visible?")
    stamps_a, z = np.array(stamps), np.array(poses)
    dt = float(np.median(np.diff(stamps_a)))
    grid = stamps_a[0] + dt * np.arange(int(np.rint((stamps_a[-1] - stamps_a[0]) / dt)) + 1)
    zg = np.stack([np.interp(grid, stamps_a, z[:, k]) for k in range(z.shape[1])], axis=1)
    width = max(5, int(np.rint(cfg.smoothing_s / dt)) | 1)
    if width >= len(grid):
        raise CalibrationError("functional calibration: the window is shorter than the smoothing width.")
    smooth = savgol_filter(zg, width, 3, axis=0)
    zd = savgol_filter(zg, width, 3, deriv=1, delta=dt, axis=0)
    zdd = savgol_filter(zg, width, 3, deriv=2, delta=dt, axis=0)
    return grid, smooth, zd, zdd


def filter_passes(model: BodyModel, frames: list[MarkerFrame], cfg: FunctionalConfig) -> list[tuple]:
    """The forward and the backward markers-only estimates (stamps, z, ż, z̈), each in forward time.

    The two passes may sit on different branches of the Euler angles (same orientation, other
    numbers), so they are combined as segment kinematics (:func:`blended_kinematics`), never as z.
    """
    return [_run_filter(model, frames, cfg, backwards=False), _run_filter(model, frames, cfg, backwards=True)]


def blended_kinematics(
    model: BodyModel, segment: str, passes: list[tuple], at: np.ndarray, edge_s: float
) -> SegmentKinematics:
    """Segment kinematics at ``at`` of the forward and backward passes, blended with weights that
    ramp in over ``edge_s`` from each pass's start (see step 1 of the module docstring)."""
    (fs, fz, fzd, fzdd), (bs, bz, bzd, bzdd) = passes
    lo, hi = max(fs[0], bs[0]), min(fs[-1], bs[-1])
    edge = max(edge_s, 1e-6)
    w_f = np.clip((at - lo) / edge, 0.0, 1.0)[:, None] + 1e-6
    w_b = np.clip((hi - at) / edge, 0.0, 1.0)[:, None] + 1e-6
    kf = segment_kinematics(model, segment, fs, fz, fzd, fzdd, at)
    kb = segment_kinematics(model, segment, bs, bz, bzd, bzdd, at)

    def blend(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return (w_f * a + w_b * b) / (w_f + w_b)

    return SegmentKinematics(
        np.asarray(at, dtype=float),
        blend(kf.omega, kb.omega),
        blend(kf.alpha, kb.alpha),
        blend(kf.specific_force, kb.specific_force),
    )


def segment_kinematics(
    model: BodyModel,
    segment: str,
    stamps: np.ndarray,
    z: np.ndarray,
    zd: np.ndarray,
    zdd: np.ndarray,
    at: np.ndarray,
) -> SegmentKinematics:
    """ω, α, f of ``segment`` (segment frame) at times ``at`` from a trajectory (linear interpolation)."""
    pm = model.pin_model
    data = model.create_data()
    fid = model.segments[segment]
    gravity = np.asarray(pm.gravity.linear, dtype=float)
    omega, alpha, force = (np.empty((len(at), 3)) for _ in range(3))

    def interp(values: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(at, stamps, values[:, k]) for k in range(values.shape[1])], axis=1)

    zi, zdi, zddi = interp(z), interp(zd), interp(zdd)
    for k in range(len(at)):
        pin.forwardKinematics(pm, data, model.q_from_z(zi[k]), zdi[k], zddi[k])
        pin.updateFramePlacement(pm, data, fid)
        velocity = pin.getFrameVelocity(pm, data, fid, _LOCAL)
        omega[k] = velocity.angular
        alpha[k] = pin.getFrameAcceleration(pm, data, fid, _LOCAL).angular
        classical = pin.getFrameClassicalAcceleration(pm, data, fid, _LOCAL).linear
        force[k] = classical - data.oMf[fid].rotation.T @ gravity
    return SegmentKinematics(np.asarray(at, dtype=float), omega, alpha, force)


def solve_wahba(
    reference: np.ndarray, measured: np.ndarray, bias: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R (measured frame → reference frame) minimising Σ |ref − R (meas − b)|², the bias b
    (given, or estimated when None) and the singular values of the cross-covariance."""
    if bias is None:
        ref_c = reference - reference.mean(axis=0)
        meas_c = measured - measured.mean(axis=0)
    else:
        ref_c, meas_c = reference, measured - bias
    B = ref_c.T @ meas_c
    U, S, Vt = np.linalg.svd(B)
    d = np.sign(np.linalg.det(U) * np.linalg.det(Vt)) or 1.0
    R = U @ np.diag([1.0, 1.0, d]) @ Vt
    if bias is None:
        bias = measured.mean(axis=0) - R.T @ reference.mean(axis=0)
    return R, np.asarray(bias, dtype=float), S


def _axis(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:+.2f}" for x in v / np.linalg.norm(v)) + ")"


def calibrate_functional(
    model: BodyModel,
    marker_frames: list[MarkerFrame],
    imu_samples: list[ImuSample],
    config: FunctionalConfig | None = None,
    gyro_bias_rad_s: dict[str, np.ndarray] | None = None,
    imus: tuple[str, ...] | None = None,
) -> FunctionalResult:
    """Orientation and lever arm of ``imus`` (default all) from a movement; see the module
    docstring. ``gyro_bias_rad_s`` (from a static window) is used where given, else estimated."""
    cfg = config or FunctionalConfig()
    selected = list(model.imu_names if imus is None else imus)
    unknown = [n for n in selected if n not in model.imu_names]
    if unknown:
        raise CalibrationError(f"IMUs {unknown} are not in model '{model.name}'.")
    frames = sorted(marker_frames, key=lambda f: f.stamp_s)
    if not selected:
        return FunctionalResult(model.name, math.nan, math.nan, [])
    if len(frames) < 2 or frames[-1].stamp_s - frames[0].stamp_s < cfg.min_duration_s:
        span = frames[-1].stamp_s - frames[0].stamp_s if len(frames) >= 2 else 0.0
        raise CalibrationError(
            f"functional calibration: the window is too short ({span:.2f} s of marker frames); move for at "
            f"least {cfg.min_duration_s:.1f} s."
        )
    start_s, end_s = frames[0].stamp_s, frames[-1].stamp_s
    data, _ = split_imu_samples(model, imu_samples)
    silent = [n for n in selected if model.imu_names.index(n) not in data]
    if silent:
        raise CalibrationError(
            f"functional calibration, window {start_s:.2f}..{end_s:.2f} s: "
            f"IMUs {', '.join(map(repr, silent))} sent nothing."
        )
    if cfg.kinematics == "filter":
        passes = filter_passes(model, frames, cfg)
        lo, hi = max(passes[0][0][0], passes[1][0][0]), min(passes[0][0][-1], passes[1][0][-1])
    elif cfg.kinematics == "ik":
        trajectory = ik_trajectory(model, frames, cfg)
        lo, hi = trajectory[0][0] + 0.5 * cfg.smoothing_s, trajectory[0][-1] - 0.5 * cfg.smoothing_s
    else:
        raise CalibrationError(
            f"functional calibration: kinematics '{cfg.kinematics}' is unknown; use 'ik' or 'filter'."
        )
    biases = gyro_bias_rad_s or {}
    results = []
    for name in selected:
        index = model.imu_names.index(name)
        spec = model.imus[index]
        imu = data[index]
        keep = (imu.stamps >= lo) & (imu.stamps <= hi)
        if keep.sum() < cfg.min_imu_samples:
            raise CalibrationError(
                f"functional calibration: IMU '{name}' has {int(keep.sum())} samples inside the filtered span "
                f"{lo:.2f}..{hi:.2f} s (need {cfg.min_imu_samples})."
            )
        if cfg.kinematics == "filter":
            kin = blended_kinematics(model, spec.segment, passes, imu.stamps[keep], cfg.edge_s)
        else:
            kin = segment_kinematics(model, spec.segment, *trajectory, imu.stamps[keep])
        gyro, accel = imu.gyro[keep], imu.accel[keep]
        rate = float(np.sqrt(np.mean(np.sum(kin.omega**2, axis=1))))
        if rate < cfg.min_rate_rad_s:
            raise CalibrationError(
                f"functional calibration: segment '{spec.segment}' (IMU '{name}') rotated at {rate:.2f} rad/s RMS "
                f"(need {cfg.min_rate_rad_s:.2f}); move the segment about at least two axes."
            )
        bias = biases.get(name)
        R, bias_used, S = solve_wahba(kin.omega, gyro, None if bias is None else np.asarray(bias, dtype=float))
        if S[1] < cfg.min_condition * S[0]:
            U, _, _ = np.linalg.svd(kin.omega.T @ kin.omega)
            raise CalibrationError(
                f"functional calibration: segment '{spec.segment}' (IMU '{name}') rotated about one axis only, "
                f"{_axis(U[:, 0])} in the segment frame (Wahba singular values s2/s1 = {S[1] / S[0]:.3f} < "
                f"{cfg.min_condition}); the IMU orientation about it is undetermined: add rotations about another axis."
            )
        corrected = gyro - bias_used
        gyro_residual = kin.omega - corrected @ R.T
        gyro_rms = float(np.sqrt(np.mean(np.sum(gyro_residual**2, axis=1))))
        if gyro_rms > cfg.max_gyro_rms_rad_s:
            raise CalibrationError(
                f"functional calibration: IMU '{name}' gyro residual {gyro_rms:.3f} rad/s RMS after the fit "
                f"(limit {cfg.max_gyro_rms_rad_s}); the IMU is not on segment '{spec.segment}', is loose, or its "
                "clock is offset from the mocap's."
            )
        # lever arm: ω and α from the (bias-corrected, rotated) gyro, far less noisy than the markers'
        omega_imu, alpha_imu = smooth_rate(imu.stamps, imu.gyro - bias_used, cfg.gyro_smoothing_s)
        omega_imu, alpha_imu = omega_imu[keep] @ R.T, alpha_imu[keep] @ R.T
        M = skew(alpha_imu) + skew(omega_imu) @ skew(omega_imu)  # (T, 3, 3)
        y = accel @ R.T - kin.specific_force
        A = M.reshape(-1, 3)
        U, s, Vt = np.linalg.svd(A, full_matrices=False)
        good = s >= cfg.min_condition * s[0]
        nominal = np.asarray(spec.position_m, dtype=float)
        coeff = (U.T @ (y.reshape(-1) - A @ nominal)) / s
        position = nominal + Vt[good].T @ coeff[good]
        ill = []
        for k in np.flatnonzero(~good):
            ill.append(
                f"lever arm along {_axis(Vt[k])} (segment frame) is not excited by the movement "
                f"(singular value ratio {s[k] / s[0]:.3f} < {cfg.min_condition}): kept the nominal component"
            )
        accel_residual = (y.reshape(-1) - A @ position).reshape(-1, 3)
        accel_rms = float(np.sqrt(np.mean(np.sum(accel_residual**2, axis=1))))
        # Standard error along each singular direction, σ / s_k with σ the per-component RMS
        # residual and an allowance for the residuals' correlation over about gyro_smoothing_s.
        correlated = max(1.0, cfg.gyro_smoothing_s / max(float(np.median(np.diff(imu.stamps))), 1e-6))
        std = accel_rms / math.sqrt(3.0) * math.sqrt(correlated) / s
        for k in np.flatnonzero(good & (std > cfg.max_lever_std_m)):
            ill.append(
                f"lever arm along {_axis(Vt[k])} (segment frame) is weakly excited: standard error "
                f"{std[k] * 1000:.0f} mm (flag above {cfg.max_lever_std_m * 1000:.0f} mm); use a faster movement"
            )
        residuals = {
            "gyro_rms_rad_s": gyro_rms,
            "accel_rms_m_s2": accel_rms,
            "wahba_s2_s1": float(S[1] / S[0]),
            "wahba_s3_s1": float(S[2] / S[0]),
            "lever_smin_smax": float(s[-1] / s[0]),
            "lever_std_max_m": float(std[good].max()) if good.any() else float("nan"),
            "rate_rms_rad_s": rate,
        }
        results.append(
            ImuCalibration(
                name=name,
                segment=spec.segment,
                position_m=position,
                orientation_xyzw=quaternion_xyzw(R),
                gyro_bias_rad_s=bias_used,
                method="functional" if bias is not None else "functional+bias",
                residuals=residuals,
                ill_conditioned=ill,
                position_calibrated=bool(good.any()),
            )
        )
    return FunctionalResult(model.name, start_s, end_s, results)
