"""``biomech-ekf demo``: the main job, end to end, on a simulated full-body session.

1. simulate 12 s of gait (2.5 s standing still first) with 1 mm marker noise, IMU noise and
   gyro biases, and two occlusions: the left forearm's markers for 2 s, half of all markers
   for 1 s;
2. calibrate the gyro biases (and IMU poses) from the still window;
3. replay the bag with the three variants, each through the same Pipeline the live node runs;
4. print the RMS errors against the truth, outside and inside the gaps;
5. plot a few joints' angle, acceleration and torque against the truth, gaps shaded.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from biomech_ekf.bag.estimates import write_estimates
from biomech_ekf.evaluation import Score, TimeSeries, score, series_from_estimates
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.parameters import default_model_file
from biomech_ekf.pipeline.replay import replay_bag
from biomech_ekf.simulation.bag_export import write_session_bag
from biomech_ekf.simulation.session import SimulationConfig, simulate_session

SEGMENT_GAP = ("l_forearm", 6.0, 2.0)
HALF_GAP = ("half", 9.5, 1.0)
PLOTTED = ("l_elbow_flexion", "r_knee_flexion", "r_hip_flexion")


@dataclass
class VariantResult:
    variant: Variant
    series: TimeSeries
    outside: Score
    in_segment_gap: Score
    in_half_gap: Score
    wall_time_s: float


def run_demo(out_dir: Path, duration_s: float = 12.0, seed: int = 1) -> list[VariantResult]:
    """Run the demo into ``out_dir`` (created; existing outputs are replaced)."""
    import shutil

    out_dir.mkdir(parents=True, exist_ok=True)
    model = BodyModel.load(default_model_file())
    print(f"model: {model.name}, {model.n} coordinates, {len(model.markers)} markers, {len(model.imus)} IMUs")

    config = SimulationConfig(duration_s=duration_s, seed=seed, gaps=(SEGMENT_GAP, HALF_GAP))
    session = simulate_session(model, config)
    bag = out_dir / "session"
    shutil.rmtree(bag, ignore_errors=True)
    write_session_bag(session, model, bag)
    print(
        f"simulated {duration_s:.0f} s: {bag} "
        f"({len(session.marker_frames)} marker frames, {len(session.imu_samples)} IMU samples)"
    )

    calibrated_model, gyro_bias = _calibrate(model, bag, session, out_dir)

    truth = session.truth_series()
    kinds, groups = model.coordinate_kinds, model.coordinate_groups
    gap_segment, gap_start, gap_length = SEGMENT_GAP
    gap_coordinates = [model.coordinate_names[i] for i in model.segment_coordinates(gap_segment)]
    results = []
    for variant in Variant:
        started = time.perf_counter()
        replay = replay_bag(bag, calibrated_model, PipelineConfig(variant=variant), gyro_bias)
        wall = time.perf_counter() - started
        out = out_dir / f"estimates_{variant.value}"
        shutil.rmtree(out, ignore_errors=True)
        write_estimates(out, replay.estimates)
        series = series_from_estimates(replay.estimates)
        t = series.times_s
        settled = t >= session.still_window[0] + 0.5
        in_segment = (t >= gap_start) & (t < gap_start + gap_length)
        in_half = (t >= HALF_GAP[1]) & (t < HALF_GAP[1] + HALF_GAP[2])
        results.append(
            VariantResult(
                variant,
                series,
                score(series, truth, kinds, groups, mask=settled & ~in_segment & ~in_half),
                score(
                    series.columns(tuple(gap_coordinates)),
                    truth,
                    _sub(kinds, model, gap_coordinates),
                    _sub(groups, model, gap_coordinates),
                    mask=in_segment,
                ),
                score(series, truth, kinds, groups, mask=in_half),
                wall,
            )
        )
    _print_table(results, duration_s, gap_coordinates)
    png = out_dir / "demo.png"
    _plot(png, results, truth, session.gaps)
    print(f"plot: {png}")
    return results


def _sub(values: tuple[str, ...], model: BodyModel, names: list[str]) -> tuple[str, ...]:
    return tuple(values[model.coordinate_index(n)] for n in names)


def _calibrate(model: BodyModel, bag: Path, session, out_dir: Path) -> tuple[BodyModel, dict[str, np.ndarray]]:
    """Static calibration from the still window; the filter then uses its poses and biases."""
    from biomech_ekf.calibration import calibrate_bag

    start, end = session.still_window
    calibration_path = out_dir / "calibration.yaml"
    calibration = calibrate_bag(bag, model, static=(start + 0.2, end - 0.2), out=calibration_path)
    bias_error = max(
        float(np.linalg.norm(calibration.gyro_bias[name] - session.gyro_biases[name])) for name in model.imu_names
    )
    print(
        f"calibrated from the still window {start:.1f}-{end:.1f} s: {calibration_path} "
        f"(largest gyro bias error {bias_error:.4f} rad/s)"
    )
    calibrated, gyro_bias, warnings = calibration.apply(model)
    for warning in warnings:
        print(f"warning: {warning}")
    return calibrated, gyro_bias


def _print_table(results: list[VariantResult], duration_s: float, gap_coordinates: list[str]) -> None:
    print()
    print("RMS error vs truth (joint coordinates; root translation separately)")
    header = (
        f"{'variant':<9}{'angle °':>9}{'vel °/s':>9}{'acc °/s²':>10}{'torque N·m':>11}{'root mm':>9}"
        f"{'forearm gap °':>15}{'half gap °':>12}{'× real time':>13}"
    )
    print(header)
    print("-" * len(header))
    for r in results:
        print(
            f"{r.variant.value:<9}{r.outside.overall('position'):>9.2f}{r.outside.overall('velocity'):>9.2f}"
            f"{r.outside.overall('acceleration'):>10.1f}{r.outside.overall('effort'):>11.2f}"
            f"{r.outside.root_translation_mm():>9.2f}{r.in_segment_gap.overall('position'):>15.2f}"
            f"{r.in_half_gap.overall('position'):>12.2f}{duration_s / r.wall_time_s:>13.2f}"
        )
    print(f"(forearm gap: {', '.join(gap_coordinates)} while the left forearm's markers are hidden)")


def _plot(path: Path, results: list[VariantResult], truth: TimeSeries, gaps) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    quantities: tuple[tuple[str, str, Callable[[np.ndarray], np.ndarray]], ...] = (
        ("position", "angle (deg)", np.degrees),
        ("acceleration", "acceleration (deg/s²)", np.degrees),
        ("effort", "torque (N·m)", lambda v: v),
    )
    fig, axes = plt.subplots(len(quantities), len(PLOTTED), figsize=(5 * len(PLOTTED), 9), sharex=True)
    colors = {Variant.MARKERS: "tab:orange", Variant.GYRO: "tab:green", Variant.FULL: "tab:blue"}
    for col, name in enumerate(PLOTTED):
        t_index = truth.names.index(name)
        for row, (quantity, label, convert) in enumerate(quantities):
            ax = axes[row, col]
            ax.plot(truth.times_s, convert(getattr(truth, quantity)[:, t_index]), color="black", lw=2.0, label="truth")
            for r in results:
                i = r.series.names.index(name)
                ax.plot(
                    r.series.times_s,
                    convert(getattr(r.series, quantity)[:, i]),
                    color=colors[r.variant],
                    lw=1.0,
                    label=r.variant.value,
                )
            for _labels, start, end in gaps:
                ax.axvspan(start, end, color="grey", alpha=0.2, lw=0)
            ax.set_ylabel(label)
            if row == 0:
                ax.set_title(name)
            if row == len(quantities) - 1:
                ax.set_xlabel("time (s)")
    axes[0, 0].legend(loc="upper left", fontsize=8)
    fig.suptitle("biomech_ekf demo: estimates vs truth (grey: marker gaps)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
