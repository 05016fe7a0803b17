"""A long session: does the default filter drift, re-initialise or slow down over minutes?

One simulated session of the stress suite's kind (``biomech_ekf.bench.stress``: the default full-body
model, IMUs mounted 20–60° and 2–4 cm off nominal and calibrated from the 3 s stand; stress motion
20° past the joint limits, or gait in place) is run through each method, and scored per stretch of
``--chunk`` seconds from the end of the stand. Printed per method: the wall time (× real time of the
whole pass), the re-initialisations and gated samples, then per stretch the joint RMS angle (°),
acceleration (°/s²) and torque (N·m). A filter that drifts shows a rising row; one that slows down a
falling × real time against a shorter run.

    python bench/bench_long_session.py [--duration 600] [--speed 2] [--motion stress|gait]
        [--methods full,markers,pipeline] [--chunk 60]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from biomech_ekf.bench.stress import STILL_S, StressCase, calibrate, run_method, simulate_case
from biomech_ekf.evaluation import score
from biomech_ekf.pipeline.parameters import default_model_file
from biomech_ekf.runtime import limit_blas_threads


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=600.0, help="simulated seconds")
    parser.add_argument("--speed", type=float, default=2.0, help="the motion's speed factor")
    parser.add_argument("--motion", choices=("stress", "gait"), default="stress")
    parser.add_argument(
        "--methods", default="full,markers,pipeline", help="comma-separated: full, gyro, markers, pipeline"
    )
    parser.add_argument("--chunk", type=float, default=60.0, help="seconds per scored stretch")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    limit_blas_threads()
    in_place = {} if args.motion == "stress" else {"speed_m_s": 0.0}  # gait on a treadmill
    case = StressCase("stress", default_model_file(), args.speed, args.seed, motion_style=args.motion, **in_place)
    nominal, true_model, session = simulate_case(case, args.duration)
    calibrated, gyro_bias, _ = calibrate(nominal, true_model, session)
    truth = session.truth_series()
    starts = np.arange(STILL_S, args.duration - 0.5, args.chunk)
    print(
        f"{case.label}, {args.motion}, {args.duration:g} s; per {args.chunk:g} s from {STILL_S:g} s: "
        "angle ° / acc °/s² / τ N·m"
    )
    for method in args.methods.split(","):
        started = time.perf_counter()
        series, counters = run_method(method, nominal, calibrated, gyro_bias, session)
        wall_s = time.perf_counter() - started
        stretches = []
        for start in starts:
            inside = (series.times_s >= start) & (series.times_s < min(start + args.chunk, args.duration - 0.5))
            result = score(series, truth, nominal.coordinate_kinds, nominal.coordinate_groups, mask=inside)
            stretches.append(
                f"{result.overall('position'):.2f}/{result.overall('acceleration'):.0f}/{result.overall('effort'):.2f}"
            )
        counts = (
            ""
            if counters is None
            else f", {counters['resets']} re-initialisations, {counters['gated_markers']} gated markers, "
            f"{counters['gated_imu']} gated IMU samples"
        )
        print(f"{method:<9} {args.duration / wall_s:5.1f}× real time{counts}")
        print("          " + " ".join(stretches))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
