"""End-to-end latency of the fusion node through DDS, and the highest input rate it sustains.

A simulated full-body session (100 Hz markers, 13 IMUs at 200 Hz by default) is written to a
temporary bag. The fusion node runs in its own process (as ``ros2 run`` would start it); this
process plays the bag with :class:`~biomech_ekf.nodes.player_node.BagPlayer` and subscribes to
``joint_states``. Latency of a marker frame = time its JointState arrives − time the frame was
published (both on this process's monotonic clock). It includes the wait of the time alignment
for the IMU samples of the same stamp, which are published right after the frame.

The bag is played at increasing speed factors; between runs the node is reset (``~/reset``). A
speed is *sustained* when ≥ 99 % of the frames get an estimate, the p99 latency stays below
``--max-p99-ms`` and the latency does not grow over the run (median of the last quarter below
twice that of the first quarter + 10 ms). CPU columns: cores used while the bag played, by the node
process and by this one (the player, its DDS threads and the probe).

    .venv/bin/python bench/bench_node_latency.py [--model M.yaml] [--duration 6] [--rates 0.5 1 1.5 2]
        [--marker-hz 100] [--imu-hz 200] [--imu-phase-spread-ms 0] [--param NAME:=VALUE ...]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 100 + 101))  # 101..200: away from the tests

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from biomech_ekf.model.body_model import BodyModel  # noqa: E402
from biomech_ekf.msgs import conversions as cv  # noqa: E402
from biomech_ekf.msgs import typestore as ts  # noqa: E402
from biomech_ekf.nodes.player_node import BagPlayer  # noqa: E402
from biomech_ekf.nodes.ros_common import rclpy_message_class, reliable_qos  # noqa: E402
from biomech_ekf.simulation import SimulationConfig, simulate_session, write_session_bag  # noqa: E402


def make_bag(
    model_path: Path, duration_s: float, marker_hz: float, imu_hz: float, out: Path, phase_spread_s: float = 0.0
) -> tuple[Path, list]:
    model = BodyModel.load(model_path)
    config = SimulationConfig(
        duration_s=duration_s,
        marker_rate_hz=marker_hz,
        imu_rate_hz=imu_hz,
        imu_phase_spread_s=phase_spread_s,
        still_s=1.0,
        onset_s=0.5,
    )
    session = simulate_session(model, config)
    bag = write_session_bag(session, model, out / "bag")
    return bag, ["/markers", *session.imu_topics]


def start_node(model_path: Path, depth: int, parameters: list[str]) -> subprocess.Popen:
    command = [
        sys.executable,
        "-m",
        "biomech_ekf.nodes.fusion_node",
        "--ros-args",
        "-p",
        f"model_file:={model_path}",
        "-p",
        f"qos_depth:={depth}",
        *(item for parameter in parameters for item in ("-p", parameter)),
        "--log-level",
        "warn",
    ]
    return subprocess.Popen(command, env=os.environ.copy())


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc; NaN elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def percentile(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if values.size else float("nan")


def run(args: argparse.Namespace) -> int:
    work = Path(tempfile.mkdtemp(prefix="bench_latency_"))
    node_process: subprocess.Popen | None = None
    context = Context()
    try:
        print(
            f"simulating {args.duration:g} s of {args.model.name}: markers {args.marker_hz:g} Hz, "
            f"IMUs {args.imu_hz:g} Hz, phase spread {args.imu_phase_spread_ms:g} ms"
        )
        bag, topics = make_bag(
            args.model, args.duration, args.marker_hz, args.imu_hz, work, args.imu_phase_spread_ms / 1000.0
        )
        per_second = args.marker_hz + (len(topics) - 1) * args.imu_hz
        print(f"  {len(topics) - 1} IMUs: {per_second:.0f} messages per second of recording")
        node_process = start_node(args.model, args.qos_depth, args.param)
        if args.param:
            print(f"  node parameters: {', '.join(args.param)}")

        rclpy.init(context=context)
        executor = SingleThreadedExecutor(context=context)
        probe = rclpy.create_node("latency_probe", context=context)
        received: dict[int, float] = {}
        lock = threading.Lock()

        def on_joint_state(raw: bytes) -> None:
            now = time.monotonic()
            stamp = cv.ns_from_stamp(ts.deserialize(raw, ts.JOINT_STATE).header.stamp)
            with lock:
                received.setdefault(stamp, now)

        probe.create_subscription(
            rclpy_message_class(ts.JOINT_STATE), "/joint_states", on_joint_state, reliable_qos(1000), raw=True
        )
        reset = probe.create_client(Trigger, "/fusion_node/reset")
        player = BagPlayer(bag, topics, context=context, qos_depth=args.qos_depth)
        executor.add_node(probe)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not (
            probe.count_publishers("/joint_states")
            and all(p.get_subscription_count() for p in player.publishers_by_topic.values())
        ):
            if node_process.poll() is not None:
                print(f"the fusion node exited with code {node_process.returncode}")
                return 1
            time.sleep(0.05)
        if not reset.wait_for_service(timeout_sec=30.0):
            print("the fusion node did not come up")
            return 1
        time.sleep(0.5)

        print("steady state = frames after the first second of each run (IK initialisation excluded)")
        print(
            f"{'rate':>6} {'msg/s':>7} {'frames':>7} {'got %':>6} {'median ms':>10} {'p99 ms':>8} "
            f"{'max ms':>8} {'all p99':>8} {'node CPU':>9} {'player CPU':>11}  sustained"
        )
        best = 0.0
        for rate in args.rates:
            future = reset.call_async(Trigger.Request())
            end = time.monotonic() + 5.0
            while not future.done() and time.monotonic() < end:
                time.sleep(0.01)
            time.sleep(0.3)
            with lock:
                received.clear()
            published: dict[int, float] = {}

            def on_publish(topic: str, log_ns: int, published: dict[int, float] = published) -> None:
                if topic == "/markers":
                    published[log_ns] = time.monotonic()

            node_cpu, player_cpu, started = process_cpu_s(node_process.pid), time.process_time(), time.monotonic()
            player.play(rate=rate, on_publish=on_publish)
            played_s = time.monotonic() - started
            node_cpu = (process_cpu_s(node_process.pid) - node_cpu) / played_s
            player_cpu = (time.process_time() - player_cpu) / played_s
            time.sleep(1.0 + args.max_p99_ms / 1000.0)
            with lock:
                got = dict(received)
            stamps = sorted(published)
            every = np.array([got[t] - published[t] for t in stamps if t in got]) * 1000.0
            steady = [t for t in stamps if t >= stamps[0] + 1_000_000_000] if stamps else []
            latency = np.array([got[t] - published[t] for t in steady if t in got]) * 1000.0
            fraction = every.size / max(1, len(stamps))
            quarter = max(1, latency.size // 4)
            growing = latency.size and np.median(latency[-quarter:]) > 2.0 * np.median(latency[:quarter]) + 10.0
            ok = fraction >= 0.99 and percentile(latency, 99) < args.max_p99_ms and not growing
            if ok:
                best = max(best, rate)
            worst = np.max(latency) if latency.size else float("nan")
            print(
                f"{rate:6.2f} {rate * per_second:7.0f} {len(stamps):7d} {100 * fraction:6.1f} "
                f"{percentile(latency, 50):10.2f} {percentile(latency, 99):8.2f} {worst:8.2f} "
                f"{percentile(every, 99):8.2f} {node_cpu:9.2f} {player_cpu:11.2f}  {'yes' if ok else 'no'}"
            )
        if best:
            print(
                f"highest sustained: {best:g}x real time = {best * per_second:.0f} input messages/s "
                f"({best * args.marker_hz:.0f} marker frames/s)"
            )
        else:
            print("no tested rate was sustained")
        executor.shutdown(timeout_sec=2.0)
        player.destroy_node()
        probe.destroy_node()
        return 0
    finally:
        if node_process is not None and node_process.poll() is None:
            node_process.terminate()
            try:
                node_process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                node_process.kill()
        rclpy.try_shutdown(context=context)
        shutil.rmtree(work, ignore_errors=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=ROOT / "config" / "models" / "full_body.yaml")
    parser.add_argument("--duration", type=float, default=6.0, help="simulated seconds per run")
    parser.add_argument("--marker-hz", type=float, default=100.0)
    parser.add_argument("--imu-hz", type=float, default=200.0)
    parser.add_argument(
        "--imu-phase-spread-ms", type=float, default=0.0, help="unsynchronised IMUs (biomech-ekf simulate's option)"
    )
    parser.add_argument("--rates", type=float, nargs="+", default=[0.5, 1.0, 1.5, 2.0], help="playback speed factors")
    parser.add_argument("--qos-depth", type=int, default=500)
    parser.add_argument("--max-p99-ms", type=float, default=150.0)
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        help="a node parameter NAME:=VALUE (repeatable), e.g. alignment.imu_window_s:=0.0",
    )
    return run(parser.parse_args())


if __name__ == "__main__":
    sys.exit(main())
