"""EKF step time (median / p99) per variant for the default model, and replay throughput.

A simulated session of the default full-body model (100 Hz markers, 13 IMUs at 200 Hz) is
pushed through the Pipeline (marker step = one marker frame incl. inverse dynamics; IMU step =
the update with every IMU sample of one stamp), then written to a rosbag2 and replayed with
``replay_bag`` (bag reading included) for the throughput in × real time.

    /work/venv/bin/python bench/bench_step.py [--model M.yaml] [--duration 10]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from biomech_ekf.bench.speed import time_variant
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.parameters import default_model_file
from biomech_ekf.pipeline.replay import replay_bag
from biomech_ekf.runtime import limit_blas_threads
from biomech_ekf.simulation import SimulationConfig, simulate_session, write_session_bag


def _ms(steps: np.ndarray) -> str:
    if not steps.size:
        return "-"
    return f"{np.median(steps) * 1e3:.3f} / {np.percentile(steps, 99) * 1e3:.3f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=None, help="model YAML (default: the full-body model)")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds")
    args = parser.parse_args()
    limit_blas_threads()
    model = BodyModel.load(args.model or default_model_file())
    session = simulate_session(model, SimulationConfig(duration_s=args.duration, seed=3, include_cluster_markers=False))
    print(
        f"model {model.name}: {model.n} DOF, {len(model.markers)} markers, {len(model.imus)} IMUs; "
        f"{args.duration:g} s session"
    )
    header = f"{'variant':<9}{'marker step ms':>18}{'IMU step ms':>18}{'push × RT':>11}{'bag replay × RT':>17}"
    print(header + "\n" + "-" * len(header))
    work = Path(tempfile.mkdtemp(prefix="bench_step_"))
    try:
        bag = work / "session"
        write_session_bag(session, model, bag)
        for variant in Variant:
            result = time_variant(model, session, variant)
            started = time.perf_counter()
            gyro_bias = session.gyro_biases if variant is not Variant.MARKERS else None
            replay_bag(bag, model, PipelineConfig(variant=variant), gyro_bias)
            replay_rt = args.duration / (time.perf_counter() - started)
            imu = _ms(result["imu_steps"]) if variant is not Variant.MARKERS else "-"
            print(
                f"{variant.value:<9}{_ms(result['marker_steps']):>18}{imu:>18}{result['realtime']:>11.1f}{replay_rt:>17.1f}"
            )
        for variant in (Variant.MARKERS, Variant.FULL):  # without the std of q̇ and τ (output.std: false)
            result = time_variant(model, session, variant, PipelineConfig(with_std=False))
            imu = _ms(result["imu_steps"]) if variant is not Variant.MARKERS else "-"
            name = f"{variant.value}*"
            print(f"{name:<9}{_ms(result['marker_steps']):>18}{imu:>18}{result['realtime']:>11.1f}{'-':>17}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print("(median / p99 per call; × RT: simulated seconds per wall second; *: output.std false)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
