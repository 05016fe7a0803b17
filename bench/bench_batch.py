"""Replay IO and ``batch``: the fast readers and output templates against the rosbags path, and
N bags replayed one after another against ``batch --jobs J``.

A full-body session (the default model: 100 Hz markers, 13 IMUs at 200 Hz) is simulated into a
bag and copied N times (each copy is one bag of the batch). Printed:

- reading: ``BagReader.read_measurements`` (field-skipping readers) against decoding every
  message with the type store, CPU s per recorded s;
- writing: the four output topics from templates (``EstimateWriter``) against building and
  serialising the rosbags messages, CPU s per recorded s;
- the N bags: ``run_job`` one after another in this process against ``run_batch`` with J
  workers, wall s and the ratio. On a shared machine the wall ratio depends on the other load;
  the CPU figures do not.

    /work/venv/bin/python bench/bench_batch.py [--duration 6] [--bags 8] [--jobs 2]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from biomech_ekf.bag import estimates as out_topics
from biomech_ekf.bag.reader import BagReader, iter_raw
from biomech_ekf.bag.writer import BagWriter
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.msgs import conversions as cv
from biomech_ekf.msgs import typestore as ts
from biomech_ekf.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.batch import BatchOptions, plan_jobs, run_batch, run_job
from biomech_ekf.pipeline.parameters import default_model_file
from biomech_ekf.pipeline.replay import replay_bag
from biomech_ekf.runtime import limit_blas_threads
from biomech_ekf.simulation import SimulationConfig, simulate_session, write_session_bag


def _cpu(run) -> float:
    started = time.process_time()
    run()
    return time.process_time() - started


def _rosbags_read(bag: Path) -> None:
    for topic, msgtype, log_ns, raw in iter_raw(bag):
        if msgtype == ts.MARKER_ARRAY:
            cv.marker_frame_from_marker_array(ts.deserialize(raw, msgtype), arrival_s=log_ns / cv.NS_PER_S)
        elif msgtype == ts.IMU:
            cv.imu_sample_from_imu(ts.deserialize(raw, msgtype), source=topic)


def _fast_read(bag: Path) -> None:
    with BagReader(bag) as reader:
        for _ in reader.read_measurements("/markers"):
            pass


def _rosbags_write(path: Path, estimates: list) -> None:
    with BagWriter(path) as bag:
        for e in estimates:
            bag.write(out_topics.JOINT_STATES, e.stamp_s, cv.joint_state_msg(e))
            bag.write(out_topics.JOINT_STATE_FULL, e.stamp_s, cv.joint_trajectory_msg(e))
            bag.write(out_topics.JOINT_STATE_STD, e.stamp_s, cv.joint_state_std_msg(e))
            markers = cv.marker_array_msg(e.stamp_s, e.marker_labels, e.marker_positions_m, "world")
            bag.write(out_topics.ESTIMATED_MARKERS, e.stamp_s, markers)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=6.0, help="recorded seconds per bag")
    parser.add_argument("--bags", type=int, default=8)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    limit_blas_threads()
    model = BodyModel.load(default_model_file())
    session = simulate_session(model, SimulationConfig(duration_s=args.duration, seed=3))
    work = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    try:
        bags = work / "bags"
        bag = write_session_bag(session, model, bags / "s0")
        for i in range(1, args.bags):
            shutil.copytree(bag, bags / f"s{i}")
        per_s = 1.0 / args.duration
        print(f"full body, {args.duration:g} s bag; CPU s per recorded s (lower is better)")
        slow, fast = _cpu(lambda: _rosbags_read(bag)) * per_s, _cpu(lambda: _fast_read(bag)) * per_s
        print(f"  read   rosbags {slow:.3f}   fast {fast:.3f}")
        estimates = replay_bag(bag, model, PipelineConfig(variant=Variant.FULL), session.gyro_biases).estimates
        slow = _cpu(lambda: _rosbags_write(work / "w_rosbags", estimates)) * per_s
        fast = _cpu(lambda: out_topics.write_estimates(work / "w_templates", estimates)) * per_s
        print(f"  write  rosbags {slow:.3f}   templates {fast:.3f}")

        options = BatchOptions(variant="full")
        started = time.perf_counter()
        for job in plan_jobs(sorted(bags.iterdir()), work / "sequential", options):
            run_job(job)
        sequential = time.perf_counter() - started
        started = time.perf_counter()
        run_batch(bags, work / "batch", options, jobs=args.jobs)
        parallel = time.perf_counter() - started
        print(
            f"{args.bags} bags: one after another {sequential:.1f} s, batch --jobs {args.jobs} {parallel:.1f} s "
            f"(ratio {parallel / sequential:.2f}; wall time, depends on the machine's other load)"
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
