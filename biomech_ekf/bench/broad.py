"""Experiment 4: real IMU data, BROAD trials with virtual markers and marker gaps.

Data: D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD — A Benchmark for Robust Inertial
Orientation Estimation", Data 6(7), 2021, doi:10.3390/data6070072, CC BY 4.0. Each trial is
one rigid body carrying an IMU, tracked by an optical system, all channels at 285.714 Hz,
synchronised and aligned; ``opt_quat`` (w, x, y, z) is the orientation of the IMU frame in an
ENU world (z up, as our accelerometer model assumes), ``opt_pos`` its position.

Setup: a one-body model (the ``rigid_body`` model's URDF: root chain tx, ty, tz, rz, ry, rx;
4 markers) whose IMU frame is the body frame (identity pose: the optical frame *is* the IMU
frame). The optical position is taken as the IMU's position (the lever arm between the
optical origin and the accelerometer is unknown and ignored). Virtual markers: the 4 marker
positions computed from the optical pose + 1 mm white noise, at a third of the IMU rate
(95.2 Hz, a usual mocap rate); optical dropouts (NaN pose) are occluded frames. Gyro and
accelerometer at 285.714 Hz. Gyro bias: mean of the first second (the trials start at rest).
Marker gaps of 1, 2, 5 and 10 s (all virtual markers dropped) are placed in the movement
phase, 8 s apart. The gyro and full variants run a second time (``gyro sync``, ``full sync``)
with the IMU's clock offset from the markers' estimated over the movement before the first gap
(:func:`clock_synced`, :mod:`biomech_ekf.calibration.time_offset`): the streams, though published
as synchronised, are 4 ms apart. Scored: orientation error (angle of q_estᵀ q_opt, deg) and position error
(mm) on the marker stamps inside the gaps, and over the movement phase outside the gaps.

Filter tuning: a hand-held box turns and shakes far faster than gait (BROAD: up to 7.7 rad/s,
5 g, 3.8 m/s). The default filter adapts its process noise per coordinate and holds both trials
within 1° (the stress suite's Stress B table); this experiment keeps the settings it was first
measured with, for comparison across runs. :data:`BROAD_FILTER` raises the root jerk spectral densities to
1e5 ((m/s³)²/Hz and (rad/s³)²/Hz) and sets the noise to what the data shows: marker std the
simulated 1 mm; gyro std 0.1 rad/s, the RMS difference between the gyro and the optical angular
velocity (the optical and inertial streams are offset by 4 ms, which at 7 rad/s is half of
that difference; the ``sync`` rows remove it); accelerometer std 1 m/s² (the same offset at 50 m/s², and
the unknown lever arm). With these, no variant re-initialises on either trial. Measured once,
on trial 15 without gaps: the same values serve every variant and trial. The stress suite
(:mod:`biomech_ekf.bench.stress`) runs trials 02 and 15 with the default filter instead
(``run_broad(filter_config=FilterConfig())``).

Reference: the dataset's authors report, for IMU-only orientation filters with one tuned
parameter set, total orientation RMSE averaged over all 39 trials: Madgwick 4.96°, Mahony
7.49°. They are not like-for-like: those filters never see a marker, over whole trials;
ours see markers except inside the gaps.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from biomech_ekf.bench.baselines import ekf_series
from biomech_ekf.calibration.time_offset import TimeOffset, estimate_time_offsets
from biomech_ekf.estimation.ekf import FilterConfig
from biomech_ekf.measurements import ImuSample, MarkerFrame
from biomech_ekf.model.body_model import BodyModel, read_model_description
from biomech_ekf.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.parameters import default_model_file

RATE_HZ = 285.714
MARKER_EVERY = 3
GAP_LENGTHS_S = (1.0, 2.0, 5.0, 10.0)
GAP_SPACING_S = 8.0
BROAD_FILTER: dict[str, Any] = dict(
    marker_std_m=0.001,
    gyro_std_rad_s=0.1,
    accel_std_m_s2=1.0,
    jerk_psd_root_translation=1.0e5,
    jerk_psd_root_rotation=1.0e5,
)
#: Variants run again with the IMU's clock offset estimated from the trial (``<variant> sync``).
SYNCED_VARIANTS = (Variant.GYRO, Variant.FULL)
REFERENCE = {"Madgwick (IMU only, authors)": 4.96, "Mahony (IMU only, authors)": 7.49}
CITATION = (
    'Laidig, Caruso, Cereatti, Seel, "BROAD — A Benchmark for Robust Inertial Orientation Estimation", '
    "Data 6(7), 2021, doi:10.3390/data6070072 (CC BY 4.0)"
)


def default_broad_dir() -> Path:
    """``$BIOMECH_EKF_BROAD_DIR``, else ``../shared/data/broad`` relative to the repository."""
    env = os.environ.get("BIOMECH_EKF_BROAD_DIR")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2].parent / "shared" / "data" / "broad"


def broad_model() -> BodyModel:
    """The rigid_body model with its IMU at the body frame (identity pose)."""
    path = default_model_file().parent / "rigid_body" / "rigid_body.yaml"
    description = read_model_description(path)
    imus = {
        "imu": {
            "segment": "body",
            "position_m": [0.0, 0.0, 0.0],
            "orientation_xyzw": [0.0, 0.0, 0.0, 1.0],
            "frame_id": "imu",
        }
    }
    return BodyModel(dataclasses.replace(description, imus=imus, name="broad_rigid_body"))


def load_trial(path: Path) -> dict[str, Any]:
    from scipy.io import loadmat

    data = loadmat(str(path), squeeze_me=True)
    return {k: np.asarray(data[k], dtype=float) for k in ("imu_gyr", "imu_acc", "opt_quat", "opt_pos", "movement")} | {
        "rate": float(data["sampling_rate"])
    }


def _rotations(quat_wxyz: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices, NaN where the quaternion is NaN."""
    q = quat_wxyz / np.linalg.norm(quat_wxyz, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=1,
    )


