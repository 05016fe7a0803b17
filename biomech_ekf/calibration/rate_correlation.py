"""The temporal calibration's core: a segment's angular velocity against its IMU's gyro.

What :mod:`biomech_ekf.calibration.time_offset` (``calibrate --time-offsets``, from IK) and
:mod:`biomech_ekf.pipeline.imu_clock` (online, from each segment's own markers) share: the
search for the shift ``δ`` that best correlates the two rates after the best rotation between
them, and the rate of a segment from a rigid fit of its markers. The definition of ``δ`` and
the estimate's steps are in :mod:`~biomech_ekf.calibration.time_offset`'s docstring.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# at import, not at the first use: importing scipy.signal takes ~0.5 s, which the live node's first
# IMU clock estimate would stall on (pipeline/imu_clock.py)
from scipy.signal import savgol_filter

from biomech_ekf.calibration.windows import ImuData
from biomech_ekf.errors import CalibrationError
from biomech_ekf.geometry import fit_rigid, rotation_log
from biomech_ekf.model.body_model import BodyModel


@dataclass(frozen=True)
class TimeOffsetConfig:
    """Search range and acceptance limits of :func:`.time_offset.estimate_time_offsets` and
    :func:`rigid_segment_offset`."""

    max_offset_s: float = 0.1  # searched over ±this
    resolution_s: float = 0.0005  # grid step before the parabolic refinement
    smoothing_s: float = 0.15  # Savitzky–Golay width of both angular speeds
    min_rate_rad_s: float = 0.2  # the segment's angular speed must vary by this RMS
    min_correlation: float = 0.8  # peak Pearson correlation below which the estimate is refused
    min_duration_s: float = 2.0


@dataclass(frozen=True)
class TimeOffset:
    """One IMU's estimate: the offset (s, added to its stamps), the peak correlation, the
    segment's angular velocity variation (rad/s RMS) and the marker-grid points compared; or, when
    its own was refused (``shared_because``), the median of the IMUs found (NaN figures)."""

    imu: str
    offset_s: float
    correlation: float
    rate_rms_rad_s: float
    samples: int
    # why this IMU's own estimate was refused, when it took the others' median (else empty)
    shared_because: str = ""


def smooth_rate(stamps: np.ndarray, gyro: np.ndarray, smoothing_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Savitzky–Golay smoothed angular rate and its derivative at the sample stamps."""
    rate, rate_dot = _savgol_at_stamps(stamps, gyro, smoothing_s, (0, 1), "interp")
    return rate, rate_dot


def _savgol_at_stamps(
    stamps: np.ndarray, values: np.ndarray, smoothing_s: float, derivatives: tuple[int, ...], edges: str
) -> list[np.ndarray]:
    """The (T, 3) ``values`` resampled on a uniform grid, Savitzky–Golay smoothed (cubic,
    ``smoothing_s`` wide; each of ``derivatives``) and brought back to their stamps. ``edges``:
    scipy's mode ("interp" fits the ends; "nearest" pads them, for callers that use no value
    within half a width of an end, at a third of the cost)."""
    dt = float(np.median(np.diff(stamps)))
    grid = stamps[0] + dt * np.arange(int(np.rint((stamps[-1] - stamps[0]) / dt)) + 1)
    gridded = np.stack([np.interp(grid, stamps, values[:, k]) for k in range(3)], axis=1)
    width = max(5, int(np.rint(smoothing_s / dt)) | 1)
    width = min(width, (len(grid) - 1) | 1 if len(grid) % 2 == 0 else len(grid))
    smoothed = [savgol_filter(gridded, width, 3, deriv=d, delta=dt, axis=0, mode=edges) for d in derivatives]
    return [np.stack([np.interp(stamps, grid, v[:, k]) for k in range(3)], axis=1) for v in smoothed]


