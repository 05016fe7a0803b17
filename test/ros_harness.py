"""In-process ROS 2 harness for the node tests: own Context, executor thread, feeders, collectors.

:func:`configure_ros_environment` must run before the first ``rclpy.init``: it keeps discovery on
this host and picks a ROS domain from the pid (1..100), so parallel test runs do not see each
other. Every :class:`RosSession` has its own ``Context`` and shuts it down on ``close``.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np


def configure_ros_environment() -> int:
    """LOCALHOST discovery and a per-run domain id; returns the domain id."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    domain = int(os.environ.get("BIOMECH_EKF_TEST_DOMAIN", str(os.getpid() % 100 + 1)))
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    return domain


DOMAIN_ID = configure_ros_environment()

import rclpy  # noqa: E402  (the environment above must be set first)
from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.time import Time  # noqa: E402

from biomech_ekf.bag.reader import iter_raw  # noqa: E402
from biomech_ekf.msgs import typestore as ts  # noqa: E402
from biomech_ekf.nodes.ros_common import rclpy_message_class, reliable_qos  # noqa: E402


def overrides(params: dict[str, Any]) -> list[Parameter]:
    """rclpy Parameters from a name → value mapping."""
    return [Parameter(name, value=value) for name, value in params.items()]


class RosSession:
    """One rclpy Context with an executor spinning on a thread.

    ``executor``: "single" (rclpy's SingleThreadedExecutor) or "events" (what ``fusion_node``'s
    ``main()`` spins: rclpy's EventsExecutor, in timed slices). The SingleThreadedExecutor takes one
    message per ready subscription per wait: under load the IMU topic, at twice the marker rate,
    falls behind the markers' (measured: 68–164 ms in 4 of 6 runs of the end-to-end test, 18–83 % of
    the IMU samples late), which the EventsExecutor did not (0 late in 11 runs); but spun by the
    EventsExecutor the same test once saw the marker topic stall for ~0.7 s in a CI run (139 estimates
    at IMU stamps, 326 of 400 at frame stamps). Not understood yet: the tests spin "single".
    """

    def __init__(self, executor: str = "single") -> None:
        from biomech_ekf.nodes.executor import make_executor

        self.context = Context()
        rclpy.init(context=self.context, domain_id=DOMAIN_ID)
        self.executor: Any = make_executor(self.context, executor)
        self.nodes: list[Node] = []
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()

    def node(self, name: str) -> Node:
        """A plain helper node in this context (destroyed on close)."""
        node = rclpy.create_node(name, context=self.context)
        self.add(node)
        return node

    def add(self, node: Node, spin: bool = True) -> Node:
        self.nodes.append(node)
        if spin:
            self.executor.add_node(node)
        return node

    def fusion_node(self, spin: bool = True, **params: Any) -> Any:
        """A FusionNode in this context with ``params`` as parameter overrides."""
        from biomech_ekf.nodes.fusion_node import FusionNode

        node = FusionNode(parameter_overrides=overrides(params), context=self.context)
        return self.add(node, spin)

    def start(self) -> RosSession:
        if self._thread is None:
            self._thread = threading.Thread(target=self._spin, daemon=True)
            self._thread.start()
        return self

    def _spin(self) -> None:
        from biomech_ekf.nodes.executor import spin

        with contextlib.suppress(Exception):  # shutdown races end the spin
            spin(self.executor, self.context, self._stopping.is_set)

    def close(self) -> None:
        self._stopping.set()
        self.executor.shutdown(timeout_sec=5.0)
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for node in reversed(self.nodes):
            node.destroy_node()
        self.nodes.clear()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> RosSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Collector:
    """Raw subscription to ``topic``; keeps (receive monotonic s, rosbags message)."""

    def __init__(self, node: Node, topic: str, msgtype: str, depth: int = 1000) -> None:
        self.msgtype = msgtype
        self.items: list[tuple[float, Any]] = []
        self._lock = threading.Lock()
        self.subscription = node.create_subscription(
            rclpy_message_class(msgtype), topic, self._on, reliable_qos(depth), raw=True
        )

    def _on(self, raw: bytes) -> None:
        msg = ts.deserialize(raw, self.msgtype)
        with self._lock:
            self.items.append((time.monotonic(), msg))

    @property
    def messages(self) -> list[Any]:
        with self._lock:
            return [m for _, m in self.items]

    def wait_for(self, count: int, timeout_s: float = 10.0) -> bool:
        return wait_until(lambda: len(self.items) >= count, timeout_s)


def wait_until(predicate: Callable[[], bool], timeout_s: float = 10.0, period_s: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return bool(predicate())


def wait_for_subscribers(publishers: Iterable[Any], timeout_s: float = 5.0) -> bool:
    publishers = list(publishers)
    return wait_until(lambda: all(p.get_subscription_count() > 0 for p in publishers), timeout_s)


# --- driving a FusionNode without DDS ---------------------------------------------------------


def set_ros_time(node: Node, seconds: float) -> None:
    """Set the ROS time of a node created with use_sim_time (no /clock publisher around)."""
    node.get_clock().set_ros_time_override(Time(nanoseconds=round(seconds * 1e9)))


def feed(node: Any, topic: str, raw: bytes, arrival_s: float | None = None) -> None:
    """Run the subscription callback of ``topic`` on ``raw``, at ROS time ``arrival_s`` if given."""
    if arrival_s is not None:
        set_ros_time(node, arrival_s)
    node.subscriptions_by_topic[topic].callback(raw)


def feed_bag(node: Any, bag_path: Path, topics: list[str], time_shift_s: float = 0.0) -> int:
    """Every message of ``topics`` in log-time order through the node's callbacks, arrival = log time."""
    count = 0
    for topic, _, log_ns, raw in iter_raw(bag_path, topics):
        feed(node, topic, raw, log_ns / 1e9 + time_shift_s)
        count += 1
    return count


def serialize(msg: Any) -> bytes:
    return ts.serialize(msg)


def _truth_index(times: np.ndarray, truth_times: np.ndarray) -> np.ndarray:
    """Each estimate stamp's truth sample: the first at or after it (within 1 ns), clipped to the last."""
    return np.clip(np.searchsorted(truth_times, times - 1e-9), 0, len(truth_times) - 1)


def at_truth_stamps(times: np.ndarray, truth_times: np.ndarray) -> np.ndarray:
    """Which estimate stamps are truth stamps. Through DDS the others are estimates the node makes by
    design when a topic is held back (0.2 s of the marker topic seen here, the IMU going on): the IMU
    updates past ``alignment.max_delay_s`` publish at their stamps (``output.rate_hz``; the frames
    behind, late)."""
    return np.isclose(truth_times[_truth_index(times, truth_times)], times, rtol=0.0, atol=1e-6)


def angle_rms_deg(
    times: np.ndarray, positions: np.ndarray, truth_times: np.ndarray, truth: np.ndarray, columns: list[int]
) -> np.ndarray:
    """RMS (deg) of the wrapped angle error per column, estimate stamps matched to truth stamps."""
    index = _truth_index(times, truth_times)
    assert np.allclose(truth_times[index], times, atol=1e-6), "estimate stamps are not truth stamps"
    error = positions[:, columns] - truth[index][:, columns]
    error = (error + np.pi) % (2.0 * np.pi) - np.pi
    return np.degrees(np.sqrt(np.mean(error**2, axis=0)))
