"""Methods compared by the benchmarks: the standard offline pipeline and our EKF variants.

Standard offline pipeline (:func:`standard_pipeline`), the idea of OpenSim's Inverse
Kinematics + Inverse Dynamics tools (and of Visual3D / Nexus workflows):

1. per-frame weighted-least-squares IK on the visible markers (:func:`solve_ik`,
   Levenberg–Marquardt, warm-started from the previous frame's solution); a coordinate that
   the frame's visible markers cannot determine (rank test of the marker Jacobian), or every
   coordinate of a frame with fewer than 3 markers, is a gap and is filled by linear
   interpolation of that coordinate between the neighbouring frames that determine it;
2. a zero-lag low-pass Butterworth filter at 6 Hz on the coordinates: a 2nd-order design
   (``scipy.signal.butter(2, 6 Hz)``) run forwards and backwards (``filtfilt``), i.e. a
   4th-order zero-lag response (the double pass puts the −6 dB point at 6 Hz; no cutoff
   correction applied);
3. velocities and accelerations by central differences (``np.gradient``, second-order, one-sided
   at the ends) of the filtered coordinates;
4. joint torques by RNEA (:class:`InverseDynamics`), as OpenSim's ID tool does.

OpenSim filters the coordinates before ID (its ID tool applies a low-pass, commonly 6 Hz) and
differentiates splines; the differences are second order here. Everything runs offline on the
whole recording (filtfilt needs the future); our EKF is causal.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.signal import butter, filtfilt

from biomech_ekf.dynamics.inverse_dynamics import InverseDynamics
from biomech_ekf.estimation.initialisation import levenberg_marquardt, solve_ik, unobservable_coordinates
from biomech_ekf.evaluation import TimeSeries, series_from_estimates
from biomech_ekf.measurements import Estimate, ImuSample, MarkerFrame
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.observation.measurement_model import MeasurementModel
from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant
from biomech_ekf.pipeline.smoothing import FixedIntervalSmoother, SmoothingConfig, smoothing_pipeline_config


def marker_array(model: BodyModel, frames: Sequence[MarkerFrame]) -> tuple[np.ndarray, np.ndarray]:
    """(T,) stamps and (T, k, 3) positions of the model's markers in model order (NaN: not seen)."""
    times = np.array([f.stamp_s for f in frames], dtype=float)
    out = np.full((len(frames), len(model.markers), 3), np.nan)
    index = model.marker_index
    for k, frame in enumerate(frames):
        positions = np.asarray(frame.positions_m, dtype=float).reshape(-1, 3)
        for row, label in enumerate(frame.labels):
            i = index.get(label)
            if i is not None:
                out[k, i] = positions[row]
    return times, out


