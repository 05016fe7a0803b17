"""The calibration node: collect a still window live, calibrate the IMUs, write the YAML.

Inputs as the fusion node (SensorDataQoS, ``raw=True``, decoded and converted along the same
:func:`~biomech_ekf.msgs.routes.route`): ``topics.markers`` (``visualization_msgs/MarkerArray``)
and ``topics.imus`` (default ``imu/<name>`` or the model's ``topic`` per IMU). A message that
cannot be decoded or converted is counted per topic (:attr:`CalibrationNode.invalid_messages`)
and logged with the count. An empty MarkerArray (no marker visible) has no capture stamp: it is
counted (:attr:`CalibrationNode.empty_marker_frames`), logged once, and not collected.

Trigger: the ``~/calibrate`` service (``std_srvs/Trigger``), or at start-up when ``duration_s``
> 0. The window is the ``duration_s`` (service: ``duration_s`` if > 0, else
``service_duration_s``) seconds of header stamps following the first message after the trigger;
then :func:`~biomech_ekf.calibration.static.calibrate_static` runs, and, with
``functional_duration_s`` > 0, a movement window of that length follows and
:func:`~biomech_ekf.calibration.functional.calibrate_functional` calibrates the IMUs without a
cluster; with ``time_offsets`` true, the same movement window also gives each IMU's clock offset
from the markers' (:func:`~biomech_ekf.calibration.time_offset.estimate_time_offsets`). The
result is written to ``output_file``, published as a one-screen summary on ``~/result``
(``std_msgs/String``, transient local: a late subscriber still gets it) and returned by the
service (success + summary, or failure + reason).
"""

from __future__ import annotations

import threading
import time
from typing import Any

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from std_srvs.srv import Trigger

from biomech_ekf.calibration import (
    Calibration,
    FunctionalConfig,
    StaticConfig,
    StaticResult,
    WindowCollector,
    calibrate_functional,
    calibrate_static,
    combine,
    save_calibration,
)
from biomech_ekf.calibration.time_offset import (
    TimeOffset,
    apply_time_offsets,
    estimate_time_offsets,
    shifted_imu_samples,
)
from biomech_ekf.errors import BiomechEkfError, ConfigError
from biomech_ekf.measurements import MarkerFrame, Measurement
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.msgs import routes
from biomech_ekf.msgs import typestore as ts
from biomech_ekf.nodes.ros_common import now_s, rclpy_message_class, run_node, sensor_qos
from biomech_ekf.pipeline.parameters import default_model_file

NODE_NAME = "calibration_node"

#: name -> (default, description)
PARAMETERS: dict[str, tuple[Any, str]] = {
    "model_file": ("", "Model YAML; empty = the default full-body model."),
    "output_file": ("calibration.yaml", "Where the calibration YAML is written."),
    "duration_s": (0.0, "Still window length (s); > 0 also calibrates once at start-up."),
    "service_duration_s": (3.0, "Still window length (s) of ~/calibrate when duration_s is 0."),
    "functional_duration_s": (0.0, "Movement window after the still one (s); 0 = static only."),
    "time_offsets": (
        False,
        "Also find each IMU's clock offset from the markers' in the movement window (functional_duration_s > 0).",
    ),
    "timeout_s": (5.0, "Give up when the window has not completed this long after its nominal end (s)."),
    "topics.markers": ("markers", "visualization_msgs/MarkerArray input topic."),
    "topics.imus": ([""], "sensor_msgs/Imu topics; empty = 'imu/<name>' for every IMU of the model."),
    "qos_depth": (50, "SensorDataQoS history depth of every subscription."),
    "markers.zero_is_occluded": (False, "Treat a marker at exactly (0, 0, 0) as occluded."),
    "static.max_marker_motion_m": (0.005, "Largest marker motion in the still window (m)."),
    "static.max_gyro_std_rad_s": (0.02, "Largest gyro spread in the still window (rad/s)."),
    "static.heading": ("segment", "IMUs without cluster: 'segment' (gravity + model heading) or 'message'."),
    "static.min_duration_s": (
        StaticConfig.min_duration_s,
        "Marker frames of the still window spanning less: refused (s).",
    ),
    "static.recommended_duration_s": (
        StaticConfig.recommended_duration_s,
        "Marker frames of the still window spanning less: a warning (s).",
    ),
}


