"""Where a filter step's time goes: exclusive time per part, per marker frame and per IMU stamp.

A simulated full-body session (100 Hz markers, 13 IMUs at 200 Hz) is pushed through the
Pipeline (as ``replay`` and the node do) with a timer around each part below. A part's time is
*exclusive*: the time of the parts it calls is booked to them, so the rows add up to the step.
Per step (median over the steps of the session's CPU time of this thread, µs):

* Pinocchio passes: the kinematics (with derivatives for the IMUs, joint Jacobians for the
  markers, positions for the estimate) and the RNEA derivatives of the estimate;
* predictions and Jacobians: marker positions and Jacobian, the IMU stack (Pinocchio look-ups
  per IMU included);
* filter algebra: the prediction of x and P; the updates (innovation covariances, NIS and
  gates, factorisation, gain); the posterior (x, P, its checks, the adaptive noise, the charts);
* estimate: the published state, its std, the implausibility check;
* checks: the clip check, the IMU noise, the IMU/segment check, the marker rows;
* the rest of the step (Python around the calls: counters, lists, the estimate object).

Reading and writing the bag are measured by ``bench/bench_batch.py``.

    /work/venv/bin/python bench/bench_profile.py [--duration 6] [--variant full]
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import numpy as np

import biomech_ekf.pipeline.pipeline as pipeline_module
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant
from biomech_ekf.pipeline.parameters import default_model_file
from biomech_ekf.runtime import limit_blas_threads
from biomech_ekf.simulation import SimulationConfig, simulate_session

#: part → the (owner attribute path, method) pairs booked to it
PARTS: dict[str, tuple[tuple[str, str], ...]] = {
    "Pinocchio passes": (
        ("ekf.measurement_model", "update"),
        ("ekf.measurement_model", "update_geometry"),
        ("ekf.measurement_model", "update_positions"),
        ("dynamics", "torques_and_jacobian"),
        ("dynamics", "torques"),
    ),
    "predictions and Jacobians": (
        ("ekf.measurement_model", "marker_positions"),
        ("ekf.measurement_model", "marker_jacobian"),
        ("ekf.measurement_model", "imu_jacobian_stack"),
    ),
    "prediction of x, P": (("ekf", "predict"),),
    "update: S, gates, gain": (("ekf", "update_markers"), ("ekf", "update_imus")),
    "posterior, adaptive noise": (("ekf", "_apply"), ("ekf", "_soft_limits")),
    "checks": (
        ("", "_clipped"),
        ("", "_imu_covariance"),
        ("", "_marker_rows"),
        ("_imu_check", "add_imus"),
        ("_imu_check", "add_markers"),
    ),
    "estimate": (("", "_implausible"),),
}
#: module functions of pipeline.py booked to "estimate"
ESTIMATE_FUNCTIONS = ("published_state", "output_std")
#: the two steps: the part their own time is booked to, and the kind of step they are
STEPS = {"_process_markers": "marker frame", "_process_imus": "IMU stamp"}
REST = "step (the rest)"


class ExclusiveTimer:
    """Wraps callables; books each call's thread CPU time minus its wrapped callees' to a part,
    and records per step (a wrapped step method) what each part took in it."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = defaultdict(float)
        self.steps: dict[str, list[dict[str, float]]] = defaultdict(list)
        self._children: list[float] = []

    def wrap(self, function, part: str, step: str | None = None):
        def timed(*args, **kwargs):
            before = dict(self.totals) if step else None
            self._children.append(0.0)
            started = time.thread_time()
            try:
                return function(*args, **kwargs)
            finally:
                elapsed = time.thread_time() - started
                children = self._children.pop()
                self.totals[part] += elapsed - children
                if self._children:
                    self._children[-1] += elapsed
                if before is not None:
                    self.steps[step].append({k: v - before.get(k, 0.0) for k, v in self.totals.items()})

        return timed


def _owner(pipeline: Pipeline, path: str):
    owner = pipeline
    for name in filter(None, path.split(".")):
        owner = getattr(owner, name)
    return owner


def profile(model: BodyModel, duration_s: float, variant: Variant) -> dict[str, dict[str, float]]:
    """Exclusive µs per marker frame and per IMU stamp of each part (medians over the steps)."""
    session = simulate_session(model, SimulationConfig(duration_s=duration_s, seed=3, include_cluster_markers=False))
    gyro_bias = session.gyro_biases if variant is not Variant.MARKERS else None
    pipeline = Pipeline(model, PipelineConfig(variant=variant), gyro_bias)
    timer = ExclusiveTimer()
    for part, methods in PARTS.items():
        for path, name in methods:
            owner = _owner(pipeline, path)
            setattr(owner, name, timer.wrap(getattr(owner, name), part))
    for name, step in STEPS.items():
        setattr(pipeline, name, timer.wrap(getattr(pipeline, name), REST, step))
    originals = {name: getattr(pipeline_module, name) for name in ESTIMATE_FUNCTIONS}
    for name, function in originals.items():
        setattr(pipeline_module, name, timer.wrap(function, "estimate"))
    items = session.marker_frames if variant is Variant.MARKERS else session.marker_frames + session.imu_samples
    try:
        for item in sorted(items, key=lambda m: m.stamp_s):
            pipeline.push(item, item.stamp_s)
        pipeline.flush()
    finally:
        for name, function in originals.items():
            setattr(pipeline_module, name, function)
    result = {}
    for step, records in timer.steps.items():
        records = records[10:]  # the first frames initialise by IK
        result[step] = {part: float(np.median([r.get(part, 0.0) for r in records])) * 1e6 for part in (*PARTS, REST)}
        result[step]["step"] = float(np.median([sum(r.values()) for r in records])) * 1e6
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=6.0, help="simulated seconds")
    parser.add_argument("--variant", choices=[v.value for v in Variant], default="full")
    args = parser.parse_args()
    limit_blas_threads()
    model = BodyModel.load(default_model_file())
    result = profile(model, args.duration, Variant(args.variant))
    print(f"{model.name}, {model.n} DOF, {len(model.imus)} IMUs, variant {args.variant}: exclusive µs per step")
    kinds = list(result)
    print(f"{'part':<28}" + "".join(f"{kind:>14}" for kind in kinds))
    for part in (*PARTS, REST, "step"):
        print(f"{part:<28}" + "".join(f"{result[kind].get(part, 0.0):>14.0f}" for kind in kinds))
    print("(a part's median over the steps; the medians need not add up to the step's median)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
