"""Experiment 5: EKF step time vs model size, per variant, beside biorbd's step; replay throughput.

A simulated session per model (rigid body 6 DOF, leg 12 DOF, full body 34 DOF; markers
100 Hz, IMUs 200 Hz) is pushed through the Pipeline, as the node and ``replay`` do. Timed
per call on this process's ``perf_counter``:

* marker step: one marker frame, ``Pipeline._process_markers`` (predict, iterated marker
  update, inverse dynamics, the Estimate and its marker positions);
* IMU step: the update with every IMU sample of one stamp, ``Pipeline._process_imus``
  (predict, gyro or gyro + accelerometer update of all IMUs at once);
* biorbd step: ``KalmanReconsMarkers.reconstructFrame`` on the same markers (no IMU, no
  inverse dynamics);
* throughput: session duration / wall time of pushing every measurement (time alignment
  included, bag reading excluded), × real time.

Table 5b (:func:`run_imu_windows`): one IMU update per stamp against the default IMU window
(``alignment.imu_window_s``) on synchronised IMUs at 200 Hz, 400 Hz, 1 kHz and unsynchronised ones.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from biomech_ekf.bench.baselines import marker_array
from biomech_ekf.bench.biorbd_baseline import BiorbdUnavailable, biorbd_kalman, load_biorbd_model
from biomech_ekf.measurements import ImuSample, MarkerFrame
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant
from biomech_ekf.pipeline.parameters import default_model_file
from biomech_ekf.simulation.session import SimulationConfig, simulate_session


def model_files() -> dict[str, Path]:
    root = default_model_file().parent
    return {
        "rigid_body": root / "rigid_body" / "rigid_body.yaml",
        "leg": root / "leg" / "leg.yaml",
        "full_body": root / "full_body.yaml",
    }


def _timed(method, sink: list[float]):
    def wrapper(*args, **kwargs):
        started = time.perf_counter()
        result = method(*args, **kwargs)
        sink.append(time.perf_counter() - started)
        return result

    return wrapper


def time_variant(model: BodyModel, session, variant: Variant, config: PipelineConfig | None = None) -> dict:
    """Step times (s) of marker frames and IMU batches, and the throughput × real time."""
    config = dataclasses.replace(config or PipelineConfig(), variant=variant)
    pipeline = Pipeline(model, config, session.gyro_biases if variant is not Variant.MARKERS else None)
    marker_steps: list[float] = []
    imu_steps: list[float] = []
    pipeline._process_markers = _timed(pipeline._process_markers, marker_steps)  # type: ignore[method-assign]
    pipeline._process_imus = _timed(pipeline._process_imus, imu_steps)  # type: ignore[method-assign]
    items = session.marker_frames if variant is Variant.MARKERS else session.marker_frames + session.imu_samples
    items = sorted(items, key=lambda m: m.stamp_s)
    started = time.perf_counter()
    for item in items:
        pipeline.push(item, item.stamp_s)
    pipeline.flush()
    wall = time.perf_counter() - started
    return {
        "marker_steps": np.array(marker_steps[5:]),  # the first frames initialise by IK
        "imu_steps": np.array(imu_steps[5:]),
        "realtime": session.config.duration_s / wall,
    }


def _ms(steps: np.ndarray) -> tuple[float, float]:
    if not steps.size:
        return float("nan"), float("nan")
    return float(np.median(steps) * 1e3), float(np.percentile(steps, 99) * 1e3)


def run_speed(quick: bool, out_dir: Path) -> dict:
    """Experiment 5; prints the table and returns its rows."""
    duration = 3.0 if quick else 10.0
    print(f"\n## 5. Speed: step times (ms, median / p99) on {duration:.0f} s sessions, markers 100 Hz, IMUs 200 Hz")
    header = f"{'model':<11}{'DOF':>4}{'IMUs':>5}  {'method':<9}{'marker step':>16}{'IMU step':>16}{'× real time':>13}"
    print(header)
    print("-" * len(header))
    rows = []
    for name, path in model_files().items():
        model = BodyModel.load(path)
        session = simulate_session(model, SimulationConfig(duration_s=duration, seed=3, include_cluster_markers=False))
        for variant in Variant:
            result = time_variant(model, session, variant)
            marker = _ms(result["marker_steps"])
            imu = _ms(result["imu_steps"]) if variant is not Variant.MARKERS else (float("nan"), float("nan"))
            row = {
                "model": name,
                "dof": model.n,
                "imus": len(model.imus),
                "method": variant.value,
                "marker_step_ms": marker,
                "imu_step_ms": imu,
                "realtime": result["realtime"],
            }
            rows.append(row)
            imu_text = f"{imu[0]:.3f} / {imu[1]:.3f}" if variant is not Variant.MARKERS else "-"
            print(
                f"{name:<11}{model.n:>4}{len(model.imus):>5}  {variant.value:<9}"
                f"{f'{marker[0]:.3f} / {marker[1]:.3f}':>16}{imu_text:>16}{result['realtime']:>13.1f}"
            )
        try:
            loaded = load_biorbd_model(model)
            times, markers = marker_array(model, session.marker_frames)
            started = time.perf_counter()
            _, steps = biorbd_kalman(loaded, times, markers, session.config.marker_rate_hz)
            wall = time.perf_counter() - started
            marker = _ms(steps[5:])
            rows.append(
                {
                    "model": name,
                    "dof": model.n,
                    "imus": 0,
                    "method": "biorbd",
                    "marker_step_ms": marker,
                    "realtime": duration / wall,
                }
            )
            print(
                f"{name:<11}{model.n:>4}{'-':>5}  {'biorbd':<9}"
                f"{f'{marker[0]:.3f} / {marker[1]:.3f}':>16}{'-':>16}{duration / wall:>13.1f}"
            )
        except BiorbdUnavailable as exc:
            print(f"{name:<11}biorbd skipped: {exc}")
    print("(× real time: our Pipeline including inverse dynamics; biorbd: reconstructFrame + our RNEA afterwards)")
    return {"duration_s": duration, "rows": rows, "imu_windows": run_imu_windows(quick)}


#: (label, IMU rate Hz, phase spread s) of :func:`run_imu_windows`
IMU_WINDOW_CASES = (
    ("200 Hz", 200.0, 0.0),
    ("400 Hz", 400.0, 0.0),
    ("1 kHz", 1000.0, 0.0),
    ("200 Hz unsync", 200.0, 0.0049),
)


def run_imu_windows(quick: bool) -> dict:
    """Table 5b: the full body's full variant with one IMU update per distinct stamp
    (``alignment.imu_window_s`` 0) and with the default window, on synchronised IMUs at 200 Hz,
    400 Hz, 1 kHz and on unsynchronised 200 Hz IMUs (each on its own phase over 4.9 ms:
    ``SimulationConfig.imu_phase_spread_s``); markers 100 Hz. Per run: IMU updates per recorded
    second, the Pipeline's CPU time per recorded second (thread time: every push, time alignment
    and inverse dynamics included; the least of 3 runs alternating the two and their order, 1 in quick mode: this
    machine's timings vary by ±30 %), × real time of that run, and the joint errors after the onset."""
    from biomech_ekf.evaluation import score, series_from_estimates
    from biomech_ekf.pipeline.time_alignment import AlignmentConfig

    duration = 4.5 if quick else 6.0  # the motion starts at 3.5 s (the default stand and onset)
    repeats = 1 if quick else 3
    default_s = AlignmentConfig().imu_window_s
    model = BodyModel.load(default_model_file())
    print(
        f"\n## 5b. IMU rates and unsynchronised IMUs: one update per stamp against IMU windows "
        f"(alignment.imu_window_s {1000 * default_s:g} ms, the default), full body, full variant, {duration:g} s"
    )
    header = (
        f"{'IMUs':<15}{'window':>8}{'updates/s':>11}{'CPU s/s':>9}{'× real time':>13}"
        f"{'angle °':>9}{'acc °/s²':>10}{'τ N·m':>8}"
    )
    print(header)
    print("-" * len(header))
    rows = []
    for label, rate_hz, spread_s in IMU_WINDOW_CASES:
        config = SimulationConfig(duration_s=duration, seed=1, imu_rate_hz=rate_hz, imu_phase_spread_s=spread_s)
        session = simulate_session(model, config)
        truth = session.truth_series()
        items: list[MarkerFrame | ImuSample] = sorted(
            [*session.marker_frames, *session.imu_samples], key=lambda m: m.stamp_s
        )
        case_rows: dict[float, dict] = {}
        for repeat in range(repeats):
            for window_s in (0.0, default_s) if repeat % 2 == 0 else (default_s, 0.0):
                run = _windowed_run(model, session, items, window_s)
                best = case_rows.get(window_s)
                if best is None or run["cpu_s"] < best["cpu_s"]:
                    case_rows[window_s] = run
        for window_s, run in sorted(case_rows.items()):
            series = series_from_estimates(run.pop("estimates"))
            moving = series.times_s >= config.still_s + config.onset_s
            result = score(series, truth, model.coordinate_kinds, model.coordinate_groups, mask=moving)
            row = {
                "imus": label,
                "window_s": window_s,
                "imu_updates_per_s": run["updates"] / duration,
                "cpu_s_per_s": run["cpu_s"] / duration,
                "realtime": duration / run["wall_s"],
                "angle_deg": result.overall("position"),
                "acceleration_deg_s2": result.overall("acceleration"),
                "torque_nm": result.overall("effort"),
                "fused_samples": run["fused"],
            }
            rows.append(row)
            print(
                f"{label:<15}{f'{1000 * window_s:g} ms':>8}{row['imu_updates_per_s']:>11.0f}{row['cpu_s_per_s']:>9.3f}"
                f"{row['realtime']:>13.1f}{row['angle_deg']:>9.3f}{row['acceleration_deg_s2']:>10.1f}"
                f"{row['torque_nm']:>8.3f}"
            )
    print(
        f"(updates/s: IMU updates of the filter per recorded second; CPU s/s: the Pipeline's thread CPU time per "
        f"one, least of {repeats} alternating run(s))"
    )
    return {"duration_s": duration, "repeats": repeats, "rows": rows}


def _windowed_run(model: BodyModel, session, items: list[MarkerFrame | ImuSample], window_s: float) -> dict:
    """One push of ``items`` through a full-variant Pipeline with ``imu_window_s``: estimates,
    IMU update count, thread CPU and wall seconds, fused samples."""
    config = PipelineConfig()
    config.alignment = dataclasses.replace(config.alignment, imu_window_s=window_s)
    pipeline = Pipeline(model, config, session.gyro_biases)
    updates = [0]
    update = pipeline.ekf.update_imus

    def counted(*args, **kwargs):
        updates[0] += 1
        return update(*args, **kwargs)

    pipeline.ekf.update_imus = counted  # type: ignore[method-assign]
    estimates = []
    cpu, wall = time.thread_time(), time.perf_counter()
    for item in items:
        estimates += pipeline.push(item, item.stamp_s)
    estimates += pipeline.flush()
    cpu, wall = time.thread_time() - cpu, time.perf_counter() - wall
    return {
        "estimates": estimates,
        "updates": updates[0],
        "cpu_s": cpu,
        "wall_s": wall,
        "fused": pipeline.stats.fused_imu_samples,
    }
