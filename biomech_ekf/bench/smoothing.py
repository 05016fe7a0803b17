"""Smoothing benchmarks (issue 10): the RTS smoother over the pipeline's pass against the standard
offline pipeline and the causal variants.

Rows: ``pipeline`` (IK + 6 Hz zero-lag Butterworth + differences + RNEA, :mod:`.baselines`), the
causal variants ``markers`` / ``gyro`` / ``full`` (the node's Pipeline, default tuning, marker std
raised to the simulated noise when larger), ``lag50 markers`` (``smoothing.lag_s`` = 0.05: the
live fixed-lag smoother on the default markers-only filter), and ``smoothed markers`` / ``gyro`` /
``full`` (``replay --smooth``: the fixed-interval smoother over a pass with the smoothing prior,
:class:`~biomech_ekf.pipeline.smoothing.SmoothingConfig` defaults: a gap longer than
``long_gap_s`` re-filtered with a short stationary memory, a segment without its markers with
adaptive process noise up to ``unseen_process_noise_max``).

1. :func:`all_visible`: simulated full-body gait, every marker visible, 1 and 3 mm noise.
2. :func:`gaps`: one segment's markers gone for 0.5–5 s; errors inside the gap on that segment's
   joint coordinates.
3. :func:`broad_gaps`: BROAD trials 02 and 15 (real IMU data, virtual markers with gaps of 1–10 s;
   :mod:`.broad`), causal vs smoothed, the BROAD filter as its own smoothing prior (hand-held box:
   the gait prior does not apply); skipped when the data is absent.

``cover q/q̇/τ``: the share of samples (joint coordinates; in a gap, the gap's) whose truth lies
within ±2 std of the smoothed estimate (``joint_state_std``); 95 % for a consistent std. A plot of
one gap (``bench_smoothing_gap.png``): the left elbow through a 2 s forearm gap.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from biomech_ekf.bench import broad
from biomech_ekf.bench.baselines import ekf_series, push_in_stamp_order, standard_pipeline
from biomech_ekf.bench.experiments import UNITS, rms_row
from biomech_ekf.bench.results import write_json
from biomech_ekf.estimation.ekf import FilterConfig
from biomech_ekf.evaluation import QUANTITIES, TimeSeries, series_from_estimates
from biomech_ekf.measurements import Estimate
from biomech_ekf.model.body_model import GROUP_JOINT, BodyModel
from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant
from biomech_ekf.pipeline.parameters import default_model_file
from biomech_ekf.pipeline.smoothing import (
    FixedIntervalSmoother,
    SmoothingConfig,
    SmoothingStats,
    smoothing_pipeline_config,
)
from biomech_ekf.simulation.session import SimulatedSession, SimulationConfig, simulate_session

LAG_S = 0.05
COLORS = {
    "pipeline": "tab:red",
    "markers": "tab:orange",
    "lag50 markers": "tab:olive",
    "smoothed markers": "tab:brown",
    "full": "tab:blue",
    "smoothed full": "tab:cyan",
}


def smoothed_run(
    model: BodyModel,
    frames,
    imu_samples,
    variant: Variant,
    gyro_bias: dict[str, np.ndarray] | None,
    config: PipelineConfig,
    smoothing: SmoothingConfig | None = SmoothingConfig(),  # noqa: B008
) -> tuple[list[Estimate], SmoothingStats, float, float]:
    """``replay --smooth`` on measurements pushed in stamp order: (smoothed estimates, stats,
    forward pass s, backward pass s). ``smoothing`` None: the pass with ``config``'s own filter."""
    config = dataclasses.replace(config, variant=variant)
    if smoothing is not None:
        config = smoothing_pipeline_config(config, model, smoothing)
    pipeline = Pipeline(model, config, gyro_bias if variant is not Variant.MARKERS else None)
    smoother = FixedIntervalSmoother(pipeline)
    started = time.perf_counter()
    push_in_stamp_order(pipeline, frames, imu_samples)
    forward = time.perf_counter() - started
    smoothed = smoother.smoothed()
    return smoothed, smoother.stats, forward, time.perf_counter() - started - forward


