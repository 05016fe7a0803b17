"""The live fusion node: subscriptions → ONE :class:`~biomech_ekf.pipeline.pipeline.Pipeline` → outputs.

Inputs (SensorDataQoS, depth ``qos_depth``; every message taken as CDR bytes, ``raw=True``,
decoded, converted and counted along its route, :func:`biomech_ekf.msgs.routes.route`):

- ``topics.markers``: ``visualization_msgs/MarkerArray``; an empty one (no marker visible) is an
  occluded frame stamped with its arrival time, so the estimate goes on through a total marker loss;
- ``topics.mocap4r2_markers`` (optional): ``mocap4r2_msgs/Markers`` (needs the rclpy package
  ``mocap4r2_msgs`` to subscribe; without it the topic is skipped with a warning);
- ``topics.imus`` (default ``imu/<name>``, or the model's ``topic``, per model IMU):
  ``sensor_msgs/Imu``; the IMU is found from the topic mapping of the model, else from
  ``header.frame_id``;
- ``force_plates.<name>.topic`` per plate of ``force_plates.names``: ``geometry_msgs/WrenchStamped``.

Arrival time is the node clock (ROS time under ``use_sim_time``). A 50 Hz timer calls
``Pipeline.poll`` so ``alignment.max_delay_s`` / ``alignment.sensor_timeout_s`` release data
while a source is silent.

Outputs: ``joint_states`` (``sensor_msgs/JointState``: z, ż, τ; per marker frame, or at
``publish_rate_hz`` from the latest estimate), ``joint_state_full`` (``trajectory_msgs/
JointTrajectory``, one point with accelerations), ``estimated_markers`` (``MarkerArray`` in
``frames.world``), ``joint_state_std`` (``sensor_msgs/JointState``: std of z, ż, τ of what is
published; fixed-lag smoothed with ``smoothing.lag_s`` > 0), ``/diagnostics`` at 1 Hz. Services
``~/reset`` and ``~/load_calibration`` (``std_srvs/Trigger``). Noise parameters (``runtime`` in
the table) change while running; the others are refused with the reason.

Invalid parameters: :class:`~biomech_ekf.errors.ConfigError` from :class:`FusionNode`;
``main()`` logs the reason on one line and exits with code 2.

``main()`` spins rclpy's ``EventsExecutor`` (see :mod:`biomech_ekf.nodes.executor`;
``BIOMECH_EKF_EXECUTOR=single`` for the SingleThreadedExecutor).
"""

from __future__ import annotations

import gc
import math
import sys
import threading
from collections import deque
from collections.abc import Callable
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from biomech_ekf.calibration.calibration_file import load_calibration
from biomech_ekf.errors import ConfigError
from biomech_ekf.measurements import Estimate
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.msgs import conversions as cv
from biomech_ekf.msgs import routes
from biomech_ekf.msgs import typestore as ts
from biomech_ekf.msgs.cdr_templates import EstimateEncoder
from biomech_ekf.msgs.routes import Route
from biomech_ekf.nodes.executor import make_executor, spin
from biomech_ekf.nodes.ros_common import (
    NS_PER_S,
    declare_plate_parameters,
    declare_table,
    now_s,
    parameter_names_overridden,
    parameter_values,
    plain_value,
    rclpy_message_class,
    reliable_qos,
    run_node,
    sensor_qos,
)
from biomech_ekf.pipeline import diagnostics
from biomech_ekf.pipeline.diagnostics import DiagnosticEntry, InputCounters
from biomech_ekf.pipeline.parameters import (
    PARAMETERS,
    check_values,
    default_model_file,
    filter_config,
    load_parameter_yaml,
    pipeline_config,
)
from biomech_ekf.pipeline.pipeline import Pipeline, Variant

NODE_NAME = "fusion_node"
POLL_RATE_HZ = 50.0
DIAGNOSTICS_PERIOD_S = 1.0

_TABLE = {p.name: p for p in PARAMETERS}
_RUNTIME = frozenset(p.name for p in PARAMETERS if p.runtime)