def gap_schedule(
    times: np.ndarray, movement: np.ndarray, lengths: tuple[float, ...], spacing: float
) -> list[tuple[float, float, float]]:
    """(length, start, end) gaps cycling through ``lengths`` inside the movement phase."""
    moving = times[movement > 0]
    start, end = float(moving[0]) + spacing, float(moving[-1])
    gaps = []
    k = 0
    while True:
        length = lengths[k % len(lengths)]
        if start + length > end:
            break
        gaps.append((length, start, start + length))
        start += length + spacing
        k += 1
    return gaps


def trial_measurements(
    trial: dict[str, np.ndarray],
    model: BodyModel,
    gaps: list[tuple[float, float, float]],
    noise_m: float = 0.001,
    seed: int = 0,
) -> tuple[list[MarkerFrame], list[ImuSample], np.ndarray, np.ndarray, np.ndarray]:
    """Virtual marker frames, IMU samples, and the optical truth (stamps, rotations,
    positions) at the marker stamps."""
    rate = trial["rate"]
    n = trial["imu_gyr"].shape[0]
    times = np.arange(n) / rate
    rotations = _rotations(trial["opt_quat"])
    positions = trial["opt_pos"]
    local = np.array([m.position_m for m in model.markers])
    labels = model.marker_labels
    rng = np.random.default_rng(seed)
    frames = []
    marker_rows = np.arange(0, n, MARKER_EVERY)
    for k in marker_rows:
        world = positions[k] + local @ rotations[k].T + rng.normal(0.0, noise_m, local.shape)
        t = times[k]
        if any(s <= t < e for _, s, e in gaps):
            world = np.full_like(world, np.nan)
        frames.append(MarkerFrame(float(t), labels, world))
    imus = [
        ImuSample(float(times[k]), "imu", trial["imu_gyr"][k].copy(), trial["imu_acc"][k].copy())
        for k in range(n)
        if np.all(np.isfinite(trial["imu_gyr"][k])) and np.all(np.isfinite(trial["imu_acc"][k]))
    ]
    return frames, imus, times[marker_rows], rotations[marker_rows], positions[marker_rows]


def clock_synced(
    model: BodyModel,
    frames: list[MarkerFrame],
    imus: list[ImuSample],
    bias: np.ndarray,
    trial: dict[str, Any],
    gaps: list[tuple[float, float, float]],
) -> tuple[BodyModel, TimeOffset]:
    """The model with its IMU's clock offset (:func:`~biomech_ekf.calibration.time_offset.estimate_time_offsets`)
    found over the trial's movement before its first gap (markers seen throughout), and the estimate."""
    times = np.arange(trial["imu_gyr"].shape[0]) / trial["rate"]
    start = float(times[trial["movement"] > 0][0])
    end = gaps[0][1] if gaps else float(times[-1])
    found = estimate_time_offsets(
        model,
        [f for f in frames if start <= f.stamp_s <= end],
        [s for s in imus if start <= s.stamp_s <= end],
        {"imu": bias},
    )["imu"]
    spec = dataclasses.replace(model.imus[0], time_offset_s=found.offset_s)
    return model.with_imus((spec,)), found


def still_gyro_bias(trial: dict[str, np.ndarray], still_s: float = 1.0) -> np.ndarray:
    """Mean gyro over the first ``still_s`` (the trials start at rest)."""
    rows = int(still_s * trial["rate"])
    return np.nanmean(trial["imu_gyr"][:rows], axis=0)


