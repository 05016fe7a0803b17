"""Accuracy experiments on simulated full-body sessions (exact ground truth).

1. :func:`all_visible`: every marker visible, 1 mm and 3 mm marker noise.
2. :func:`occlusion`: gaps of one segment's markers (left forearm, right shank) and of half
   of all markers, 0.5 to 5 s; errors inside the gap on the gapped segment's coordinates
   (half: every joint).
3. :func:`minimal_markers`: the full variant on the pelvis markers plus one marker per other
   segment, against the full marker set.

Methods: ``pipeline`` (IK + 6 Hz zero-lag Butterworth + central differences + RNEA, see
:mod:`.baselines`), ``biorbd`` (biorbd's ``KalmanReconsMarkers`` on the equivalent bioMod,
default ``KalmanParam``), and our EKF variants ``markers``, ``gyro``, ``full`` through the
node's Pipeline with its default tuning (marker std raised to the simulated noise when
larger), gyro biases known (``session.gyro_biases``; calibration is benchmarked elsewhere).
Every method is scored on the same marker stamps; RMS over the joint coordinates (root
excluded), in deg, deg/s, deg/s² and N·m.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from biomech_ekf.bench.baselines import ekf_series, marker_array, standard_pipeline
from biomech_ekf.bench.biorbd_baseline import BiorbdModel, BiorbdUnavailable, biorbd_kalman, load_biorbd_model
from biomech_ekf.estimation.ekf import FilterConfig
from biomech_ekf.evaluation import QUANTITIES, TimeSeries, score
from biomech_ekf.measurements import MarkerFrame
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.parameters import default_model_file
from biomech_ekf.simulation.session import SimulatedSession, SimulationConfig, simulate_session

METHODS = ("pipeline", "biorbd", "markers", "gyro", "full")
UNITS = {"position": "angle °", "velocity": "vel °/s", "acceleration": "acc °/s²", "effort": "torque N·m"}
COLORS = {
    "pipeline": "tab:red",
    "biorbd": "tab:purple",
    "markers": "tab:orange",
    "gyro": "tab:green",
    "full": "tab:blue",
}


@dataclass
class Context:
    """What every experiment shares: the model, biorbd (or why not), output dir, mode."""

    quick: bool
    out_dir: Path
    model: BodyModel
    biorbd: BiorbdModel | None
    biorbd_reason: str = ""
    seed: int = 1
    timings: dict[str, float] = field(default_factory=dict)

    @classmethod
    def create(cls, quick: bool, out_dir: Path, model_path: Path | None = None) -> Context:
        model = BodyModel.load(model_path or default_model_file())
        out_dir.mkdir(parents=True, exist_ok=True)
        loaded: BiorbdModel | None
        try:
            biorbd_model = load_biorbd_model(model)
            reason = f"bioMod checked: markers within {biorbd_model.max_marker_error_m:.1e} m of ours at 5 random poses"
            loaded = biorbd_model
        except BiorbdUnavailable as exc:
            loaded, reason = None, f"biorbd baseline skipped: {exc}"
        print(reason)
        return cls(quick, out_dir, model, loaded, reason)

    @property
    def methods(self) -> tuple[str, ...]:
        return tuple(m for m in METHODS if m != "biorbd" or self.biorbd is not None)


def run_method(
    ctx: Context,
    method: str,
    session: SimulatedSession,
    model: BodyModel | None = None,
    marker_noise_m: float = 0.001,
) -> TimeSeries:
    """One method on one session (``model``: e.g. a reduced marker set)."""
    model = model or ctx.model
    frames = session.marker_frames
    started = time.perf_counter()
    if method == "pipeline":
        series = standard_pipeline(model, frames)
    elif method == "biorbd":
        if ctx.biorbd is None:
            raise BiorbdUnavailable(ctx.biorbd_reason)
        loaded = ctx.biorbd if model is ctx.model else load_biorbd_model(model)
        times, markers = marker_array(model, frames)
        series, _ = biorbd_kalman(loaded, times, markers, session.config.marker_rate_hz)
    else:
        filter_config = FilterConfig(marker_std_m=max(FilterConfig().marker_std_m, marker_noise_m))
        series, _ = ekf_series(
            model,
            frames,
            session.imu_samples,
            Variant(method),
            session.gyro_biases,
            PipelineConfig(filter=filter_config),
        )
    ctx.timings[method] = ctx.timings.get(method, 0.0) + time.perf_counter() - started
    return series


def rms_row(
    series: TimeSeries, truth: TimeSeries, model: BodyModel, mask_fn, coordinates: list[int] | None = None
) -> dict:
    """Overall joint RMS of each quantity on the samples ``mask_fn(times)`` selects."""
    names = model.coordinate_names if coordinates is None else tuple(model.coordinate_names[i] for i in coordinates)
    index = [model.coordinate_index(n) for n in names]
    kinds = tuple(model.coordinate_kinds[i] for i in index)
    groups = tuple(model.coordinate_groups[i] for i in index)
    result = score(series.columns(names), truth, kinds, groups, mask=mask_fn(series.times_s))
    return {q: result.overall(q) for q in QUANTITIES} | {"samples": result.samples}


def _format_row(label: str, row: dict, width: int) -> str:
    return f"{label:<{width}}" + "".join(
        f"{row[q]:>12.2f}" if q != "acceleration" else f"{row[q]:>12.1f}" for q in QUANTITIES
    )


def _header(first: str, width: int) -> str:
    text = f"{first:<{width}}" + "".join(f"{UNITS[q]:>12}" for q in QUANTITIES)
    return text + "\n" + "-" * len(text)


def _simulate(ctx: Context, duration_s: float, **kwargs) -> SimulatedSession:
    config = SimulationConfig(duration_s=duration_s, seed=ctx.seed, include_cluster_markers=False, **kwargs)
    return simulate_session(ctx.model, config)


# ---------------------------------------------------------------------- 1. all visible
def all_visible(ctx: Context) -> dict:
    """Experiment 1: all markers visible, 1 mm and 3 mm noise."""
    duration = 6.0 if ctx.quick else 12.0
    noises = (0.001,) if ctx.quick else (0.001, 0.003)
    print(f"\n## 1. All markers visible ({duration:.0f} s full-body gait, scored {0.5:.1f} s from each end)")
    print(_header("noise  method", 18))
    rows = []
    for noise in noises:
        session = _simulate(ctx, duration, marker_noise_m=noise, dropout_probability=0.0)
        truth = session.truth_series()

        def mask(t: np.ndarray, d: float = duration) -> np.ndarray:
            return (t >= 0.5) & (t <= d - 0.5)

        for method in ctx.methods:
            series = run_method(ctx, method, session, marker_noise_m=noise)
            row = rms_row(series, truth, ctx.model, mask) | {"noise_mm": noise * 1000, "method": method}
            rows.append(row)
            print(_format_row(f"{noise * 1000:.0f} mm   {method}", row, 18))
    png = ctx.out_dir / "bench_all_visible.png"
    _bars(png, rows, "noise_mm", "mm noise", "1. all markers visible: RMS error (joints), log scale")
    print(f"plot: {png}")
    return {"duration_s": duration, "rows": rows, "png": str(png)}


# ---------------------------------------------------------------------- 2. occlusion
def occlusion(ctx: Context) -> dict:
    """Experiment 2: errors inside gaps of one segment's or half of the markers."""
    if ctx.quick:
        conditions = [("l_forearm", 1.0), ("half", 1.0)]
    else:
        conditions = [
            (target, length) for target in ("l_forearm", "r_shank", "half") for length in (0.5, 1.0, 2.0, 5.0)
        ]
    start = 5.0
    print(
        f"\n## 2. Occlusion: errors inside the gap (gap from {start:.0f} s; segment gaps: that segment's "
        "joint coordinates; half: all joints)"
    )
    print(_header("target     gap  method", 24))
    rows = []
    for target, length in conditions:
        duration = start + length + (2.0 if ctx.quick else 3.0)
        session = _simulate(ctx, duration, gaps=((target, start, length),))
        truth = session.truth_series()
        coordinates = None if target == "half" else ctx.model.segment_coordinates(target)

        def mask(t: np.ndarray, s: float = start, e: float = start + length) -> np.ndarray:
            return (t >= s) & (t < e)

        for method in ctx.methods:
            series = run_method(ctx, method, session)
            row = rms_row(series, truth, ctx.model, mask, coordinates) | {
                "target": target,
                "gap_s": length,
                "method": method,
            }
            rows.append(row)
            print(_format_row(f"{target:<10}{length:>4.1f}  {method}", row, 24))
    png = ctx.out_dir / "bench_occlusion.png"
    _occlusion_plot(png, rows, ctx.methods)
    print(f"plot: {png}")
    return {"gap_start_s": start, "rows": rows, "png": str(png)}


