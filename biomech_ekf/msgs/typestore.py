"""The one message type store of the package: ROS 2 Jazzy plus ``mocap4r2_msgs``.

Every (de)serialisation of a ROS message, offline (rosbag2 files) and live (rclpy with
``raw=True`` subscriptions and publishers of serialized bytes), goes through this store, so
replay and live runs share the same conversion code. Messages are the ``rosbags`` dataclasses
of this store; :func:`message_class` gives the class of a type name.
"""

from __future__ import annotations

import struct
from functools import cache
from typing import Any

from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

# --- type names used by the package --------------------------------------------------------
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
MARKER = "visualization_msgs/msg/Marker"
MOCAP4R2_MARKERS = "mocap4r2_msgs/msg/Markers"
MOCAP4R2_MARKER = "mocap4r2_msgs/msg/Marker"
IMU = "sensor_msgs/msg/Imu"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
JOINT_STATE = "sensor_msgs/msg/JointState"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
JOINT_TRAJECTORY_POINT = "trajectory_msgs/msg/JointTrajectoryPoint"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
DIAGNOSTIC_STATUS = "diagnostic_msgs/msg/DiagnosticStatus"
KEY_VALUE = "diagnostic_msgs/msg/KeyValue"
HEADER = "std_msgs/msg/Header"
TIME = "builtin_interfaces/msg/Time"
DURATION = "builtin_interfaces/msg/Duration"

#: Message types accepted on the marker topic.
MARKER_TYPES = (MARKER_ARRAY, MOCAP4R2_MARKERS)

# mocap4r2_msgs definitions (MOCAP4ROS2-Project/mocap4r2_msgs, as built for Humble/Jazzy).
# Constants do not enter the wire format nor the RIHS01 type hash.
MOCAP4R2_MARKER_MSG = """\
int8 USE_NAME=0
int8 USE_INDEX=1
int8 USE_BOTH=2

int8 id_type
int32 marker_index
string marker_name
geometry_msgs/Point translation
"""

MOCAP4R2_MARKERS_MSG = """\
std_msgs/Header header
uint32 frame_number
mocap4r2_msgs/Marker[] markers
"""

_EXTRA_TYPES = ((MOCAP4R2_MARKER, MOCAP4R2_MARKER_MSG), (MOCAP4R2_MARKERS, MOCAP4R2_MARKERS_MSG))


def register_extra_types(store: Typestore) -> Typestore:
    """Register the ``mocap4r2_msgs`` types into ``store`` (in place) and return it."""
    for name, text in _EXTRA_TYPES:
        if name not in store.fielddefs:
            store.register(get_types_from_msg(text, name))
    return store


@cache
def store_for(store: Stores = Stores.ROS2_JAZZY) -> Typestore:
    """A cached type store of the given ROS distribution with the ``mocap4r2_msgs`` types.

    Only the bag reader uses another distribution than Jazzy: for a recording without embedded
    message definitions whose recorded type hash matches that distribution's.
    """
    return register_extra_types(get_typestore(store))


def jazzy_store() -> Typestore:
    """The package's cached Jazzy type store (with ``mocap4r2_msgs``)."""
    return store_for(Stores.ROS2_JAZZY)


def message_class(msgtype: str) -> Any:
    """The rosbags dataclass of ``msgtype`` (e.g. ``"sensor_msgs/msg/Imu"``) in the store."""
    try:
        return jazzy_store().types[msgtype]
    except KeyError:
        raise KeyError(f"message type {msgtype!r} is not in the Jazzy type store") from None


def serialize(msg: object, msgtype: str | None = None) -> bytes:
    """CDR bytes (little endian, as rclpy produces) of a rosbags message of ``msgtype``.

    ``msgtype`` defaults to the message's own ``__msgtype__``.
    """
    name = msgtype if msgtype is not None else msg.__msgtype__  # type: ignore[attr-defined]
    return bytes(jazzy_store().serialize_cdr(msg, name))


def decode_cdr(store: Typestore, raw: bytes | bytearray | memoryview, msgtype: str) -> Any:
    """Decode CDR bytes with ``store``, accepting trailing bytes after the message.

    Like rclpy (Fast-CDR), and unlike ``Typestore.deserialize_cdr``, bytes after the message end
    are ignored: ``rclpy.serialization.serialize_message`` sizes its buffer by an estimate and
    returns several bytes of padding beyond the message. Raises ``SerdeError`` for bytes that
    are not CDR or do not decode as ``msgtype``.
    """
    data = bytes(raw)
    if len(data) < 4 or data[:2] not in {b"\x00\x00", b"\x00\x01"}:
        raise SerdeError(f"{msgtype}: not CDR data (unknown or missing encapsulation header)")
    msgdef = store.get_msgdef(msgtype)
    func = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
    try:
        message, _ = func(data[4:], 0, msgdef.cls, store)
    except (struct.error, UnicodeDecodeError, ValueError, IndexError) as exc:
        raise SerdeError(f"could not deserialize {msgtype!r}: {exc}") from exc
    return message


def deserialize(raw: bytes | bytearray | memoryview, msgtype: str) -> Any:
    """The rosbags message of ``msgtype`` from CDR bytes (e.g. an rclpy ``raw=True`` callback).

    Trailing bytes are ignored, see :func:`decode_cdr`.
    """
    return decode_cdr(jazzy_store(), raw, msgtype)


def message_definition(msgtype: str) -> tuple[str, str]:
    """(``ros2msg`` definition text with dependencies, RIHS01 type hash) of ``msgtype``."""
    store = jazzy_store()
    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    return text, store.hash_rihs01(msgtype)