def pose_errors(
    model: BodyModel, series, rotations: np.ndarray, positions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample orientation error (deg) and position error (mm); NaN where the truth is."""
    pm, data = model.pin_model, model.create_data()
    body_joint = pm.frames[model.segments["body"]].parentJoint
    angle = np.full(len(series.times_s), np.nan)
    distance = np.full(len(series.times_s), np.nan)
    for k, z in enumerate(series.position):
        if not (np.all(np.isfinite(rotations[k])) and np.all(np.isfinite(positions[k]))):
            continue
        pin.forwardKinematics(pm, data, model.q_from_z(z))
        pose = data.oMi[body_joint]
        relative = rotations[k].T @ pose.rotation
        angle[k] = np.degrees(np.arccos(np.clip((np.trace(relative) - 1.0) / 2.0, -1.0, 1.0)))
        distance[k] = 1000.0 * np.linalg.norm(pose.translation - positions[k])
    return angle, distance


def _rms(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(values**2))) if values.size else float("nan")


def run_broad(
    quick: bool,
    out_dir: Path,
    broad_dir: Path | None = None,
    filter_config: FilterConfig | None = None,
    trials: tuple[str, ...] | None = None,
    gap_lengths_s: tuple[float, ...] | None = None,
    title: str = "4. Real IMU data: BROAD",
    png_name: str = "bench_broad.png",
    smoothed: bool = False,
) -> dict:
    """Experiment 4; returns {"skipped": reason} when the data is absent (or no trial matches).

    ``filter_config``: the filter of every variant (default :data:`BROAD_FILTER`); ``trials``:
    file-name prefixes of the trials to run (default every trial, the first only in quick
    mode); ``gap_lengths_s``: the gaps (default 1 and 5 s in quick mode, else
    :data:`GAP_LENGTHS_S`). Quick mode keeps 38 s of each trial from 2 s before the movement
    phase (longer when the gaps need it). ``title`` heads the table, ``png_name`` names the
    plot in ``out_dir``. ``smoothed``: also ``replay --smooth`` of the full variant (default
    ``smoothing.*``), as recorded and synced (``sm. full``, ``sm. full sync``), and of the markers alone
    (``sm. markers``).
    """
    directory = Path(broad_dir) if broad_dir else default_broad_dir()
    files = sorted(directory.glob("*.mat")) if directory.is_dir() else []
    if trials is not None:
        files = [f for f in files if f.stem.startswith(trials)]
    print(f"\n## {title} ({CITATION})")
    if not files:
        wanted = f" (trials {', '.join(trials)})" if trials is not None else ""
        reason = f"BROAD data{wanted} not found in {directory} (set BIOMECH_EKF_BROAD_DIR or pass broad_dir): skipped"
        print(reason)
        return {"skipped": reason}
    if quick and trials is None:
        files = files[:1]
    model = broad_model()
    lengths = gap_lengths_s or ((1.0, 5.0) if quick else GAP_LENGTHS_S)
    spacing = 6.0 if quick else GAP_SPACING_S
    kept_s = max(38.0, len(lengths) * spacing + sum(lengths) + 2.0)  # quick: every gap fits
    filter_config = filter_config or FilterConfig(**BROAD_FILTER)
    filter_changes = {k: v for k, v in dataclasses.asdict(filter_config).items() if v != getattr(FilterConfig(), k)}
    header = f"{'trial':<34}{'method':<14}" + "".join(f"{f'{g:g} s gap °':>11}" for g in lengths)
    header += f"{'gaps mm':>10}{'no-gap °':>10}{'no-gap mm':>11}{'resets':>8}"
    rows = []
    printed = False
    curves: dict[tuple[str, str], Any] = {}
    for path in files:
        trial = load_trial(path)
        bias = still_gyro_bias(trial)
        if quick:  # kept_s from 2 s before the movement phase
            first = int(np.flatnonzero(trial["movement"] > 0)[0])
            keep = slice(max(first - int(2 * trial["rate"]), 0), first + int(kept_s * trial["rate"]))
            trial = {k: (v[keep] if isinstance(v, np.ndarray) and v.ndim else v) for k, v in trial.items()}
        n = trial["imu_gyr"].shape[0]
        times = np.arange(n) / trial["rate"]
        gaps = gap_schedule(times, trial["movement"], lengths, spacing)
        frames, imus, t_m, rot_m, pos_m = trial_measurements(trial, model, gaps)
        movement_m = trial["movement"][np.arange(0, n, MARKER_EVERY)] > 0
        if not printed:
            print(
                f"model: one body, IMU frame = body frame; markers at {trial['rate'] / MARKER_EVERY:.1f} Hz, "
                f"IMU at {trial['rate']:.3f} Hz; gaps {', '.join(f'{g:g}' for g in lengths)} s, "
                f"{spacing:g} s apart"
            )
            if filter_changes:
                changes = ", ".join(
                    f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in filter_changes.items()
                )
                print(f"filter: {changes} (see the module docstring)")
            else:
                print("filter: the default FilterConfig() (no tuning)")
            print(header)
            print("-" * len(header))
            printed = True
        synced, offset = clock_synced(model, frames, imus, bias, trial, gaps)
        print(
            f"{path.stem[:33]:<34}IMU clock offset from the markers' over the movement before the first gap: "
            f"{offset.offset_s * 1000:+.2f} ms (correlation {offset.correlation:.3f})"
        )
        runs = [(v.value, v, model, False) for v in Variant]
        runs += [(f"{v.value} sync", v, synced, False) for v in SYNCED_VARIANTS]
        if smoothed:
            runs += [("sm. markers", Variant.MARKERS, model, True)]
            runs += [("sm. full", Variant.FULL, model, True), ("sm. full sync", Variant.FULL, synced, True)]
        for method, variant, run_model, smooth in runs:
            config = PipelineConfig(filter=dataclasses.replace(filter_config))
            series, pipeline = ekf_series(run_model, frames, imus, variant, {"imu": bias}, config, smooth)
            at = np.clip(np.searchsorted(t_m, series.times_s), 0, len(t_m) - 1)  # estimates start after init
            angle, distance = pose_errors(model, series, rot_m[at], pos_m[at])
            in_gap = {g: np.zeros(len(at), dtype=bool) for g in lengths}
            for length, s, e in gaps:
                in_gap[length] |= (series.times_s >= s) & (series.times_s < e)
            any_gap = np.any(list(in_gap.values()), axis=0)
            row: dict[str, Any] = {
                "trial": path.stem,
                "method": method,
                "gap_orientation_deg": {g: _rms(angle[in_gap[g]]) for g in lengths},
                "gap_position_mm": _rms(distance[any_gap]),
                "outside_orientation_deg": _rms(angle[movement_m[at] & ~any_gap]),
                "outside_position_mm": _rms(distance[movement_m[at] & ~any_gap]),
                "gyro_bias_rad_s": float(np.linalg.norm(bias)),
                "gaps": len(gaps),
                "resets": pipeline.stats.resets,
            }
            rows.append(row)
            curves[(path.stem, method)] = (series.times_s, angle)
            print(
                f"{path.stem[:33]:<34}{method:<14}"
                + "".join(f"{row['gap_orientation_deg'][g]:>11.2f}" for g in lengths)
                + f"{row['gap_position_mm']:>10.0f}{row['outside_orientation_deg']:>10.2f}"
                + f"{row['outside_position_mm']:>11.2f}"
                + f"{row['resets']:>8}"
            )
        curves[(path.stem, "gaps")] = gaps
    print(
        "reference, IMU only over whole trials (authors, all 39 trials): "
        + ", ".join(f"{k} {v:.2f}°" for k, v in REFERENCE.items())
    )
    png = out_dir / png_name
    _plot(png, curves, [p.stem for p in files])
    print(f"plot: {png}")
    return {
        "citation": CITATION,
        "filter": filter_changes,
        "gap_lengths_s": list(lengths),
        "rows": rows,
        "reference_deg": REFERENCE,
        "png": str(png),
    }


def _plot(path: Path, curves: dict, trials: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"markers": "tab:orange", "gyro": "tab:green", "full": "tab:blue", "full sync": "tab:purple"}
    fig, axes = plt.subplots(len(trials), 1, figsize=(10, 2.6 * len(trials)), squeeze=False)
    for ax, trial in zip(axes[:, 0], trials, strict=True):
        for variant in colors:
            t, angle = curves[(trial, variant)]
            ax.plot(t, angle, color=colors[variant], lw=0.8, label=variant)
        for _, s, e in curves[(trial, "gaps")]:
            ax.axvspan(s, e, color="grey", alpha=0.2, lw=0)
        ax.set_yscale("log")
        ax.set_ylim(1e-2, 200)
        ax.set_ylabel("orientation error °")
        ax.set_title(trial, fontsize=9)
    axes[-1, 0].set_xlabel("time (s); grey: marker gaps")
    axes[0, 0].legend(fontsize=7, loc="upper left")
    fig.suptitle("4. BROAD (Laidig et al. 2021, CC BY 4.0): orientation error vs optical truth")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