# ---------------------------------------------------------------------- 3. minimal marker set
def minimal_marker_labels(model: BodyModel) -> list[str]:
    """The pelvis (root segment) markers plus, on every other segment, its marker farthest
    from the segment's joint (the most leverage on its rotations)."""
    pm = model.pin_model
    root = min(model.segments, key=lambda name: pm.frames[model.segments[name]].parentJoint)
    labels = [m.label for m in model.placed_markers() if m.segment == root]
    for segment, frame_id in model.segments.items():
        if segment == root:
            continue
        frame = pm.frames[frame_id]
        on = [m for m in model.placed_markers() if m.segment == segment]
        if on:
            far = max(on, key=lambda m: float(np.linalg.norm(frame.placement.act(np.asarray(m.position_m)))))
            labels.append(far.label)
    return labels


def reduce_frames(frames: list[MarkerFrame], labels: list[str], from_s: float) -> list[MarkerFrame]:
    """The frames with only ``labels`` from ``from_s`` on (every marker before: the static trial)."""
    keep = set(labels)
    out = []
    for frame in frames:
        if frame.stamp_s < from_s:
            out.append(frame)
            continue
        rows = [i for i, label in enumerate(frame.labels) if label in keep]
        positions = np.asarray(frame.positions_m, dtype=float).reshape(-1, 3)[rows]
        out.append(dataclasses.replace(frame, labels=tuple(frame.labels[i] for i in rows), positions_m=positions))
    return out