def coverage(estimates: list[Estimate], truth: TimeSeries, mask: np.ndarray, columns: list[int]) -> dict:
    """Share of (sample, coordinate) within ±2 std, for q, q̇ and τ."""
    series = series_from_estimates(estimates)
    index = np.clip(np.searchsorted(truth.times_s, series.times_s - 1e-9), 0, truth.times_s.size - 1)
    out = {}
    for quantity, std_name in (("position", "position_std"), ("velocity", "velocity_std"), ("effort", "effort_std")):
        std = np.array([getattr(e, std_name) for e in estimates])
        error = np.abs(getattr(series, quantity) - getattr(truth, quantity)[index])
        if quantity == "position":
            error = np.minimum(error, np.abs(error - 2 * np.pi))
        out[quantity] = float(np.mean(error[mask][:, columns] <= 2.0 * std[mask][:, columns]))
    return out


def _joints(model: BodyModel) -> list[int]:
    return [
        i
        for i, (g, k) in enumerate(zip(model.coordinate_groups, model.coordinate_kinds, strict=True))
        if g == GROUP_JOINT and k != "prismatic"
    ]


#: Suffix of a method run with the IMU noise as the messages send it (no floors above it).
AS_SENT = ", IMU std as sent"


def _methods(quick: bool) -> list[str]:
    if quick:
        return ["pipeline", "markers", "full", "lag50 markers", "smoothed markers", "smoothed full"]
    return [
        "pipeline",
        "markers",
        "gyro",
        "full",
        "lag50 markers",
        "smoothed markers",
        "smoothed gyro",
        "smoothed full",
        f"smoothed gyro{AS_SENT}",
        f"smoothed full{AS_SENT}",
    ]


def _run(model: BodyModel, method: str, session: SimulatedSession, noise_m: float) -> tuple[TimeSeries, dict]:
    """One method: its series and, for a smoothed one, its estimates and costs. A method ending
    in :data:`AS_SENT` runs with the IMU noise floors at the simulated sensors' noise (what the
    messages' covariances say), instead of the default floors."""
    if method == "pipeline":
        return standard_pipeline(model, session.marker_frames), {}
    config = PipelineConfig(filter=FilterConfig(marker_std_m=max(FilterConfig().marker_std_m, noise_m)))
    if method.endswith(AS_SENT):
        method = method.removesuffix(AS_SENT)
        config.filter = dataclasses.replace(
            config.filter,
            gyro_std_rad_s=session.config.gyro_noise_rad_s,
            accel_std_m_s2=session.config.accel_noise_m_s2,
        )
    if method.startswith("lag50 "):
        config.smoothing_lag_s = LAG_S
        series, _ = ekf_series(
            model, session.marker_frames, session.imu_samples, Variant(method.split()[1]), session.gyro_biases, config
        )
        return series, {}
    if method.startswith("smoothed "):
        estimates, stats, forward, backward = smoothed_run(
            model, session.marker_frames, session.imu_samples, Variant(method.split()[1]), session.gyro_biases, config
        )
        return series_from_estimates(estimates), {
            "estimates": estimates,
            "stats": stats,
            "forward_s": forward,
            "backward_s": backward,
        }
    series, _ = ekf_series(
        model, session.marker_frames, session.imu_samples, Variant(method), session.gyro_biases, config
    )
    return series, {}


def _format(label: str, row: dict, width: int) -> str:
    text = f"{label:<{width}}" + "".join(
        f"{row[q]:>12.2f}" if q != "acceleration" else f"{row[q]:>12.1f}" for q in QUANTITIES
    )
    if "cover" in row:
        c = row["cover"]
        text += f"   {100 * c['position']:>3.0f}/{100 * c['velocity']:>3.0f}/{100 * c['effort']:>3.0f} %"
    return text


def _header(first: str, width: int) -> str:
    text = f"{first:<{width}}" + "".join(f"{UNITS[q]:>12}" for q in QUANTITIES) + "   cover q/q̇/τ"
    return text + "\n" + "-" * len(text)


def _cost(extra: dict, recorded_s: float) -> dict:
    stats: SmoothingStats = extra["stats"]
    minutes = recorded_s / 60.0
    return {
        "state_mb_per_min": (stats.log_bytes + stats.checkpoint_bytes) / 1e6 / minutes,
        "segment_mb": stats.peak_segment_bytes / 1e6,
        "time_overhead": extra["backward_s"] / extra["forward_s"],
        "forward_s": extra["forward_s"],
        "backward_s": extra["backward_s"],
    }