class FusionNode(Node):
    """The fusion node; raises ConfigError / ModelError for parameters it cannot start with."""

    def __init__(
        self,
        *,
        parameter_overrides: list[Parameter] | None = None,
        context: Any = None,
        cli_args: list[str] | None = None,
        namespace: str | None = None,
        node_name: str = NODE_NAME,
    ) -> None:
        super().__init__(
            node_name,
            context=context,
            cli_args=cli_args,
            namespace=namespace,
            parameter_overrides=parameter_overrides,
        )
        self._lock = threading.RLock()
        self.estimate_sink: Callable[[Estimate], None] | None = None  # tests / embedding: every estimate
        self.logged_warnings: deque[str] = deque(maxlen=200)  # what was logged as a warning, newest last
        self.latest_estimate: Estimate | None = None
        self.invalid_messages: dict[str, int] = {}
        self.internal_errors = 0
        try:
            self._setup()
        except BaseException:
            self.destroy_node()
            raise

    # ------------------------------------------------------------------ set-up
    def _setup(self) -> None:
        declare_table(self)
        plates = [n for n in (self.get_parameter("force_plates.names").value or []) if n]
        declare_plate_parameters(self, plates)
        declared = set(self._parameters)
        for name in parameter_names_overridden(self):
            if name not in declared and not name.startswith("qos_overrides."):
                self._warn(f"parameter '{name}' is not one of {self.get_name()}: ignored (see config/fusion.yaml)")
        self.values = check_values(parameter_values(self))
        config = pipeline_config(self.values)
        model_file = self.values["model_file"] or str(default_model_file())
        model = self.base_model = BodyModel.load(model_file)
        bias: dict[str, Any] = {}
        if self.values["calibration_file"]:
            model, bias, warnings = load_calibration(self.values["calibration_file"], model).apply(model)
            for warning in warnings:
                self._warn(warning)
        self.pipeline = Pipeline(model, config, bias)
        self.model_file = model_file
        self.world_frame = self.values["frames.world"]
        self._encoder = EstimateEncoder(self.world_frame)  # the output bytes, as replay writes them

        out = reliable_qos(10)
        self._pub_joint_states = self.create_publisher(JointState, "joint_states", out)
        self._pub_full = self.create_publisher(JointTrajectory, "joint_state_full", out)
        self._pub_markers = self.create_publisher(MarkerArray, "estimated_markers", out)
        self._pub_std = self.create_publisher(JointState, "joint_state_std", out)
        self._pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", out)

        self.routes: dict[str, Route] = {}
        self.subscriptions_by_topic: dict[str, Any] = {}
        self._create_inputs(config)

        self._rate_counts: dict[str, int] = {}
        self._rates: dict[str, float] = {}
        self._rate_time = now_s(self)
        self._reported_jumps = 0
        self._poll_timer = self.create_timer(1.0 / POLL_RATE_HZ, self._on_poll)
        self._diagnostics_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self._on_diagnostics)
        rate = float(self.values["publish_rate_hz"])
        self._rate_timer = self.create_timer(1.0 / rate, self._on_publish_rate) if rate > 0 else None

        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_service(Trigger, "~/load_calibration", self._on_load_calibration)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        # The first /diagnostics now, not 1 s into the data: building the rosbags type store and
        # its DiagnosticArray classes takes ~0.2 s once, which would stall the first second's messages.
        self._on_diagnostics()
        self.get_logger().info(
            f"fusing {config.variant.value} on model '{model.name}' ({model.n} coordinates, "
            f"{len(model.markers)} markers, {len(model.imus)} IMUs) from {model_file}; inputs: "
            + ", ".join(sorted(self.routes))
        )

    def _create_inputs(self, config: Any) -> None:
        depth = int(self.values["qos_depth"])
        zero = bool(self.values["markers.zero_is_occluded"])
        self._subscribe(self.values["topics.markers"], ts.MARKER_ARRAY, depth, zero_is_occluded=zero)
        if self.values["topics.mocap4r2_markers"]:
            self._subscribe(self.values["topics.mocap4r2_markers"], ts.MOCAP4R2_MARKERS, depth, zero_is_occluded=zero)
        model = self.pipeline.model
        imu_topics = self.values["topics.imus"] or [spec.input_topic for spec in model.imus]
        if config.variant is Variant.MARKERS:
            imu_topics = []  # as the offline replay: a markers-only filter takes no IMU input
        for topic in imu_topics:
            self._subscribe(topic, ts.IMU, depth)
        for topic, plate in config.plate_by_source.items():
            self._subscribe(
                self.values.get(f"force_plates.{plate}.topic") or topic, ts.WRENCH_STAMPED, depth, plate=plate
            )

    def _subscribe(self, topic: str, msgtype: str, depth: int, **options: Any) -> None:
        """Subscribe (raw CDR) to ``topic`` along its :func:`~biomech_ekf.msgs.routes.route`."""
        resolved = self.resolve_topic_name(topic)
        if resolved in self.routes:
            self._warn(f"topic {resolved} is configured twice: subscribed once")
            return
        try:
            msg_class = rclpy_message_class(msgtype)
        except ImportError as exc:
            self._warn(
                f"{resolved} [{msgtype}]: no Python package for this type is installed ({exc}): that input is off"
            )
            return
        route = routes.route(resolved, msgtype, **options)
        self.routes[resolved] = route
        self.subscriptions_by_topic[resolved] = self.create_subscription(
            msg_class, resolved, self._callback(route), sensor_qos(depth), raw=True
        )

    # ------------------------------------------------------------------ input
    def _callback(self, route: Route) -> Callable[[bytes], None]:
        """The subscription callback of ``route``: decode, convert, push, deliver.

        2700 messages/s on the full-body model: everything that does not change per message (the
        clock, the converter, the bound methods) is resolved here, not in the callback.
        """
        now_ns = self.get_clock().now  # the node clock (ROS time under use_sim_time)
        decode, convert = route.decode, route.convert
        lock, deliver, invalid, internal_error = self._lock, self._deliver, self._invalid, self._internal_error

        def on_message(raw: bytes) -> None:
            arrival = now_ns().nanoseconds / NS_PER_S  # = now_s(self)
            try:
                measurement = convert(decode(raw), arrival)
            except Exception as exc:  # a bad message never stops the node: counted and logged
                invalid(route, exc)
                return
            with lock:
                pipeline = self.pipeline
                try:
                    estimates = pipeline.push(measurement, arrival)
                except Exception as exc:
                    internal_error(exc)
                    return
                if estimates or pipeline.warnings:
                    deliver(estimates)

        return on_message

    def _invalid(self, route: Route, exc: Exception) -> None:
        with self._lock:
            count = diagnostics.record_invalid(self.pipeline.stats, self.invalid_messages, route.source)
        if count == 1 or count % 1000 == 0:
            self._warn(f"{route.topic}: invalid {route.msgtype} ignored ({count} so far): {exc}")

    def _internal_error(self, exc: Exception) -> None:
        self.internal_errors += 1
        if self.internal_errors == 1 or self.internal_errors % 1000 == 0:
            self.get_logger().error(f"pipeline error ({self.internal_errors} so far): {type(exc).__name__}: {exc}")

    def _on_poll(self) -> None:
        with self._lock:
            try:
                estimates = self.pipeline.poll(now_s(self))
            except Exception as exc:
                self._internal_error(exc)
                return
            self._deliver(estimates)

    # ------------------------------------------------------------------ output
    def _deliver(self, estimates: list[Estimate]) -> None:
        if estimates and not self.context.ok():  # shutting down (SIGINT): the publishers are gone
            return
        for estimate in estimates:
            self.latest_estimate = estimate
            self._publish_estimate(estimate)
            if self.estimate_sink is not None:
                self.estimate_sink(estimate)
        self._drain_warnings()

    def _drain_warnings(self) -> None:
        warnings = self.pipeline.warnings
        while warnings:
            self._warn(warnings.pop(0))

    def _warn(self, message: str) -> None:
        self.logged_warnings.append(message)
        self.get_logger().warning(message)

    def _publish_estimate(self, estimate: Estimate) -> None:
        encoder = self._encoder
        if self._rate_timer is None:
            self._pub_joint_states.publish(encoder.joint_states(estimate))
        if self._pub_full.get_subscription_count():
            self._pub_full.publish(encoder.joint_state_full(estimate))
        if estimate.marker_positions_m.size and self._pub_markers.get_subscription_count():
            self._pub_markers.publish(encoder.estimated_markers(estimate))
        if self._pub_std.get_subscription_count():
            self._pub_std.publish(encoder.joint_state_std(estimate))

    def _on_publish_rate(self) -> None:
        estimate = self.latest_estimate
        if estimate is not None:
            self._pub_joint_states.publish(self._encoder.joint_states(estimate))

    # ------------------------------------------------------------------ diagnostics
    def _update_rates(self, now: float) -> None:
        dt = now - self._rate_time
        sources = self.pipeline.stats.sources
        if dt > 0.0 and math.isfinite(dt):
            for name, counters in sources.items():
                self._rates[name] = (counters.received - self._rate_counts.get(name, 0)) / dt
        self._rate_counts = {name: c.received for name, c in sources.items()}
        self._rate_time = now

    def diagnostic_statuses(self, now: float | None = None) -> list[DiagnosticEntry]:
        """(name, level, message, values) of every source and of the filter."""
        with self._lock:
            return self._statuses(now_s(self) if now is None else now)

    def _statuses(self, now: float) -> list[DiagnosticEntry]:
        inputs = InputCounters(
            expected_sources=[r.source for r in self.routes.values()],
            rates_hz=self._rates,
            invalid_messages=self.invalid_messages,
            internal_errors=self.internal_errors,
            reported_clock_jumps=self._reported_jumps,
        )
        return diagnostics.statuses(self.pipeline, now, inputs, prefix=self.get_name())

    def _on_diagnostics(self) -> None:
        now = now_s(self)
        with self._lock:
            self._update_rates(now)
            statuses = self._statuses(now)
            self._reported_jumps = self.pipeline.stats.clock_jumps
        msg = cv.diagnostic_array_msg(now, statuses, hardware_id=self.pipeline.model.name)
        self._pub_diagnostics.publish(ts.serialize(msg))

    # ------------------------------------------------------------------ services
    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            self.pipeline.reset("reset requested (~/reset)")
        self.get_logger().info("filter reset on request: re-initialising from the next marker frame")
        response.success = True
        response.message = "filter reset: re-initialising from the next marker frame"
        return response

    def _on_load_calibration(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        path = str(self.get_parameter("calibration_file").value or "")
        if not path:
            response.success = False
            response.message = "calibration_file is empty: nothing to load"
            return response
        try:
            calibration = load_calibration(path, self.base_model)
            model, bias, warnings = calibration.apply(self.base_model)  # as at start, from the model file
            placed = {m.label: m.position_m for m in model.placed_markers() if m.position_m is not None}
            with self._lock:
                self.pipeline.set_calibration(model.imus, bias, placed)
            for warning in warnings:
                self._warn(warning)
        except Exception as exc:  # the service reports every failure, the node keeps running
            response.success = False
            response.message = f"calibration {path} not loaded: {exc}"
            self.get_logger().error(response.message)
            return response
        response.success = True
        response.message = (
            f"calibration {path} loaded ({len(calibration.imus)} IMUs, {len(calibration.markers)} markers placed)"
        )
        self.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------------ parameters
    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        changes: dict[str, Any] = {}
        for parameter in parameters:
            name = parameter.name
            if name in _RUNTIME:
                changes[name] = plain_value(parameter.value)
            elif name in _TABLE or name.startswith("force_plates."):
                return SetParametersResult(
                    successful=False, reason=f"{name} is read at start only; restart the node to change it"
                )
        if not changes:
            return SetParametersResult(successful=True)
        try:
            values = check_values({**self.values, **changes})
            config = filter_config(values)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        with self._lock:
            self.pipeline.set_filter_config(config)
            self.values = values
        self.get_logger().info("filter settings changed: " + ", ".join(f"{k} = {v!r}" for k, v in changes.items()))
        return SetParametersResult(successful=True)


def params_file_arguments(argv: list[str]) -> list[str]:
    """The files named by ``--params-file FILE`` on a node command line."""
    return [argv[i + 1] for i, token in enumerate(argv[:-1]) if token == "--params-file"]


def main(args: list[str] | None = None) -> None:
    """Console script ``fusion_node``: exit code 2 when the parameters cannot be used.

    Every ``--params-file`` is read first: ``rclpy.init`` would refuse a missing, binary or
    invalid-YAML file with an RCLError traceback; here it is one log line naming the file.
    """
    try:
        for path in params_file_arguments(sys.argv if args is None else args):
            load_parameter_yaml(path)
    except ConfigError as exc:
        get_logger(NODE_NAME).fatal(f"cannot start: {exc}")
        sys.exit(2)
    # gc.freeze before spinning: everything allocated so far (rclpy, numpy, scipy, the type
    # store, the model) lives as long as the process; out of the cyclic GC, a full collection
    # takes < 1 ms instead of ~50 ms (a 50 ms stall of a 2700 msg/s input).
    run_node(NODE_NAME, lambda: FusionNode(cli_args=None), make_executor, spin, before_spin=gc.freeze, args=args)


if __name__ == "__main__":
    main()