def minimal_markers(ctx: Context) -> dict:
    """Experiment 3: the minimal marker set (after a 1 s static trial with all markers) vs all markers."""
    duration = 6.0 if ctx.quick else 12.0
    static_s = 1.0
    labels = minimal_marker_labels(ctx.model)
    session = _simulate(ctx, duration)
    minimal = dataclasses.replace(session, marker_frames=reduce_frames(session.marker_frames, labels, static_s))
    truth = session.truth_series()
    print(
        f"\n## 3. Minimal marker set: {len(labels)} of {len(ctx.model.placed_markers())} markers (pelvis + the "
        f"farthest marker of every other segment) after a {static_s:.0f} s static trial with all; {duration:.0f} s, "
        "1 % random dropouts; scored after the static trial"
    )
    print(_header("marker set  method", 22))

    def mask(t: np.ndarray) -> np.ndarray:
        return (t >= static_s + 0.5) & (t <= duration - 0.5)

    rows = []
    if ctx.quick:
        runs = [
            ("all", "full"),
            ("all", "pipeline"),
            ("minimal", "full"),
            ("minimal", "markers"),
            ("minimal", "pipeline"),
        ]
    else:
        runs = [(name, method) for name in ("all", "minimal") for method in ctx.methods]
    for set_name, method in runs:
        try:
            series = run_method(ctx, method, session if set_name == "all" else minimal)
        except RuntimeError as exc:
            print(f"{set_name:<12}{method}: {exc}")
            rows.append({"markers": set_name, "method": method, "error": str(exc)})
            continue
        row = rms_row(series, truth, ctx.model, mask) | {"markers": set_name, "method": method}
        rows.append(row)
        print(_format_row(f"{set_name:<12}{method}", row, 22))
    print(f"(minimal set: {', '.join(labels)})")
    return {"labels": labels, "static_s": static_s, "rows": rows}


# ---------------------------------------------------------------------- plots
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _bars(path: Path, rows: list[dict], key: str, key_label: str, title: str) -> None:
    plt = _pyplot()
    conditions = sorted({r[key] for r in rows})
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, axes = plt.subplots(1, len(QUANTITIES), figsize=(12, 3.2))
    width = 0.8 / len(methods)
    for ax, quantity in zip(axes, QUANTITIES, strict=True):
        for m, method in enumerate(methods):
            values = [next(r[quantity] for r in rows if r[key] == c and r["method"] == method) for c in conditions]
            ax.bar(np.arange(len(conditions)) + m * width, values, width, label=method, color=COLORS[method])
        ax.set_xticks(np.arange(len(conditions)) + 0.4 - width / 2)
        ax.set_xticklabels([f"{c:g} {key_label}" for c in conditions])
        ax.set_yscale("log")
        ax.set_title(UNITS[quantity])
    axes[0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _occlusion_plot(path: Path, rows: list[dict], methods: tuple[str, ...]) -> None:
    plt = _pyplot()
    targets = list(dict.fromkeys(r["target"] for r in rows))
    fig, axes = plt.subplots(2, len(targets), figsize=(4 * len(targets), 6), squeeze=False)
    for col, target in enumerate(targets):
        for row, quantity in enumerate(("position", "acceleration")):
            ax = axes[row, col]
            for method in methods:
                chosen = [r for r in rows if r["target"] == target and r["method"] == method]
                ax.plot(
                    [r["gap_s"] for r in chosen],
                    [r[quantity] for r in chosen],
                    "o-",
                    label=method,
                    color=COLORS[method],
                )
            ax.set_yscale("log")
            ax.set_xlabel("gap (s)")
            ax.set_ylabel(f"RMS in gap, {UNITS[quantity]}")
            if row == 0:
                ax.set_title(target)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("2. occlusion: error inside the gap")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