# ---------------------------------------------------------------------- 1. all visible
def all_visible(model: BodyModel, quick: bool, seed: int = 1) -> dict:
    duration = 6.0 if quick else 12.0
    noises = (0.001,) if quick else (0.001, 0.003)
    print(f"\n## S1. Smoothing, all markers visible ({duration:.0f} s full-body gait, scored 0.5 s from each end)")
    width = 40
    print(_header("noise  method", width))
    rows = []
    for noise in noises:
        session = simulate_session(
            model,
            SimulationConfig(
                duration_s=duration,
                seed=seed,
                marker_noise_m=noise,
                dropout_probability=0.0,
                include_cluster_markers=False,
            ),
        )
        truth = session.truth_series()

        def mask(t: np.ndarray, d: float = duration) -> np.ndarray:
            return (t >= 0.5) & (t <= d - 0.5)

        for method in _methods(quick):
            series, extra = _run(model, method, session, noise)
            row = rms_row(series, truth, model, mask) | {"noise_mm": noise * 1000, "method": method}
            if extra:
                row["cover"] = coverage(extra["estimates"], truth, mask(series.times_s), _joints(model))
                row["cost"] = _cost(extra, duration)
            rows.append(row)
            print(_format(f"{noise * 1000:.0f} mm   {method}", row, width), flush=True)
    return {"duration_s": duration, "rows": rows}


# ---------------------------------------------------------------------- 1b. what the std is made of
def error_decomposition(
    model: BodyModel, seed: int = 1, noise_m: float = 0.001, duration_s: float = 12.0, motion_style: str = "auto"
) -> dict:
    """The smoothed error split into the smoother's *bias* (the same session without marker noise:
    every random stream of the simulation is independent, so the motion is the same) and its
    *noise response* (noisy − noise-free estimate), each as a share of the variance the smoother
    reports (``std²``), per joint coordinate, for q, q̇ and τ; all markers visible.

    Both passes use the simulated noise as marker std, no marker-noise matching
    (``marker_noise_gain`` 0) and no adaptive process noise (``adaptive_process_noise_without_imu``
    off: the two sessions would adapt apart): one linear(ised) smoother with the right ``R``. For a white-jerk
    prior ``q/ω⁶`` and a truth with no content near the smoother's bandwidth ``(q/r)^⅙`` the
    noise response is ``∫ r H² ω²ᵏ / ∫ r H ω²ᵏ`` of the posterior variance (``H = 1 / (1 + u⁶)``):
    5/6 for z, 1/2 for ż, 1/6 for z̈; the rest of the posterior is the prior's claim of jerk
    content above the bandwidth. The τ std, which leaves the observed coordinates' jerk out
    (``smoothing.torque_std_observed_jerk`` false), is the noise response alone: 1 (1/6 with it,
    as for z̈, which the mass matrix ties τ to).
    """
    sessions = [
        simulate_session(
            model,
            SimulationConfig(
                duration_s=duration_s,
                seed=seed,
                marker_noise_m=noise,
                dropout_probability=0.0,
                include_cluster_markers=False,
                motion_style=motion_style,
            ),
        )
        for noise in (noise_m, 0.0)
    ]
    config = PipelineConfig(filter=FilterConfig(marker_std_m=noise_m, marker_noise_gain=0.0))
    linear = SmoothingConfig(adaptive_process_noise_without_imu=False)
    (noisy, _, _, _), (clean, _, _, _) = (
        smoothed_run(model, s.marker_frames, s.imu_samples, Variant.MARKERS, None, config, linear) for s in sessions
    )
    truth = sessions[0].truth_series()
    a, b = series_from_estimates(noisy), series_from_estimates(clean)
    index = np.clip(np.searchsorted(truth.times_s, a.times_s - 1e-9), 0, truth.times_s.size - 1)
    mask = (a.times_s >= 0.5) & (a.times_s <= duration_s - 0.5)
    columns = _joints(model)
    out: dict[str, Any] = {"cover": coverage(noisy, truth, mask, columns)}
    for quantity, std_name in (("position", "position_std"), ("velocity", "velocity_std"), ("effort", "effort_std")):
        variance = np.mean(np.array([getattr(e, std_name) for e in noisy])[mask][:, columns] ** 2, axis=0)
        bias = (getattr(b, quantity) - getattr(truth, quantity)[index])[mask][:, columns]
        response = (getattr(a, quantity) - getattr(b, quantity))[mask][:, columns]
        out[quantity] = {
            "bias": np.mean(bias**2, axis=0) / variance,
            "noise": np.mean(response**2, axis=0) / variance,
        }
    return out


