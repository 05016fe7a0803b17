"""Benchmarks: our EKF variants against the standard offline pipeline and biorbd's Kalman filter.

``run_benchmarks(quick, json_path)`` runs, printing each table as it comes:

1. all markers visible (1 and 3 mm noise),
2. occlusion (segment and half-of-the-markers gaps),
3. minimal marker set,
4. real IMU data (BROAD, when present),
5. stress: motion unlike gait, IMUs off their nominal poses and calibrated, the default filter
   (:mod:`.stress`; also ``python -m biomech_ekf.bench.stress [--quick]`` alone),
6. real gait against OpenSim's IK and ID (Gait10dof18musc example, when present;
   :mod:`.opensim_gait`; also ``python -m biomech_ekf.bench.opensim_gait [OUT]`` alone),
7. smoothing: the RTS smoother (``replay --smooth``, ``smoothing.lag_s``) against the pipeline and
   the causal variants, all visible, segment gaps, BROAD gaps (:mod:`.smoothing`; also
   ``python -m biomech_ekf.bench.smoothing [--quick]`` alone),
8. speed (step time vs model size, throughput; table 5b: IMU windows on 400 Hz, 1 kHz and
   unsynchronised IMUs, :func:`.speed.run_imu_windows`),
9. mismatch: a simulated subject unlike the model (marker placement, segment lengths, soft
   tissue), with the nominal model and after ``scale`` from its stand (:mod:`.mismatch`; also
   ``python -m biomech_ekf.bench.mismatch [--quick]`` alone).

PNGs go to ``out_dir`` (default ``bench_results/``); ``--quick`` (short sessions, fewer
conditions) takes about three minutes on two cores, one of them the stress section. See
``docs/benchmarks.md``.
"""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path

from biomech_ekf.bench.results import write_json

__all__ = ["run_benchmarks"]


def _machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}"


def run_benchmarks(
    quick: bool = False,
    json_path: str | None = None,
    out_dir: str | Path | None = None,
    broad_dir: str | Path | None = None,
) -> dict:
    """Run every experiment; returns (and writes to ``json_path``) their results."""
    from biomech_ekf.bench import broad, experiments, mismatch, opensim_gait, smoothing, speed, stress
    from biomech_ekf.runtime import limit_blas_threads

    limit_blas_threads()
    out = Path(out_dir) if out_dir else Path("bench_results")
    started = time.perf_counter()
    print(f"biomech_ekf benchmarks ({'quick' if quick else 'full'}) on {_machine()}; output: {out}/")
    ctx = experiments.Context.create(quick, out)
    results: dict = {"mode": "quick" if quick else "full", "machine": _machine(), "biorbd": ctx.biorbd_reason}
    sections = [
        ("all_visible", lambda: experiments.all_visible(ctx)),
        ("occlusion", lambda: experiments.occlusion(ctx)),
        ("minimal_markers", lambda: experiments.minimal_markers(ctx)),
        ("broad", lambda: broad.run_broad(quick, out, Path(broad_dir) if broad_dir else None)),
        ("stress", lambda: stress.run_stress(quick, out, Path(broad_dir) if broad_dir else None)),
        ("opensim_gait", lambda: opensim_gait.run_opensim_gait(out)),
        ("smoothing", lambda: smoothing.run_smoothing(quick, out, Path(broad_dir) if broad_dir else None)),
        ("speed", lambda: speed.run_speed(quick, out)),
        ("mismatch", lambda: mismatch.run_mismatch(quick, out)),
    ]
    for name, run in sections:
        section_start = time.perf_counter()
        results[name] = run()
        results[name]["wall_s"] = time.perf_counter() - section_start
    results["method_wall_s"] = dict(ctx.timings)
    results["wall_s"] = time.perf_counter() - started
    print(f"\nbenchmarks done in {results['wall_s']:.0f} s")
    if json_path:
        write_json(json_path, results)
        print(f"results: {json_path}")
    return results
