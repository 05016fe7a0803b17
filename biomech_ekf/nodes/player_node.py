"""``play``: publish a rosbag2 recording with its recorded timing, without ``ros2 bag``.

Every message goes out as the CDR bytes stored in the bag (no decoding), on its topic, through
an rclpy publisher of the rosidl class of its type (reliable, so it reaches reliable and
best-effort subscribers alike). ``--rate`` scales the timing, ``--loop`` repeats the bag,
``--clock`` publishes ``/clock`` (``rosgraph_msgs/Clock``) with the log time, at every message
and at least every 10 ms of bag time, for nodes running with ``use_sim_time``.

``mocap4r2_msgs/Markers`` topics: when the ``mocap4r2_msgs`` Python package is not installed,
their messages are decoded with the rosbags type store, converted to
``visualization_msgs/MarkerArray`` and published on ``--marker-topic`` (default ``/markers``).
Topics of other types without an installed Python package are skipped with a warning.

Start: ``--wait-subscribers N`` waits until N subscriptions (the fusion node, a recorder, ...)
have matched the publisher of ``--marker-topic`` before the first message, for at most
``--wait-timeout`` seconds (then exit code 2 with the reason); without it, play starts after a
fixed :data:`DISCOVERY_PAUSE_S`, and the first messages may reach no one.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from biomech_ekf.bag.reader import BagReader, iter_raw
from biomech_ekf.cli.arguments import DISCOVERY_PAUSE_S, WAIT_TIMEOUT_S, add_wait_arguments
from biomech_ekf.errors import BiomechEkfError
from biomech_ekf.msgs import conversions as cv
from biomech_ekf.msgs import typestore as ts
from biomech_ekf.nodes.ros_common import rclpy_message_class, reliable_qos

CLOCK = "rosgraph_msgs/msg/Clock"
CLOCK_PERIOD_S = 0.01
WAIT_PERIOD_S = 0.01


class SubscriberTimeoutError(BiomechEkfError):
    """``--wait-subscribers``: not enough subscriptions matched the marker topic in time."""


def _mocap4r2_to_marker_array(raw: bytes) -> bytes:
    frame = cv.marker_frame_from_mocap4r2(ts.deserialize(raw, ts.MOCAP4R2_MARKERS))
    msg = cv.marker_array_msg(cv.stamp_from_seconds(frame.stamp_s), frame.labels, frame.positions_m, frame.frame_id)
    return ts.serialize(msg)


class BagPlayer(Node):
    """Publishers for the topics of one bag, and :meth:`play` to send its messages."""

    def __init__(
        self,
        bag_path: str | Path,
        topics: Iterable[str] | None = None,
        *,
        clock: bool = False,
        marker_topic: str = "/markers",
        qos_depth: int = 100,
        context: Any = None,
        node_name: str = "biomech_ekf_player",
    ) -> None:
        super().__init__(node_name, context=context)
        self.bag_path = Path(bag_path)
        with BagReader(self.bag_path) as bag:
            types = bag.contents.topic_types
            self.start_ns = bag.contents.start_ns
        wanted = list(types) if topics is None else list(topics)
        missing = [t for t in wanted if t not in types]
        if missing:
            self.destroy_node()
            raise BiomechEkfError(f"topics {missing} are not in bag {self.bag_path}; it has {sorted(types)}")
        qos = reliable_qos(qos_depth)
        self.topics: list[str] = []
        self._routes: dict[str, tuple[Any, Callable[[bytes], bytes] | None]] = {}
        publishers: dict[tuple[str, str], Any] = {}

        def publisher(msg_class: Any, topic: str) -> Any:
            key = (topic, f"{msg_class.__module__}.{msg_class.__name__}")
            if key not in publishers:
                publishers[key] = self.create_publisher(msg_class, topic, qos)
            return publishers[key]

        for topic in wanted:
            msgtype = types[topic]
            try:
                msg_class = rclpy_message_class(msgtype)
            except ImportError:
                if msgtype == ts.MOCAP4R2_MARKERS:
                    marker_class = rclpy_message_class(ts.MARKER_ARRAY)
                    self._routes[topic] = (publisher(marker_class, marker_topic), _mocap4r2_to_marker_array)
                    self.get_logger().info(
                        f"{topic} [{msgtype}]: mocap4r2_msgs is not installed, published as "
                        f"visualization_msgs/MarkerArray on {marker_topic}"
                    )
                else:
                    self.get_logger().warning(f"{topic} [{msgtype}]: no Python package for this type, skipped")
                continue
            self._routes[topic] = (publisher(msg_class, topic), None)
        self.topics = sorted(self._routes)
        self.marker_topic = marker_topic
        self._clock_pub = self.create_publisher(rclpy_message_class(CLOCK), "/clock", qos) if clock else None
        self._clock_class = ts.message_class(CLOCK)
        self.published = 0
        self._clock_step_s = CLOCK_PERIOD_S
        self.conversion_errors = 0

    @property
    def publishers_by_topic(self) -> dict[str, Any]:
        return {topic: pub for topic, (pub, _) in self._routes.items()}

    def wait_for_subscribers(self, count: int, timeout_s: float = WAIT_TIMEOUT_S) -> int:
        """Wait until ``count`` subscriptions have matched the marker topic's publisher; returns
        how many did. SubscriberTimeoutError after ``timeout_s`` (or when the bag publishes nothing on
        the marker topic), naming the topic and what to do."""
        topic = self.resolve_topic_name(self.marker_topic)
        publisher = next((pub for pub, _ in self._routes.values() if pub.topic_name == topic), None)
        if publisher is None:
            raise SubscriberTimeoutError(
                f"--wait-subscribers: this bag publishes nothing on {self.marker_topic} (topics: "
                f"{', '.join(self.topics)}); give the marker topic with --marker-topic"
            )
        deadline = time.monotonic() + timeout_s
        while (matched := publisher.get_subscription_count()) < count:
            if time.monotonic() >= deadline or not self.context.ok():
                raise SubscriberTimeoutError(
                    f"--wait-subscribers {count}: {matched} subscription(s) on {self.marker_topic} after "
                    f"{timeout_s:g} s; start the subscribers (same ROS_DOMAIN_ID) or lower the count"
                )
            time.sleep(WAIT_PERIOD_S)
        return matched

    def publish_clock(self, ns: int) -> None:
        if self._clock_pub is not None:
            self._clock_pub.publish(ts.serialize(self._clock_class(clock=cv.stamp_from_ns(ns))))

    def _wait(self, target_wall: float, to_ns: int, bag_ns_at: Callable[[float], int], stop: threading.Event) -> None:
        """Sleep until ``target_wall``; with a clock, tick /clock every 10 ms of bag time meanwhile."""
        while not stop.is_set():
            remaining = target_wall - time.monotonic()
            if remaining <= 0.0:
                return
            if self._clock_pub is None:
                stop.wait(remaining)
                return
            stop.wait(min(remaining, self._clock_step_s))
            self.publish_clock(min(to_ns, bag_ns_at(time.monotonic())))

    def play(
        self,
        rate: float = 1.0,
        loop: bool = False,
        stop: threading.Event | None = None,
        on_publish: Callable[[str, int], None] | None = None,
    ) -> int:
        """Publish the bag (``loop``: until ``stop`` is set or the context shuts down).

        ``on_publish(topic, log time ns)`` is called right after each message is published
        (latency measurements).
        """
        if not rate > 0.0:
            raise ValueError(f"rate {rate} must be > 0")
        stop = stop or threading.Event()
        count = 0
        monotonic = time.monotonic
        ok = self.context.ok
        # (publish, convert) per topic, the bound method resolved once: 2700 messages/s of the
        # full body leave a few µs of Python per message.
        routes = {topic: (pub.publish, convert) for topic, (pub, convert) in self._routes.items()}
        clock = self._clock_pub is not None
        while not stop.is_set() and ok():
            wall_start = monotonic()
            last_ns = self.start_ns
            current_ns: int | None = None  # the log time whose wait (and stop check) is done
            self._clock_step_s = CLOCK_PERIOD_S / rate

            def bag_ns_at(wall: float, wall_start: float = wall_start) -> int:
                return self.start_ns + int((wall - wall_start) * rate * 1e9)

            stopped = False
            for topic, _, log_ns, raw in iter_raw(self.bag_path, self.topics):
                if log_ns != current_ns:
                    # once per log time (the 13 IMUs of a sample share it): stop, wait, /clock
                    if stop.is_set() or not ok():
                        stopped = True
                        break
                    target = wall_start + (log_ns - self.start_ns) / 1e9 / rate
                    if target > monotonic():
                        self._wait(target, log_ns, bag_ns_at, stop)
                    if clock and (log_ns > last_ns or count == 0):
                        self.publish_clock(log_ns)
                    last_ns = max(last_ns, log_ns)
                    current_ns = log_ns
                publish, convert = routes[topic]
                if convert is not None:
                    try:
                        raw = convert(raw)
                    except Exception as exc:  # an undecodable message is skipped, not fatal
                        self.conversion_errors += 1
                        if self.conversion_errors == 1:
                            self.get_logger().warning(f"{topic}: message not converted ({exc}); skipped")
                        continue
                publish(raw)
                count += 1
                if on_publish is not None:
                    on_publish(topic, log_ns)
            if not loop or stopped:
                break
        self.published += count
        return count


def play_bag(
    bag_path: str | Path,
    rate: float = 1.0,
    loop: bool = False,
    clock: bool = False,
    topics: Iterable[str] | None = None,
    marker_topic: str = "/markers",
    wait_subscribers: int = 0,
    wait_timeout_s: float = WAIT_TIMEOUT_S,
) -> int:
    """Play a bag (what ``biomech-ekf play`` and ``play`` run); returns the messages published.

    ``wait_subscribers`` > 0: first wait for that many subscriptions on ``marker_topic``
    (:meth:`BagPlayer.wait_for_subscribers`); else a fixed discovery pause."""
    owns = not rclpy.ok()
    if owns:
        rclpy.init()
    player: BagPlayer | None = None
    try:
        player = BagPlayer(bag_path, topics, clock=clock, marker_topic=marker_topic)
        if wait_subscribers > 0:
            matched = player.wait_for_subscribers(wait_subscribers, wait_timeout_s)
            player.get_logger().info(f"{matched} subscription(s) on {marker_topic}")
        else:
            time.sleep(DISCOVERY_PAUSE_S)  # let discovery match the subscribers before the first message
        player.get_logger().info(
            f"playing {bag_path} at rate {rate:g}{' in a loop' if loop else ''}"
            f"{' with /clock' if clock else ''}: {', '.join(player.topics)}"
        )
        return player.play(rate=rate, loop=loop)
    except (KeyboardInterrupt, ExternalShutdownException):
        return player.published if player is not None else 0
    finally:
        if player is not None:
            player.destroy_node()
        if owns:
            rclpy.try_shutdown()


def main(argv: list[str] | None = None) -> None:
    """Console script ``play BAG [--rate R] [--loop] [--clock] [--topics T ...]``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = argparse.ArgumentParser(prog="play", description=__doc__.splitlines()[0])
    parser.add_argument("bag", help="rosbag2 directory (sqlite3 or mcap)")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    parser.add_argument("--loop", action="store_true", help="repeat the bag until interrupted")
    parser.add_argument("--clock", action="store_true", help="publish /clock with the log time")
    parser.add_argument("--topics", nargs="+", default=None, help="topics to play (default all)")
    parser.add_argument("--marker-topic", default="/markers", help="MarkerArray topic for mocap4r2 markers")
    add_wait_arguments(parser)
    args = parser.parse_args(remove_ros_args(["play", *argv])[1:])
    rclpy.init(args=["play", *argv])
    try:
        play_bag(
            args.bag,
            args.rate,
            args.loop,
            args.clock,
            args.topics,
            args.marker_topic,
            args.wait_subscribers,
            args.wait_timeout,
        )
    except (BiomechEkfError, ValueError) as exc:
        get_logger("play").fatal(str(exc))
        sys.exit(2)
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