def rotation_free_correlation(reference: np.ndarray, shifted: np.ndarray) -> np.ndarray:
    """Correlation of the (T, 3) vectors ``reference`` with each (T, 3) of ``shifted`` (K, T, 3)
    after the best rotation between them (Procrustes): both centred, ``(s₁ + s₂ ± s₃) / (‖a‖ ‖b‖)``
    with ``s`` the singular values of ``aᵀ b`` (the sign of the third that of ``det``, a proper
    rotation). 1 when ``b`` is ``a`` rotated; the IMU's orientation in its segment is not used."""
    a = reference - reference.mean(axis=0)
    b = shifted - shifted.mean(axis=1, keepdims=True)
    cross = np.einsum("ti,ktj->kij", a, b)
    singular = np.linalg.svd(cross, compute_uv=False)
    singular[:, 2] *= np.sign(np.linalg.det(cross))
    norms = np.linalg.norm(a) * np.linalg.norm(b.reshape(len(b), -1), axis=1)
    return singular.sum(axis=1) / np.maximum(norms, 1e-300)


def segment_labels(model: BodyModel, name: str) -> tuple[str, list[str]]:
    """(segment, the labels of the markers that move with it: its own and its IMU's cluster)."""
    spec = model.imus[model.imu_names.index(name)]
    return spec.segment, [m.label for m in model.markers if m.segment == spec.segment] + list(spec.cluster_m)


#: RMS residual (m) of a frame's rigid fit beyond which its markers are not the segment's shape ...
RIGID_MISFIT_M = 0.01
#: ... when it also exceeds this many times the median residual (skin artefact: a few millimetres).
RIGID_MISFIT_RATIO = 5.0