def result_qos() -> QoSProfile:
    """Reliable, transient local, depth 1: the latest result reaches late subscribers."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


class CalibrationNode(Node):
    """Collects windows and calibrates; ConfigError / ModelError for unusable parameters."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        for name, (default, description) in PARAMETERS.items():
            self.declare_parameter(name, default, _descriptor(description))
        self.values = {name: self.get_parameter(name).value for name in PARAMETERS}
        self.model = BodyModel.load(self.values["model_file"] or str(default_model_file()))
        if self.values["static.heading"] not in ("segment", "message"):
            raise ConfigError(f"static.heading = {self.values['static.heading']!r}: use 'segment' or 'message'.")
        self._lock = threading.Lock()
        self._collector: WindowCollector | None = None
        self._movement: WindowCollector | None = None
        self._static: StaticResult | None = None
        self._deadline = 0.0
        self._done = threading.Event()
        self._outcome: tuple[bool, str] = (False, "")
        self.last_calibration: Calibration | None = None
        inputs = MutuallyExclusiveCallbackGroup()
        self.subscriptions_by_topic: dict[str, Any] = {}
        self._pub = self.create_publisher(String, "~/result", result_qos())
        depth = int(self.values["qos_depth"])
        zero = bool(self.values["markers.zero_is_occluded"])
        self.invalid_messages: dict[str, int] = {}
        self.empty_marker_frames = 0
        self._subscribe(self.values["topics.markers"], ts.MARKER_ARRAY, depth, inputs, zero_is_occluded=zero)
        imu_topics = [t for t in (self.values["topics.imus"] or []) if t] or [s.input_topic for s in self.model.imus]
        for topic in imu_topics:
            self._subscribe(topic, ts.IMU, depth, inputs)
        self.create_timer(0.1, self._on_timer, callback_group=inputs)
        self.create_service(Trigger, "~/calibrate", self._on_calibrate, callback_group=ReentrantCallbackGroup())
        self.get_logger().info(
            f"calibration of model '{self.model.name}' ({len(self.model.imus)} IMUs) from "
            f"{self.values['topics.markers']} and {', '.join(imu_topics)}; call ~/calibrate"
        )
        if float(self.values["duration_s"]) > 0.0:
            self.start()

    def _subscribe(self, topic: str, msgtype: str, depth: int, group: Any, **options: Any) -> None:
        resolved = self.resolve_topic_name(topic)
        route = routes.route(resolved, msgtype, **options)

        def callback(raw: bytes) -> None:
            try:
                measurement = route.measurement(raw, now_s(self))
            except Exception as exc:  # a bad message never stops the node: counted and logged
                count = self.invalid_messages[resolved] = self.invalid_messages.get(resolved, 0) + 1
                self.get_logger().warning(
                    f"{resolved}: invalid {msgtype} ignored ({count} so far): {exc}", throttle_duration_sec=5.0
                )
                return
            if isinstance(measurement, MarkerFrame) and measurement.stamped_at_arrival:
                self.empty_marker_frames += 1
                if self.empty_marker_frames == 1:
                    self.get_logger().warning(f"{resolved}: empty MarkerArray (no marker visible): not collected")
                return
            self.add(measurement)

        self.subscriptions_by_topic[resolved] = self.create_subscription(
            rclpy_message_class(msgtype), resolved, callback, sensor_qos(depth), raw=True, callback_group=group
        )

    # ------------------------------------------------------------------ collection
    def start(self) -> bool:
        """Begin collecting a still window; False when one is already being collected."""
        with self._lock:
            if self._collector is not None or self._movement is not None:
                return False
            duration = float(self.values["duration_s"]) or float(self.values["service_duration_s"])
            self._collector = WindowCollector(duration)
            self._deadline = time.monotonic() + duration + float(self.values["timeout_s"])
            self._done.clear()
        self.get_logger().info(f"calibration: stand still for {duration:.1f} s")
        return True

    def add(self, measurement: Measurement) -> None:
        with self._lock:
            collector = self._collector or self._movement
            if collector is not None:
                collector.add(measurement)

    def _on_timer(self) -> None:
        with self._lock:
            collector = self._collector or self._movement
            if collector is None:
                return
            if not collector.complete:
                if time.monotonic() > self._deadline:
                    self._collector = self._movement = None
                    what = "no marker or IMU message arrived" if collector.start_s is None else "the stamps stopped"
                    self._finish(False, f"calibration failed: {what} before the window completed; check the topics")
                return
            window = collector.result()
            still = collector is self._collector
            self._collector = None
            if still:
                self._movement = None
        try:
            if still:
                self._calibrate_still(window)
            else:
                self._calibrate_movement(window)
        except BiomechEkfError as exc:
            with self._lock:
                self._movement = None
            self._finish(False, f"calibration failed: {exc}")

    def _calibrate_still(self, window: Any) -> None:
        cfg = StaticConfig(
            max_marker_motion_m=float(self.values["static.max_marker_motion_m"]),
            max_gyro_std_rad_s=float(self.values["static.max_gyro_std_rad_s"]),
            heading=str(self.values["static.heading"]),
            min_duration_s=float(self.values["static.min_duration_s"]),
            recommended_duration_s=float(self.values["static.recommended_duration_s"]),
        )
        static = self._static = calibrate_static(self.model, window.marker_frames, window.imu_samples, cfg)
        movement = float(self.values["functional_duration_s"])
        if movement > 0.0 and (static.without_cluster() or self.values["time_offsets"]):
            with self._lock:
                self._movement = WindowCollector(movement)
                self._deadline = time.monotonic() + movement + float(self.values["timeout_s"])
            moving = ", ".join(static.without_cluster()) or "every IMU's segment"
            self.get_logger().info(
                f"calibration: still window done; now move {moving} back and forth about all axes for {movement:.1f} s"
            )
            return
        self._write(combine(self.model, static))

    def _calibrate_movement(self, window: Any) -> None:
        static = self._static
        assert static is not None
        with self._lock:
            self._movement = None
        placed = static.apply_markers(self.model)
        offsets: dict[str, TimeOffset] = {}
        if self.values["time_offsets"]:
            offsets = estimate_time_offsets(placed, window.marker_frames, window.imu_samples, static.gyro_bias)
        functional = None
        if static.without_cluster():
            functional = calibrate_functional(
                placed,
                window.marker_frames,
                shifted_imu_samples(placed, window.imu_samples, offsets),
                FunctionalConfig(),
                gyro_bias_rad_s=static.gyro_bias,
                imus=static.without_cluster(),
            )
        calibration = combine(self.model, static, functional)
        if self.values["time_offsets"]:
            apply_time_offsets(calibration, offsets, (window.start_s, window.end_s))
        self._write(calibration)

    def _write(self, calibration: Calibration) -> None:
        path = save_calibration(calibration, str(self.values["output_file"]))
        self.last_calibration = calibration
        self._finish(True, f"written to {path}\n{calibration.summary()}")

    def _finish(self, success: bool, message: str) -> None:
        self._pub.publish(String(data=("OK " if success else "FAILED ") + message))
        (self.get_logger().info if success else self.get_logger().error)(message)
        self._outcome = (success, message)
        self._done.set()

    # ------------------------------------------------------------------ service
    def _on_calibrate(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if not self.start():
            response.success, response.message = False, "a calibration is already running"
            return response
        total = (
            float(self.values["duration_s"] or self.values["service_duration_s"])
            + float(self.values["functional_duration_s"])
            + 2.0 * float(self.values["timeout_s"])
        )
        if not self._done.wait(timeout=total):
            response.success, response.message = False, "calibration did not finish in time"
            return response
        response.success, response.message = self._outcome
        return response


def _descriptor(description: str) -> Any:
    from rcl_interfaces.msg import ParameterDescriptor

    return ParameterDescriptor(description=description, dynamic_typing=True)


def main(args: list[str] | None = None) -> None:
    """Console script ``calibration_node``: exit code 2 when the parameters cannot be used."""
    # Two threads: the ~/calibrate service waits while the subscriptions collect the window.
    run_node(NODE_NAME, CalibrationNode, lambda: MultiThreadedExecutor(num_threads=2), args=args)


if __name__ == "__main__":
    main()