def per_frame_ik(model: BodyModel, markers_m: np.ndarray, iterations: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """IK per frame, warm-started; returns (T, n) z and a (T, n) mask of determined coordinates.

    The first frame with markers is solved by :func:`solve_ik` (global root search); the next
    ones by the same Levenberg–Marquardt from the previous solution. Which coordinates a set
    of visible markers determines is computed once per set (rank of the marker Jacobian).
    """
    mm = MeasurementModel(model)
    placed = np.array([m.position_m is not None for m in model.markers])
    n = model.n
    z_all = np.full((markers_m.shape[0], n), np.nan)
    known = np.zeros((markers_m.shape[0], n), dtype=bool)
    previous: np.ndarray | None = None
    determined_by: dict[bytes, np.ndarray] = {}
    names = model.coordinate_names
    continuous = np.array(model.coordinate_kinds) == "continuous"
    everything = np.ones(n, dtype=bool)
    for k in range(markers_m.shape[0]):
        visible = np.all(np.isfinite(markers_m[k]), axis=1) & placed
        indices = np.flatnonzero(visible)
        if indices.size < 3:
            continue
        rows = mm.placed_row[indices]
        if previous is None:
            z = solve_ik(model, mm, indices, markers_m[k, indices], iterations=100).z
        else:
            z, _ = levenberg_marquardt(mm, rows, markers_m[k, indices], previous, everything, iterations)
            turns = np.round((previous - z) / (2.0 * np.pi))  # continuous joints: the closest turn
            z = np.where(continuous, z + 2.0 * np.pi * turns, z)
        key = visible.tobytes()
        if key not in determined_by:
            missing = unobservable_coordinates(mm, rows, z)
            determined_by[key] = np.array([name not in missing for name in names])
        z_all[k] = z
        known[k] = determined_by[key]
        previous = z
    return z_all, known


def fill_gaps(times: np.ndarray, z: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Linear interpolation of each coordinate over the frames where it is not determined
    (constant beyond the first / last determined frame; zero if never determined)."""
    out = np.array(z, dtype=float)
    for j in range(z.shape[1]):
        good = known[:, j] & np.isfinite(z[:, j])
        if good.all():
            continue
        out[:, j] = np.interp(times, times[good], z[good, j]) if good.any() else 0.0
    return out


def lowpass_derivatives(
    times: np.ndarray, z: np.ndarray, cutoff_hz: float = 6.0, design_order: int = 2
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zero-lag Butterworth (``design_order`` design, forwards + backwards: twice the order)
    and central differences: (z_f, ż, z̈)."""
    dt = float(np.median(np.diff(times)))
    fs = 1.0 / dt
    b, a = butter(design_order, cutoff_hz / (0.5 * fs))
    padlen = min(3 * max(len(a), len(b)), z.shape[0] - 1)
    zf = filtfilt(b, a, z, axis=0, padlen=padlen)
    zd = np.gradient(zf, times, axis=0)
    zdd = np.gradient(zd, times, axis=0)
    return zf, zd, zdd


def torques(model: BodyModel, z: np.ndarray, zd: np.ndarray, zdd: np.ndarray) -> np.ndarray:
    """RNEA generalised forces for each sample, no external wrench."""
    dynamics = InverseDynamics(model)
    return np.array([dynamics.torques(z[k], zd[k], zdd[k]) for k in range(z.shape[0])])


def standard_pipeline(model: BodyModel, frames: Sequence[MarkerFrame], cutoff_hz: float = 6.0) -> TimeSeries:
    """IK → gap filling → 6 Hz zero-lag Butterworth → central differences → RNEA."""
    times, markers = marker_array(model, frames)
    z, known = per_frame_ik(model, markers)
    z = fill_gaps(times, z, known)
    zf, zd, zdd = lowpass_derivatives(times, z, cutoff_hz)
    return TimeSeries(times, model.coordinate_names, zf, zd, zdd, torques(model, zf, zd, zdd))


def push_in_stamp_order(
    pipeline: Pipeline, frames: Sequence[MarkerFrame], imu_samples: Sequence[ImuSample]
) -> list[Estimate]:
    """Every measurement the pipeline's variant uses pushed in stamp order (ties: frames first, as
    given), arrival = stamp, then flushed: the estimates it published."""
    markers_only = pipeline.config.variant is Variant.MARKERS
    items: list[MarkerFrame | ImuSample] = list(frames) if markers_only else [*frames, *imu_samples]
    estimates: list[Estimate] = []
    for i in sorted(range(len(items)), key=lambda i: (items[i].stamp_s, i)):
        estimates += pipeline.push(items[i], items[i].stamp_s)
    return estimates + pipeline.flush()


def ekf_series(
    model: BodyModel,
    frames: Sequence[MarkerFrame],
    imu_samples: Sequence[ImuSample],
    variant: Variant,
    gyro_bias: dict[str, np.ndarray] | None = None,
    config: PipelineConfig | None = None,
    smoothed: bool = False,
) -> tuple[TimeSeries, Pipeline]:
    """Our Pipeline (the node's) on the measurements pushed in stamp order, arrival = stamp.
    ``smoothed``: ``replay --smooth`` with the default ``smoothing.*`` (the smoothed estimates; the
    pipeline of its forward pass)."""
    config = config or PipelineConfig()
    config.variant = variant
    if smoothed:
        config = smoothing_pipeline_config(config, model, SmoothingConfig())
    pipeline = Pipeline(model, config, gyro_bias if variant is not Variant.MARKERS else None)
    smoother = FixedIntervalSmoother(pipeline) if smoothed else None
    estimates = push_in_stamp_order(pipeline, frames, imu_samples)
    if not estimates:
        raise RuntimeError(f"variant {variant.value}: no estimate ({pipeline.status_message})")
    if smoother is not None:
        estimates = smoother.smoothed()
    return series_from_estimates(estimates), pipeline