def segment_rate_from_markers(
    stamps_s: np.ndarray, positions_m: np.ndarray, smoothing_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """A segment's angular velocity in a frame fixed to it, from its markers alone: (stamps, (T, 3)).

    ``positions_m`` (T, L, 3) (NaN: unseen). The markers seen in 90 % of the frames are fitted
    rigidly (Kabsch) to their positions in a reference frame that sees them all (the first such
    frame; if the others misfit it, of it, the middle and the last, the one they fit best):
    ``Rₖ = R(tₖ) R(t₀)ᵀ`` with ``R`` the segment's orientation. A frame they fit worse than
    ``RIGID_MISFIT_M`` RMS (and ``RIGID_MISFIT_RATIO`` × the median) counts as unseen. Between two
    consecutive seen frames ``ω = log(Rₖᵀ Rₖ₊₁) / Δt`` at their mid-stamp: the segment-frame rate
    rotated by ``R(t₀)``, a constant rotation (as the IMU's mounting is), which the correlation's
    rotation absorbs; Savitzky–Golay smoothed (cubic, ``smoothing_s`` wide, as :func:`smooth_rate`
    smooths the gyro: both kernels symmetric, so neither lags). Only the mid-stamps whose smoothing
    window holds no unseen frame and no end are returned."""
    visible = np.isfinite(positions_m).all(axis=2)
    used = visible.mean(axis=0) >= 0.9
    if used.sum() < 3:
        return np.empty(0), np.empty((0, 3))
    seen = visible[:, used].all(axis=1)
    if not seen.any():
        return np.empty(0), np.empty((0, 3))
    points = positions_m[:, used]
    # the reference shape: the first frame seen, unless the others misfit it (a marker off its
    # place in the reference misfits every frame); then the best of it, the middle and the last
    fits, residuals = [], []
    for k in np.flatnonzero(seen)[[0, seen.sum() // 2, -1]]:
        fits.append(fit_rigid(points[k], points[seen]))
        residuals.append(float(np.median(fits[-1][2])))
        if residuals[-1] <= RIGID_MISFIT_M:
            break  # a reference the frames fit
    best = int(np.argmin(residuals))
    rotation, _, rms_m = fits[best]
    # a frame the shape does not fit (a marker at the origin, swapped labels, a ghost) is unseen
    fitted = rms_m <= max(RIGID_MISFIT_M, RIGID_MISFIT_RATIO * residuals[best])
    rotations = np.full((len(stamps_s), 3, 3), np.nan)
    rotations[np.flatnonzero(seen)[fitted]] = rotation[fitted]
    seen[np.flatnonzero(seen)[~fitted]] = False
    pair = seen[:-1] & seen[1:] & (np.diff(stamps_s) > 0.0)
    mid_s = 0.5 * (stamps_s[:-1] + stamps_s[1:])
    omega = np.full((len(mid_s), 3), np.nan)
    step = np.swapaxes(rotations[:-1][pair], 1, 2) @ rotations[1:][pair]
    omega[pair] = rotation_log(step) / np.diff(stamps_s)[pair, None]
    if pair.sum() < 10:
        return np.empty(0), np.empty((0, 3))
    period_s = float(np.median(np.diff(mid_s)))
    width = max(5, int(np.rint(smoothing_s / period_s)) | 1)
    if width >= len(mid_s):
        return np.empty(0), np.empty((0, 3))
    filled = np.stack([np.interp(mid_s, mid_s[pair], omega[pair, k]) for k in range(3)], axis=1)
    smooth = savgol_filter(filled, width, 3, axis=0, mode="nearest")
    # no unseen frame within half a width, nor an end (whose padding the filter used)
    clean = np.convolve((~pair).astype(float), np.ones(width), mode="same") == 0
    clean[: width // 2] = clean[len(clean) - width // 2 :] = False
    return mid_s[clean], smooth[clean]


def rigid_segment_offset(
    name: str,
    segment: str,
    stamps_s: np.ndarray,
    positions_m: np.ndarray,
    imu: ImuData,
    bias: np.ndarray,
    cfg: TimeOffsetConfig,
) -> TimeOffset:
    """One IMU's δ_s from its segment's markers (``positions_m`` (T, L, 3) at ``stamps_s``, those of
    :func:`segment_labels`): their rate by :func:`segment_rate_from_markers`, then
    :func:`correlate_rates`."""
    at, marker_rate = segment_rate_from_markers(stamps_s, positions_m, cfg.smoothing_s)
    inside = (at - cfg.max_offset_s >= imu.stamps[0]) & (at + cfg.max_offset_s <= imu.stamps[-1])
    if inside.sum() < 10:
        raise CalibrationError(
            f"IMU '{name}' and 3 markers of segment '{segment}' seen together in 90 % of the frames overlap on "
            f"{int(inside.sum())} frames only; record both through the movement"
        )
    return correlate_rates(name, segment, at[inside], marker_rate[inside], imu, bias, cfg)


def correlate_rates(
    name: str,
    segment: str,
    at: np.ndarray,
    marker_rate: np.ndarray,
    imu: ImuData,
    bias: np.ndarray,
    cfg: TimeOffsetConfig,
) -> TimeOffset:
    """Step 3 of the module docstring: δ maximising the rotation-free correlation of the segment's
    angular velocity ``marker_rate`` (at the stamps ``at``) with the IMU's smoothed gyro."""
    variation = float(np.sqrt(np.mean(np.sum((marker_rate - marker_rate.mean(axis=0)) ** 2, axis=1))))
    if variation < cfg.min_rate_rad_s:
        raise CalibrationError(
            f"segment '{segment}' (IMU '{name}') turned too steadily (angular velocity varies "
            f"by {variation:.2f} rad/s RMS, need {cfg.min_rate_rad_s:.2f}); turn it back and forth, faster"
        )
    steps = round(cfg.max_offset_s / cfg.resolution_s)
    offsets = cfg.resolution_s * np.arange(-steps, steps + 1)
    # rate only, ends padded: the shifts keep ``at`` max_offset_s (> half a width) from the gyro's ends
    (rate,) = _savgol_at_stamps(imu.stamps, imu.gyro - bias, cfg.smoothing_s, (0,), "nearest")
    shifted = np.stack([np.interp(at[None, :] - offsets[:, None], imu.stamps, rate[:, k]) for k in range(3)], axis=2)
    rho = rotation_free_correlation(marker_rate, shifted)
    best = int(np.argmax(rho))
    if best in (0, len(offsets) - 1):
        raise CalibrationError(
            f"IMU '{name}' matches its segment best at the end of the search range "
            f"({offsets[best] * 1000:+.1f} ms, ±{cfg.max_offset_s * 1000:.0f} ms searched); its clock is "
            "further off, or it is not on that segment"
        )
    if rho[best] < cfg.min_correlation:
        raise CalibrationError(
            f"IMU '{name}' angular speed correlates with segment '{segment}''s at "
            f"{rho[best]:.2f} at best (need {cfg.min_correlation:.2f}); is the IMU on that segment, and did "
            "the segment move?"
        )
    left, peak, right = rho[best - 1 : best + 2]
    curvature = left - 2.0 * peak + right
    vertex = 0.5 * (left - right) / curvature if curvature < 0.0 else 0.0
    return TimeOffset(name, float(offsets[best] + vertex * cfg.resolution_s), float(peak), variation, len(at))
