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
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from biomech_ekf.bench.baselines import marker_array
from biomech_ekf.bench.biorbd_baseline import BiorbdUnavailable, biorbd_kalman, load_biorbd_model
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
    return {"duration_s": duration, "rows": rows}
