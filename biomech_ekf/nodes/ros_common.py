"""What the nodes share: QoS profiles, parameter declaration from the table, time conversion.

Parameters come from :data:`biomech_ekf.pipeline.parameters.PARAMETERS`, the one table the CLI
reads too. They are declared with ``dynamic_typing`` so a value of the wrong type (``50`` for
a double, say) reaches :func:`~biomech_ekf.pipeline.parameters.check_values`, which converts it
or refuses it with a reason, instead of rclpy raising a type exception at declaration.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rclpy.time import Time

from biomech_ekf.errors import BiomechEkfError
from biomech_ekf.pipeline.parameters import PARAMETERS, Parameter

NS_PER_S = 1_000_000_000

#: force_plates.<name>.<key> parameters and their defaults (declared per configured plate).
PLATE_KEYS: dict[str, Any] = {
    "topic": "",
    "segment": "",
    "origin_m": [0.0, 0.0, 0.0],
    "rpy_rad": [0.0, 0.0, 0.0],
}


# --- QoS ------------------------------------------------------------------------------------------


def sensor_qos(depth: int) -> QoSProfile:
    """``SensorDataQoS`` (best effort, volatile, keep last) with history depth ``depth``."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(1, int(depth)),
        reliability=qos_profile_sensor_data.reliability,
        durability=qos_profile_sensor_data.durability,
    )


def reliable_qos(depth: int = 10) -> QoSProfile:
    """Reliable, volatile, keep last ``depth``: outputs and the player's publishers.

    A reliable publisher matches both reliable and best-effort subscriptions.
    """
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(1, int(depth)),
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


# --- parameters -----------------------------------------------------------------------------------


def _descriptor(description: str, runtime: bool) -> ParameterDescriptor:
    suffix = "" if runtime else " (read at start; restart the node to change it)"
    return ParameterDescriptor(description=description + suffix, dynamic_typing=True)


def declare_table(node: Node, table: tuple[Parameter, ...] = PARAMETERS) -> None:
    """Declare every parameter of ``table`` with its default and description."""
    for spec in table:
        default = list(spec.default) if isinstance(spec.default, list) else spec.default
        node.declare_parameter(spec.name, default, _descriptor(spec.description, spec.runtime))


def declare_plate_parameters(node: Node, plate_names: list[str]) -> None:
    """Declare ``force_plates.<name>.{topic, segment, origin_m, rpy_rad}`` of each plate."""
    for name in plate_names:
        for key, default in PLATE_KEYS.items():
            full = f"force_plates.{name}.{key}"
            if key == "topic":
                default = f"force_plate/{name}"
            if not node.has_parameter(full):
                node.declare_parameter(full, default, _descriptor(f"Force plate '{name}': {key}.", False))


def parameter_values(node: Node, names: list[str] | None = None) -> dict[str, Any]:
    """Current values of the table's parameters (and the plates'), as plain Python values."""
    if names is None:
        names = [p.name for p in PARAMETERS]
        names += [f"force_plates.{n}" for n in node.get_parameters_by_prefix("force_plates") if n != "names"]
    values = {}
    for name in names:
        values[name] = plain_value(node.get_parameter(name).value)
    return values


def plain_value(value: Any) -> Any:
    """A parameter value as plain Python: arrays (``array.array``, tuples) become lists."""
    if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
        return list(value)
    return value


def parameter_names_overridden(node: Node) -> list[str]:
    """Names given on the command line / parameter file / ``parameter_overrides`` of ``node``."""
    return sorted(getattr(node, "_parameter_overrides", {}) or {})


# --- time -----------------------------------------------------------------------------------------


def seconds_from_time(time: Time) -> float:
    """Float seconds of an rclpy ``Time`` (as the offline replay computes log times)."""
    return time.nanoseconds / NS_PER_S


def now_s(node: Node) -> float:
    """The node clock's now in seconds (ROS time when ``use_sim_time`` is true)."""
    return seconds_from_time(node.get_clock().now())


# --- message classes ------------------------------------------------------------------------------


def rclpy_message_class(msgtype: str) -> Any:
    """The rclpy (rosidl) class of a type name like ``sensor_msgs/msg/Imu``.

    Raises ImportError when the interface package is not installed (``mocap4r2_msgs``).
    """
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3:
        raise ImportError(f"{msgtype!r} is not a message type name (package/msg/Name)")
    package, kind, name = parts
    module = importlib.import_module(f"{package}.{kind}")
    try:
        return getattr(module, name)
    except AttributeError:
        raise ImportError(f"{package}.{kind} has no type {name!r}") from None


def run_node(
    node_name: str,
    create_node: Callable[[], Node],
    create_executor: Callable[[], Executor],
    spin: Callable[[Executor], None] = lambda executor: executor.spin(),
    before_spin: Callable[[], None] | None = None,
    args: list[str] | None = None,
) -> None:
    """The body of a node's console script: init, create, spin, clean up; exit code 2 (one log
    line, no traceback) when the node refuses its parameters."""
    rclpy.init(args=args)
    node: Node | None = None
    executor: Executor | None = None
    code = 0
    try:
        try:
            node = create_node()
        except (BiomechEkfError, ParameterException) as exc:
            get_logger(node_name).fatal(f"cannot start: {exc}")
            code = 2
        else:
            executor = create_executor()
            executor.add_node(node)
            if before_spin is not None:
                before_spin()
            spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if code:
        sys.exit(code)
