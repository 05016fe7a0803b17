"""Each IMU's clock offset from the markers', from a movement seen by both (temporal calibration).

An IMU system and a mocap system stamp on their own clocks, each with its own latency: the
streams are offset by a few milliseconds, and what the filter sees is a gyro that disagrees with
the markers in proportion to the angular acceleration. BROAD's trials, "synchronised and
aligned", are offset by 4 ms: at up to 7.7 rad/s the gyro disagrees with the optical rate by
0.29 rad/s RMS, 0.14 rad/s once shifted (docs/benchmarks.md, section 4).

Definition: ``time_offset_s`` δ_s of IMU s puts its stamps on the marker clock,
``t_marker = t_imu + δ_s``; the pipeline adds it to every header stamp of that IMU
(:class:`~biomech_ekf.model.description.ImuSpec` ``time_offset_s``, set by the calibration file).

Estimate, per IMU on segment i, over a window of movement:

1. the segment's angular velocity from the markers, ``ω_i(t)`` in the segment frame on the
   marker grid: per-frame IK, Savitzky–Golay smoothed and differentiated
   (:func:`.functional.ik_trajectory`: a symmetric kernel, no lag of its own), ``ω_i = W̅_i ż``
   (:func:`.functional.segment_kinematics`);
2. the gyro's ``ω_s − b`` in the IMU frame, smoothed by the same Savitzky–Golay width;
3. δ maximises their correlation after the best rotation between them,
   ``ρ(δ) = max_R Σ_t ω̃_i(t) · R ω̃_s(t − δ) / (‖ω̃_i‖ ‖ω̃_s‖)`` (both centred; Wahba's problem, solved
   by the singular values of the 3 × 3 cross-covariance): the IMU's orientation in its segment
   need not be known, and the three axes say more than the speed alone (simulated gait: the 13
   IMUs within 0.2 ms, where the angular speed's correlation left 1.2 ms). Over the grid points
   away from marker gaps (half a smoothing width from any), in steps of ``resolution_s`` over
   ±``max_offset_s``, refined by a parabola through the peak.

An IMU's own estimate is refused, saying what to record, for: a segment whose angular velocity
varies by less than ``min_rate_rad_s`` (RMS about its mean: a steady turn says nothing of time),
a peak at the end of the search range, a peak correlation below ``min_correlation`` (the IMU is
not on that segment, or the window holds no common movement). Such an IMU takes the median of the
IMUs found (one IMU system stamps on one clock) and keeps the reason (``shared_because``: a
warning in the calibration);
with none found a :class:`~biomech_ekf.errors.CalibrationError` gives every reason.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from biomech_ekf.calibration.calibration_file import Calibration
from biomech_ekf.calibration.functional import FunctionalConfig, ik_trajectory, segment_kinematics
from biomech_ekf.calibration.rate_correlation import (
    TimeOffset,
    TimeOffsetConfig,
    correlate_rates,
    segment_labels,
)
from biomech_ekf.calibration.windows import ImuData, imu_index, split_imu_samples, stack_markers
from biomech_ekf.errors import CalibrationError
from biomech_ekf.measurements import ImuSample, MarkerFrame
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.model.description import MAX_IMU_TIME_OFFSET_S


def _away_from_gaps(grid: np.ndarray, seen_s: np.ndarray, period_s: float, half_width_s: float) -> np.ndarray:
    """Grid points with a frame seeing the segment within 0.6 periods, and no gap within half a width."""
    if len(seen_s) < 2:
        return np.zeros(len(grid), dtype=bool)
    nearest = np.searchsorted(seen_s, grid).clip(1, len(seen_s) - 1)
    distance = np.minimum(np.abs(seen_s[nearest] - grid), np.abs(seen_s[nearest - 1] - grid))
    seen = distance <= 0.6 * period_s
    reach = math.ceil(half_width_s / period_s)
    unseen = np.convolve((~seen).astype(float), np.ones(2 * reach + 1), mode="same") > 0
    return seen & ~unseen


def estimate_time_offsets(
    model: BodyModel,
    marker_frames: list[MarkerFrame],
    imu_samples: list[ImuSample],
    gyro_bias_rad_s: dict[str, np.ndarray] | None = None,
    config: TimeOffsetConfig | None = None,
    imus: tuple[str, ...] | None = None,
) -> dict[str, TimeOffset]:
    """δ_s of every IMU in ``imus`` (default: all that sent samples) over a movement window; see
    the module docstring. ``gyro_bias_rad_s`` (a static window's) is subtracted where given. (The
    pipeline's online search, :mod:`biomech_ekf.pipeline.imu_clock`, takes each segment's rate from
    its own markers instead of step 1's IK: :func:`.rate_correlation.rigid_segment_offset`.)"""
    cfg = config or TimeOffsetConfig()
    if not (math.isfinite(cfg.max_offset_s) and 0.0 < cfg.max_offset_s <= MAX_IMU_TIME_OFFSET_S):
        raise CalibrationError(
            f"time offsets: max_offset_s = {cfg.max_offset_s} must be in (0, {MAX_IMU_TIME_OFFSET_S:g}] s."
        )
    frames = sorted(marker_frames, key=lambda f: f.stamp_s)
    span = frames[-1].stamp_s - frames[0].stamp_s if len(frames) >= 2 else 0.0
    if span < cfg.min_duration_s:
        raise CalibrationError(
            f"time offsets: the window holds {span:.2f} s of marker frames; move for at least "
            f"{cfg.min_duration_s:.1f} s with the IMUs running."
        )
    data, _ = split_imu_samples(model, imu_samples)
    selected = [n for n in model.imu_names if model.imu_names.index(n) in data] if imus is None else list(imus)
    silent = [n for n in selected if n not in model.imu_names or model.imu_names.index(n) not in data]
    if silent:
        raise CalibrationError(f"time offsets: IMUs {', '.join(map(repr, silent))} sent no sample in the window.")
    trajectory = ik_trajectory(model, frames, FunctionalConfig(smoothing_s=cfg.smoothing_s))
    biases = gyro_bias_rad_s or {}
    results: dict[str, TimeOffset] = {}
    refused: dict[str, str] = {}
    for name in selected:
        index = model.imu_names.index(name)
        bias = np.asarray(biases.get(name, np.zeros(3)), dtype=float)
        try:
            results[name] = _estimate_one(model, frames, trajectory, name, data[index], bias, cfg)
        except CalibrationError as exc:
            refused[name] = str(exc)
    if not results:
        raise CalibrationError("time offsets: " + "; ".join(refused.values()))
    if refused:  # one IMU system, one clock: the others' median, with the reason
        shared = float(np.median([r.offset_s for r in results.values()]))
        for name, reason in refused.items():
            note = f"{reason}; given the median {shared * 1000:+.2f} ms of the {len(results)} IMUs found (one clock)"
            results[name] = TimeOffset(name, shared, math.nan, math.nan, 0, note)
    return {name: results[name] for name in selected}


def _estimate_one(
    model: BodyModel,
    frames: list[MarkerFrame],
    trajectory: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    name: str,
    imu: ImuData,
    bias: np.ndarray,
    cfg: TimeOffsetConfig,
) -> TimeOffset:
    """One IMU's δ_s (steps 1–3 of the module docstring); CalibrationError saying why not."""
    grid = trajectory[0]
    period_s = float(np.median(np.diff(grid)))
    segment, labels = segment_labels(model, name)
    stamps, positions, _ = stack_markers(frames, labels)
    # a frame sees the segment with 3 of its markers (all, if it has fewer; every frame, if none)
    needed = min(3, len(labels))
    seen_s = stamps[np.isfinite(positions).all(axis=2).sum(axis=1) >= needed]
    inside = (grid - cfg.max_offset_s >= imu.stamps[0]) & (grid + cfg.max_offset_s <= imu.stamps[-1])
    usable = inside & _away_from_gaps(grid, seen_s, period_s, 0.5 * cfg.smoothing_s)
    if usable.sum() < 10:
        raise CalibrationError(
            f"IMU '{name}' and the markers of segment '{segment}' overlap on "
            f"{int(usable.sum())} frames only; record both through the movement"
        )
    at = grid[usable]
    marker_rate = segment_kinematics(model, segment, *trajectory, at).omega
    return correlate_rates(name, segment, at, marker_rate, imu, bias, cfg)


def shifted_imu_samples(model: BodyModel, samples: list[ImuSample], offsets: dict[str, TimeOffset]) -> list[ImuSample]:
    """The samples with each IMU's offset added to its stamps (others unchanged), in stamp order."""
    if not offsets:
        return samples
    by_index = {model.imu_names.index(name): found.offset_s for name, found in offsets.items()}
    shifted = []
    for sample in samples:
        index = imu_index(model, sample)
        delta = by_index.get(index, 0.0) if index is not None else 0.0
        shifted.append(replace(sample, stamp_s=sample.stamp_s + delta) if delta else sample)
    return sorted(shifted, key=lambda s: s.stamp_s)


def apply_time_offsets(calibration: Calibration, offsets: dict[str, TimeOffset], window_s: tuple[float, float]) -> None:
    """Write the estimates into the calibration's IMU entries (δ_s and how it was found)."""
    for entry in calibration.imus:
        found = offsets.get(entry.name)
        if found is None:
            continue
        entry.time_offset_s = found.offset_s
        entry.time_offset_fit = {
            "correlation": found.correlation,
            "rate_rms_rad_s": found.rate_rms_rad_s,
            "samples": float(found.samples),
        }
        if found.shared_because:
            entry.warnings.append(f"time offset: {found.shared_because}")
    calibration.time_offset_window_s = (float(window_s[0]), float(window_s[1]))