def run_decomposition(model: BodyModel, cases: list[tuple[str, int, float]]) -> list[dict]:
    """:func:`error_decomposition` of each ``(motion style, seed, noise m)``: one line each with the
    median over joint coordinates (and the largest bias share) of q, q̇ and τ."""
    print(
        "\n## S1b. What the smoothed std is made of (12 s, all markers visible; median over joint coordinates "
        "of bias² / std² and noise response² / std²; 5/6, 1/2 of std² for q, q̇ under a white-jerk prior over a "
        "truth with no content at the smoother's bandwidth, and 1 for τ, whose std leaves the observed jerk out)"
    )
    header = f"{'case':<18}" + "".join(f"{q + ' bias/noise (max bias)':>30}" for q in ("q", "q̇", "τ"))
    header += "   cover q/q̇/τ"
    print(header + "\n" + "-" * len(header))
    rows = []
    for style, seed, noise in cases:
        result = error_decomposition(model, seed, noise, 12.0, style)
        text = f"{style} {seed} {noise * 1000:.0f} mm".ljust(18)
        for quantity in ("position", "velocity", "effort"):
            part = result[quantity]
            text += f"{np.median(part['bias']):>13.3f} /{np.median(part['noise']):>6.3f} ({np.max(part['bias']):>5.2f})"
        c = result["cover"]
        text += f"   {100 * c['position']:>3.0f}/{100 * c['velocity']:>3.0f}/{100 * c['effort']:>3.0f} %"
        print(text, flush=True)
        rows.append({"style": style, "seed": seed, "noise_m": noise} | result)
    return rows


# ---------------------------------------------------------------------- 2. gaps
def gaps(model: BodyModel, quick: bool, out_dir: Path, seed: int = 1) -> dict:
    if quick:
        conditions = [("l_forearm", 1.0), ("r_shank", 2.0)]
    else:
        conditions = [(target, length) for target in ("l_forearm", "r_shank") for length in (0.5, 1.0, 2.0, 5.0)]
    start = 5.0
    print(
        f"\n## S2. Smoothing through segment gaps (gap from {start:.0f} s; errors inside the gap on the "
        "segment's joint coordinates; cover: inside the gap)"
    )
    width = 48
    print(_header("target     gap  method", width))
    rows = []
    plotted = None
    for target, length in conditions:
        duration = start + length + 3.0
        session = simulate_session(
            model,
            SimulationConfig(
                duration_s=duration, seed=seed, include_cluster_markers=False, gaps=((target, start, length),)
            ),
        )
        truth = session.truth_series()
        columns = model.segment_coordinates(target)

        def mask(t: np.ndarray, s: float = start, e: float = start + length) -> np.ndarray:
            return (t >= s) & (t < e)

        curves: dict[str, Any] = {}
        for method in _methods(quick):
            if method.startswith(("gyro", "smoothed gyro")):
                continue
            series, extra = _run(model, method, session, 0.001)
            row = rms_row(series, truth, model, mask, columns) | {"target": target, "gap_s": length, "method": method}
            if extra:
                row["cover"] = coverage(extra["estimates"], truth, mask(series.times_s), columns)
                curves[method + " std"] = np.array([e.position_std for e in extra["estimates"]])
            rows.append(row)
            curves[method] = series
            print(_format(f"{target:<10}{length:>4.1f}  {method}", row, width), flush=True)
        if target == "l_forearm" and (plotted is None or abs(length - 2.0) < abs(plotted[1] - 2.0)):
            plotted = (target, length, curves, truth, start)
    png = out_dir / "bench_smoothing_gap.png"
    if plotted is not None:
        _gap_plot(png, model, *plotted)
        print(f"plot: {png}")
    return {"gap_start_s": start, "rows": rows, "png": str(png)}


def _gap_plot(
    path: Path, model: BodyModel, target: str, length: float, curves: dict, truth: TimeSeries, start: float
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    j = (
        model.coordinate_index("l_elbow_flexion")
        if "l_elbow_flexion" in model.coordinate_names
        else model.segment_coordinates(target)[0]
    )
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    window = (truth.times_s > start - 1.0) & (truth.times_s < start + length + 1.0)
    for ax, quantity, unit in ((axes[0], "position", "angle °"), (axes[1], "acceleration", "acc °/s²")):
        ax.plot(truth.times_s[window], np.degrees(getattr(truth, quantity)[window, j]), "k", lw=1.5, label="truth")
        for method in ("pipeline", "markers", "smoothed markers"):
            series = curves.get(method)
            if series is None:
                continue
            w = (series.times_s > start - 1.0) & (series.times_s < start + length + 1.0)
            ax.plot(
                series.times_s[w], np.degrees(getattr(series, quantity)[w, j]), color=COLORS[method], lw=1, label=method
            )
            if quantity == "position" and method + " std" in curves:
                std = curves[method + " std"][w, j]
                value = getattr(series, quantity)[w, j]
                ax.fill_between(
                    series.times_s[w],
                    np.degrees(value - 2 * std),
                    np.degrees(value + 2 * std),
                    color=COLORS[method],
                    alpha=0.2,
                    lw=0,
                    label="smoothed ± 2 std",
                )
        ax.axvspan(start, start + length, color="grey", alpha=0.15, lw=0)
        ax.set_ylabel(unit)
    axes[0].set_title(f"{model.coordinate_names[j]} through a {length:g} s {target} marker gap (grey)")
    axes[0].legend(fontsize=7, loc="upper left")
    axes[1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


# ---------------------------------------------------------------------- 3. BROAD
#: Variants of the BROAD table, each causal and smoothed, with the stamps as recorded and synced.
SYNCED = (Variant.GYRO, Variant.FULL)


def broad_gaps(quick: bool, broad_dir: Path | None = None) -> dict:
    """S3: causal and smoothed gyro / full on BROAD 02 and 15 through 1–10 s gaps, with the IMU
    stamps as recorded and with the IMU's clock offset estimated (``sync``, :func:`.broad.clock_synced`)."""
    directory = Path(broad_dir) if broad_dir else broad.default_broad_dir()
    files = [
        f for f in (sorted(directory.glob("*.mat")) if directory.is_dir() else []) if f.stem.startswith(("02", "15"))
    ]
    print(f"\n## S3. Smoothing on BROAD (real IMU data, {broad.CITATION})")
    if not files:
        reason = f"BROAD trials 02 / 15 not found in {directory}: skipped"
        print(reason)
        return {"skipped": reason}
    lengths = (2.0, 10.0) if quick else broad.GAP_LENGTHS_S
    spacing = 6.0 if quick else broad.GAP_SPACING_S
    kept_s = max(38.0, len(lengths) * spacing + sum(lengths) + 2.0)
    model = broad.broad_model()
    header = f"{'trial':<34}{'method':<21}" + "".join(f"{f'{g:g} s gap °':>11}" for g in lengths)
    header += f"{'gaps mm':>10}{'no-gap °':>10}{'resets':>8}"
    print(
        f"filter: {broad.BROAD_FILTER} (module .broad); smoothed: the same filter's pass; gaps "
        f"{', '.join(f'{g:g}' for g in lengths)} s, {spacing:g} s apart"
    )
    print(header)
    print("-" * len(header))
    rows = []
    for path in files:
        trial = broad.load_trial(path)
        bias = broad.still_gyro_bias(trial)
        if quick:
            first = int(np.flatnonzero(trial["movement"] > 0)[0])
            keep = slice(max(first - int(2 * trial["rate"]), 0), first + int(kept_s * trial["rate"]))
            trial = {k: (v[keep] if isinstance(v, np.ndarray) and v.ndim else v) for k, v in trial.items()}
        n = trial["imu_gyr"].shape[0]
        times = np.arange(n) / trial["rate"]
        schedule = broad.gap_schedule(times, trial["movement"], lengths, spacing)
        frames, imus, t_m, rot_m, pos_m = broad.trial_measurements(trial, model, schedule)
        movement_m = trial["movement"][np.arange(0, n, broad.MARKER_EVERY)] > 0
        synced, offset = broad.clock_synced(model, frames, imus, bias, trial, schedule)
        print(f"{path.stem[:33]:<34}sync: the IMU clock offset {offset.offset_s * 1000:+.2f} ms (module .broad)")
        for variant, run_model, suffix in [(v, m, x) for m, x in ((model, ""), (synced, " sync")) for v in SYNCED]:
            config = PipelineConfig(filter=FilterConfig(**broad.BROAD_FILTER))
            causal, pipeline = ekf_series(run_model, frames, imus, variant, {"imu": bias}, dataclasses.replace(config))
            smoothed, stats, forward, backward = smoothed_run(
                run_model, frames, imus, variant, {"imu": bias}, dataclasses.replace(config), smoothing=None
            )
            for name, series, resets in (
                (variant.value + suffix, causal, pipeline.stats.resets),
                (f"smoothed {variant.value}{suffix}", series_from_estimates(smoothed), None),
            ):
                at = np.clip(np.searchsorted(t_m, series.times_s), 0, len(t_m) - 1)
                angle, distance = broad.pose_errors(model, series, rot_m[at], pos_m[at])
                in_gap = {g: np.zeros(len(at), dtype=bool) for g in lengths}
                for length, s, e in schedule:
                    in_gap[length] |= (series.times_s >= s) & (series.times_s < e)
                any_gap = np.any(list(in_gap.values()), axis=0)
                row: dict[str, Any] = {
                    "trial": path.stem,
                    "method": name,
                    "gap_orientation_deg": {g: broad._rms(angle[in_gap[g]]) for g in lengths},
                    "gap_position_mm": broad._rms(distance[any_gap]),
                    "outside_orientation_deg": broad._rms(angle[movement_m[at] & ~any_gap]),
                }
                if resets is None:
                    row["cost"] = {
                        "state_mb_per_min": (stats.log_bytes + stats.checkpoint_bytes)
                        / 1e6
                        / (stats.recorded_s / 60.0),
                        "segment_mb": stats.peak_segment_bytes / 1e6,
                        "time_overhead": backward / forward,
                    }
                rows.append(row)
                print(
                    f"{path.stem[:33]:<34}{name:<21}"
                    + "".join(f"{row['gap_orientation_deg'][g]:>11.2f}" for g in lengths)
                    + f"{row['gap_position_mm']:>10.0f}{row['outside_orientation_deg']:>10.2f}"
                    + f"{'' if resets is None else resets:>8}",
                    flush=True,
                )
    return {"gap_lengths_s": list(lengths), "rows": rows}


def run_smoothing(quick: bool, out_dir: Path, broad_dir: Path | None = None, model_path: Path | None = None) -> dict:
    """Every smoothing table (``biomech-ekf bench``; alone: ``python -m biomech_ekf.bench.smoothing``)."""
    model = BodyModel.load(model_path or default_model_file())
    out_dir.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {"lag_s": LAG_S, "smoothing": dataclasses.asdict(SmoothingConfig())}
    results["all_visible"] = all_visible(model, quick)
    results["gaps"] = gaps(model, quick, out_dir)
    results["broad"] = broad_gaps(quick, broad_dir)
    costs = [r["cost"] for r in results["all_visible"]["rows"] if "cost" in r]
    if costs:
        for r in results["all_visible"]["rows"]:
            if "cost" in r:
                c = r["cost"]
                print(
                    f"cost of {r['method']} ({r['noise_mm']:.0f} mm): state {c['state_mb_per_min']:.1f} MB per minute "
                    f"+ one segment {c['segment_mb']:.0f} MB; backward pass {c['time_overhead']:.2f}× the forward pass"
                )
    return results


if __name__ == "__main__":
    import argparse

    from biomech_ekf.runtime import limit_blas_threads

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", default="bench_results")
    parser.add_argument("--json")
    parser.add_argument(
        "--decompose", action="store_true", help="only S1b: the smoothed error split into bias and noise response"
    )
    args = parser.parse_args()
    limit_blas_threads()
    if args.decompose:
        run_decomposition(
            BodyModel.load(default_model_file()),
            [("gait", 1, 0.001), ("gait", 1, 0.003), ("gait", 2, 0.001), ("stress", 1, 0.001)],
        )
        raise SystemExit(0)
    result = run_smoothing(args.quick, Path(args.out))
    if args.json:
        write_json(args.json, result)
