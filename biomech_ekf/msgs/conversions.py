"""Pure conversions between rosbags (Jazzy type store) messages and the ROS-free records.

Readers (``*_from_*``) take any object with the fields of the message (the dataclasses of
:mod:`biomech_ekf.msgs.typestore`, or of a bag's own embedded definitions) and return the records
of :mod:`biomech_ekf.measurements`; an invalid message raises
:class:`~biomech_ekf.errors.MeasurementError` (the caller rejects and counts it). Builders
(``*_msg``) return messages of the Jazzy type store, ready for
:func:`biomech_ekf.msgs.typestore.serialize`.

Time stamps: ``builtin_interfaces/Time`` is (int32 ``sec``, uint32 ``nanosec`` in [0, 1e9)); a
negative time t is ``sec = floor(t)`` plus a positive ``nanosec`` (−0.25 s is (−1, 750000000)).
:func:`stamp_from_ns` / :func:`ns_from_stamp` are exact; the float-second variants are exact to
the nanosecond as long as a float resolves a nanosecond (|t| below ~4e6 s); epoch-scale float
seconds carry ~0.2 µs resolution only, so code that must keep exact stamps uses nanoseconds.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from biomech_ekf.errors import MeasurementError
from biomech_ekf.measurements import Estimate, ImuSample, MarkerFrame, WrenchSample
from biomech_ekf.msgs import typestore as ts

NS_PER_S = 1_000_000_000
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1

# visualization_msgs/Marker constants (identical in every ROS 2 distribution)
MARKER_SPHERE = 2
MARKER_ADD = 0
MARKER_DELETE = 2
MARKER_DELETEALL = 3
# mocap4r2_msgs/Marker constants
MOCAP4R2_USE_NAME = 0
MOCAP4R2_USE_INDEX = 1
MOCAP4R2_USE_BOTH = 2

DEFAULT_MARKER_COLOR = (0.1, 0.6, 1.0, 1.0)


def _cls(msgtype: str) -> Any:
    return ts.message_class(msgtype)


# --- time -------------------------------------------------------------------------------------


def stamp_from_ns(ns: int) -> Any:
    """``builtin_interfaces/Time`` of an integer number of nanoseconds (exact)."""
    ns = int(ns)
    sec, nanosec = divmod(ns, NS_PER_S)  # floor division: nanosec always in [0, 1e9)
    if not _INT32_MIN <= sec <= _INT32_MAX:
        raise ValueError(f"time {ns} ns does not fit builtin_interfaces/Time (int32 seconds)")
    return _cls(ts.TIME)(sec=sec, nanosec=nanosec)


def ns_from_stamp(stamp: Any) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time`` (exact)."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def ns_from_seconds(t: float) -> int:
    """The nanosecond nearest to ``t`` seconds (ties to even); ValueError if not finite."""
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f"time {t} s is not finite")
    sec = math.floor(t)
    # t - floor(t) is exact for |t| >= 1 (Sterbenz) and within 1e-16 s otherwise.
    return sec * NS_PER_S + round((t - sec) * NS_PER_S)


def stamp_from_seconds(t: float) -> Any:
    """``builtin_interfaces/Time`` of ``t`` seconds, rounded to the nearest nanosecond."""
    return stamp_from_ns(ns_from_seconds(t))


def seconds_from_stamp(stamp: Any) -> float:
    """Seconds (float, correctly rounded) of a ``builtin_interfaces/Time``."""
    return ns_from_stamp(stamp) / NS_PER_S  # int / int: one correctly rounded division


Stamp = Any  # float seconds, or a builtin_interfaces/Time (exact)


def _stamp(stamp: Stamp) -> Any:
    """Time from seconds (float or int), or a copy of a ``builtin_interfaces/Time``."""
    if hasattr(stamp, "sec") and hasattr(stamp, "nanosec"):
        return stamp_from_ns(ns_from_stamp(stamp))
    return stamp_from_seconds(float(stamp))


def _header(stamp_s: Stamp, frame_id: str) -> Any:
    return _cls(ts.HEADER)(stamp=_stamp(stamp_s), frame_id=str(frame_id))


# --- readers ----------------------------------------------------------------------------------


def _unambiguous(labels: list[str], positions: np.ndarray, what: str) -> tuple[list[str], np.ndarray, tuple[str, ...]]:
    """(labels, positions, ambiguous labels) without every marker of a label that occurs more than
    once (a ghost repeating a label: which one is the marker cannot be told). MeasurementError
    when no marker is left."""
    if len(set(labels)) == len(labels):
        return labels, positions, ()
    ambiguous = tuple(sorted(k for k, n in Counter(labels).items() if n > 1))
    keep = [i for i, label in enumerate(labels) if label not in ambiguous]
    if not keep:
        raise MeasurementError(
            f"{what}: marker labels {list(ambiguous)} occur more than once and no other marker is left; "
            "every marker needs its own label"
        )
    return [labels[i] for i in keep], positions[keep], ambiguous


def _occlude(positions: np.ndarray, zero_is_occluded: bool) -> np.ndarray:
    """NaN rows for non-finite rows, and for exact (0, 0, 0) rows when ``zero_is_occluded``."""
    bad = ~np.all(np.isfinite(positions), axis=1)
    if zero_is_occluded:
        bad |= np.all(positions == 0.0, axis=1)
    positions[bad] = np.nan
    return positions


def marker_frame_from_marker_array(
    msg: Any, zero_is_occluded: bool = False, arrival_s: float | None = None
) -> MarkerFrame:
    """MarkerFrame of a ``visualization_msgs/MarkerArray`` (one marker per label).

    - label: ``ns``; ``text`` when ``ns`` is empty; ``str(id)`` when both are empty. Every
      marker of a label that occurs more than once is dropped, the label listed in
      ``ambiguous_labels`` (MeasurementError when no marker is left).
    - position: ``pose.position`` (metres, frame ``header.frame_id``).
    - occluded (NaN row): a non-finite coordinate, ``action`` DELETE (2) or DELETEALL (3), and
      exactly (0, 0, 0) when ``zero_is_occluded`` (drivers that write zeros for lost markers).
    - stamp and frame_id: MarkerArray has no header, so both come from the header of the
      **first** marker. Markers with other stamps are accepted and take the first stamp (a
      mocap frame is one instant; drivers stamp all markers alike). Visible markers in another
      frame than the first marker's raise MeasurementError: they cannot form one frame.
    - an empty array (what a mocap bridge sends when no marker is visible) is a frame without
      labels, a total occlusion, stamped ``arrival_s`` (the bag's log time, the node clock) and
      marked ``stamped_at_arrival``; without ``arrival_s`` it raises MeasurementError (no stamp).
    """
    columns = getattr(msg, "columns", None)  # a reader that has them as arrays (msgs/fast_cdr.py)
    stamp, labels, positions, actions, frame_ids = columns() if columns is not None else _marker_columns(msg)
    if not labels:
        if arrival_s is None:
            raise MeasurementError("MarkerArray holds no marker, so it has no stamp and no arrival time; ignored")
        return MarkerFrame(stamp_s=float(arrival_s), labels=(), positions_m=np.zeros((0, 3)), stamped_at_arrival=True)
    frame_id = frame_ids[0]
    positions[(actions == MARKER_DELETE) | (actions == MARKER_DELETEALL)] = np.nan
    for i, other in enumerate(frame_ids):
        if other != frame_id and np.all(np.isfinite(positions[i])):
            raise MeasurementError(
                f"MarkerArray mixes frames: marker {labels[i]!r} is in {other!r}, the first marker in {frame_id!r}"
            )
    labels, positions, ambiguous = _unambiguous(labels, positions, "MarkerArray")
    return MarkerFrame(
        stamp_s=seconds_from_stamp(stamp),
        labels=tuple(labels),
        positions_m=_occlude(positions, zero_is_occluded),
        frame_id=frame_id,
        ambiguous_labels=ambiguous,
    )


def _marker_columns(msg: Any) -> tuple[Any, list[str], np.ndarray, np.ndarray, tuple[str, ...]]:
    """(the first marker's stamp or None, labels, positions (k, 3), actions (k,), frame_ids) of a
    MarkerArray message's markers (the form :class:`~biomech_ekf.msgs.fast_cdr.FastMarkerArray`
    reads directly)."""
    markers = list(msg.markers)
    positions = np.empty((len(markers), 3))
    for i, m in enumerate(markers):
        p = m.pose.position
        positions[i] = (p.x, p.y, p.z)
    return (
        markers[0].header.stamp if markers else None,
        [str(m.ns) or str(m.text) or str(m.id) for m in markers],
        positions,
        np.array([int(m.action) for m in markers], dtype=np.int32),
        tuple(str(m.header.frame_id) for m in markers),
    )


def marker_frame_from_mocap4r2(msg: Any, zero_is_occluded: bool = False) -> MarkerFrame:
    """MarkerFrame of a ``mocap4r2_msgs/Markers``.

    Label: ``marker_name``; ``str(marker_index)`` when ``id_type`` is USE_INDEX or the name is
    empty. Position: ``translation`` (metres). Stamp and frame_id from the message header.
    Occlusion as in :func:`marker_frame_from_marker_array` (non-finite, or (0, 0, 0) when
    ``zero_is_occluded``). Duplicate labels as in :func:`marker_frame_from_marker_array`.
    """
    labels: list[str] = []
    positions = np.empty((len(msg.markers), 3))
    for i, m in enumerate(msg.markers):
        name = str(m.marker_name)
        use_index = int(m.id_type) == MOCAP4R2_USE_INDEX or not name
        labels.append(str(int(m.marker_index)) if use_index else name)
        t = m.translation
        positions[i] = (t.x, t.y, t.z)
    labels, positions, ambiguous = _unambiguous(labels, positions, "mocap4r2_msgs/Markers")
    return MarkerFrame(
        stamp_s=seconds_from_stamp(msg.header.stamp),
        labels=tuple(labels),
        positions_m=_occlude(positions, zero_is_occluded),
        frame_id=str(msg.header.frame_id),
        ambiguous_labels=ambiguous,
    )


def _vector3(v: Any) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=float)


def _covariance(values: Any, what: str) -> np.ndarray | None:
    """3×3 covariance of a REP 145 row-major 9-vector; None when all zeros ("unknown").

    Raises MeasurementError for element 0 == −1 ("this quantity is not provided"), a wrong
    size, non-finite values, or a negative variance. A driver sends the same covariance in every
    message: a valid one is remembered (read-only) by its nine numbers (_COVARIANCES), so a
    message costs one dictionary look-up (13 IMUs × 400 Hz: 5200 look-ups a second, two each).
    """
    key = values if isinstance(values, tuple) else None  # the fast CDR reader's 9-tuples
    if key is not None and key in _COVARIANCES:
        return _COVARIANCES[key]
    covariance = _checked_covariance(values, what)
    if key is not None and len(_COVARIANCES) < _COVARIANCES_KEPT:
        if covariance is not None:
            covariance.flags.writeable = False
        _COVARIANCES[key] = covariance
    return covariance


#: Valid message covariances seen, by their nine numbers (at most _COVARIANCES_KEPT of them:
#: a driver that sends a new covariance every message is parsed every message).
_COVARIANCES: dict[tuple[float, ...], np.ndarray | None] = {}
_COVARIANCES_KEPT = 256


def _checked_covariance(values: Any, what: str) -> np.ndarray | None:
    """:func:`_covariance` without the memory. (Plain Python on the nine numbers: numpy's
    per-call overhead would dominate.)"""
    c = values.tolist() if isinstance(values, np.ndarray) else list(values)
    if len(c) != 9:
        raise MeasurementError(f"{what} covariance has {len(c)} elements, expected 9")
    if c[0] == -1.0:
        raise MeasurementError(
            f"IMU message marks its {what} as not provided (covariance[0] == -1); "
            "an IMU must provide angular velocity and linear acceleration"
        )
    if not all(math.isfinite(v) for v in c):
        raise MeasurementError(f"{what} covariance is not finite")
    if not any(c):
        return None
    if c[0] < 0.0 or c[4] < 0.0 or c[8] < 0.0:
        raise MeasurementError(f"{what} covariance has a negative variance: {[c[0], c[4], c[8]]}")
    return np.array(c, dtype=float).reshape(3, 3)


def imu_sample_from_imu(msg: Any, source: str = "") -> ImuSample:
    """ImuSample of a ``sensor_msgs/Imu`` (REP 145: IMU frame, rad/s, m/s² incl. gravity).

    Covariances: all zeros → None (the configured standard deviation applies); otherwise the
    3×3 matrix. ``orientation_xyzw`` is None when ``orientation_covariance[0] == -1`` or the
    quaternion is all zeros. MeasurementError for non-finite rates/accelerations and for a
    gyro or accelerometer covariance[0] == −1 (that quantity is missing, the sample is useless).
    """
    w, a, q = msg.angular_velocity, msg.linear_acceleration, msg.orientation
    rates = (w.x, w.y, w.z, a.x, a.y, a.z)
    if not all(math.isfinite(v) for v in rates):
        raise MeasurementError(f"IMU {msg.header.frame_id!r}: non-finite gyro or accelerometer")
    quaternion = (q.x, q.y, q.z, q.w)
    ocov = msg.orientation_covariance
    no_orientation = (
        (len(ocov) > 0 and ocov[0] == -1.0) or not any(quaternion) or not all(math.isfinite(v) for v in quaternion)
    )
    return ImuSample(
        stamp_s=seconds_from_stamp(msg.header.stamp),
        frame_id=str(msg.header.frame_id),
        angular_velocity_rad_s=np.array(rates[:3]),
        linear_acceleration_m_s2=np.array(rates[3:]),
        angular_velocity_covariance=_covariance(msg.angular_velocity_covariance, "angular velocity"),
        linear_acceleration_covariance=_covariance(msg.linear_acceleration_covariance, "linear acceleration"),
        orientation_xyzw=None if no_orientation else np.array(quaternion, dtype=float),
        source=source,
    )


def wrench_sample_from_wrench_stamped(msg: Any, plate: str) -> WrenchSample:
    """WrenchSample of a ``geometry_msgs/WrenchStamped`` (N, N·m in ``header.frame_id``)."""
    force = _vector3(msg.wrench.force)
    torque = _vector3(msg.wrench.torque)
    if not (np.all(np.isfinite(force)) and np.all(np.isfinite(torque))):
        raise MeasurementError(f"wrench of plate {plate!r} is not finite")
    return WrenchSample(
        stamp_s=seconds_from_stamp(msg.header.stamp),
        plate=plate,
        force_n=force,
        torque_nm=torque,
        frame_id=str(msg.header.frame_id),
    )


# --- builders ---------------------------------------------------------------------------------


def _f64(values: ArrayLike | None, n: int | None = None, what: str = "") -> np.ndarray:
    a = np.zeros(0) if values is None else np.asarray(values, dtype=np.float64).reshape(-1)
    if n is not None and a.size not in (0, n):
        raise ValueError(f"{what} has {a.size} values, expected {n}")
    return np.ascontiguousarray(a)


def _point(xyz: ArrayLike) -> Any:
    x, y, z = (float(v) for v in np.asarray(xyz, dtype=float).reshape(3))
    return _cls("geometry_msgs/msg/Point")(x=x, y=y, z=z)


def _vec3_msg(xyz: ArrayLike) -> Any:
    x, y, z = (float(v) for v in np.asarray(xyz, dtype=float).reshape(3))
    return _cls("geometry_msgs/msg/Vector3")(x=x, y=y, z=z)


def joint_state_msg(estimate: Estimate, frame_id: str = "") -> Any:
    """``sensor_msgs/JointState`` of an estimate: name, position, velocity, effort."""
    return joint_state_truth_msg(
        estimate.stamp_s,
        estimate.coordinate_names,
        estimate.position,
        estimate.velocity,
        estimate.effort,
        frame_id=frame_id,
    )


def joint_state_std_msg(estimate: Estimate, frame_id: str = "") -> Any:
    """``sensor_msgs/JointState`` of an estimate's standard deviations (the ``joint_state_std``
    topic): position = std of q, velocity = std of q̇, effort = std of τ (estimation/uncertainty.py)."""
    return joint_state_truth_msg(
        estimate.stamp_s,
        estimate.coordinate_names,
        estimate.position_std,
        estimate.velocity_std if estimate.velocity_std.size else None,
        estimate.effort_std if estimate.effort_std.size else None,
        frame_id=frame_id,
    )


def joint_state_truth_msg(
    stamp_s: Stamp,
    names: Sequence[str],
    position: ArrayLike,
    velocity: ArrayLike | None = None,
    effort: ArrayLike | None = None,
    frame_id: str = "",
) -> Any:
    """``sensor_msgs/JointState`` from arrays (used for ground truth in simulated bags).

    ``stamp_s``: seconds, or a ``builtin_interfaces/Time`` (kept exactly); every builder
    takes its stamp this way. Missing arrays are sent empty.
    """
    n = len(names)
    return _cls(ts.JOINT_STATE)(
        header=_header(stamp_s, frame_id),
        name=[str(x) for x in names],
        position=_f64(position, n, "position"),
        velocity=_f64(velocity, n, "velocity"),
        effort=_f64(effort, n, "effort"),
    )


def joint_trajectory_truth_msg(
    stamp_s: Stamp,
    names: Sequence[str],
    position: ArrayLike,
    velocity: ArrayLike | None = None,
    acceleration: ArrayLike | None = None,
    effort: ArrayLike | None = None,
    frame_id: str = "",
) -> Any:
    """``trajectory_msgs/JointTrajectory`` with one point (``time_from_start`` 0).

    Carries positions, velocities, accelerations and effort at the header stamp: the estimate
    output and the true accelerations of simulated bags. ``stamp_s`` as in
    :func:`joint_state_truth_msg`.
    """
    n = len(names)
    point = _cls(ts.JOINT_TRAJECTORY_POINT)(
        positions=_f64(position, n, "position"),
        velocities=_f64(velocity, n, "velocity"),
        accelerations=_f64(acceleration, n, "acceleration"),
        effort=_f64(effort, n, "effort"),
        time_from_start=_cls(ts.DURATION)(sec=0, nanosec=0),
    )
    return _cls(ts.JOINT_TRAJECTORY)(
        header=_header(stamp_s, frame_id),
        joint_names=[str(x) for x in names],
        points=[point],
    )


def joint_trajectory_msg(estimate: Estimate, frame_id: str = "") -> Any:
    """``trajectory_msgs/JointTrajectory`` of an estimate (one point, incl. accelerations)."""
    return joint_trajectory_truth_msg(
        estimate.stamp_s,
        estimate.coordinate_names,
        estimate.position,
        estimate.velocity,
        estimate.acceleration,
        estimate.effort,
        frame_id=frame_id,
    )


def marker_array_msg(
    stamp_s: Stamp,
    labels: Sequence[str],
    positions_m: ArrayLike,
    frame_id: str,
    ns_prefix: str = "",
    color: tuple[float, float, float, float] = DEFAULT_MARKER_COLOR,
    scale_m: float = 0.02,
) -> Any:
    """``visualization_msgs/MarkerArray``: one SPHERE per label (ns = prefix + label, id = index).

    Rows with a non-finite coordinate (occluded) are sent with action DELETE and a zero pose, so
    RViz removes them and :func:`marker_frame_from_marker_array` reads them back as occluded.
    ``text`` holds the bare label. Every Jazzy field is filled (``texture``, ``uv_coordinates``,
    ``mesh_file``, ...).
    """
    pos = np.asarray(positions_m, dtype=float).reshape(-1, 3)
    if len(labels) != len(pos):
        raise ValueError(f"{len(labels)} labels but {len(pos)} positions")
    Marker = _cls(ts.MARKER)
    Header = _cls(ts.HEADER)
    Time = _cls(ts.TIME)
    stamp = _stamp(stamp_s)
    r, g, b, a = (float(c) for c in color)
    markers = []
    for i, (label, p) in enumerate(zip(labels, pos, strict=True)):
        visible = bool(np.all(np.isfinite(p)))
        markers.append(
            Marker(
                header=Header(stamp=stamp, frame_id=str(frame_id)),
                ns=f"{ns_prefix}{label}",
                id=i,
                type=MARKER_SPHERE,
                action=MARKER_ADD if visible else MARKER_DELETE,
                pose=_cls("geometry_msgs/msg/Pose")(
                    position=_point(p if visible else (0.0, 0.0, 0.0)),
                    orientation=_cls("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
                ),
                scale=_vec3_msg((scale_m, scale_m, scale_m)),
                color=_cls("std_msgs/msg/ColorRGBA")(r=r, g=g, b=b, a=a),
                lifetime=_cls(ts.DURATION)(sec=0, nanosec=0),
                frame_locked=False,
                points=[],
                colors=[],
                texture_resource="",
                texture=_cls("sensor_msgs/msg/CompressedImage")(
                    header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""),
                    format="",
                    data=np.zeros(0, dtype=np.uint8),
                ),
                uv_coordinates=[],
                text=str(label),
                mesh_resource="",
                mesh_file=_cls("visualization_msgs/msg/MeshFile")(filename="", data=np.zeros(0, dtype=np.uint8)),
                mesh_use_embedded_materials=False,
            )
        )
    return _cls(ts.MARKER_ARRAY)(markers=markers)


def mocap4r2_markers_msg(
    stamp_s: Stamp,
    labels: Sequence[str],
    positions_m: ArrayLike,
    frame_id: str,
    frame_number: int = 0,
) -> Any:
    """``mocap4r2_msgs/Markers`` (id_type USE_NAME, marker_index = index; NaN rows kept)."""
    pos = np.asarray(positions_m, dtype=float).reshape(-1, 3)
    if len(labels) != len(pos):
        raise ValueError(f"{len(labels)} labels but {len(pos)} positions")
    Marker = _cls(ts.MOCAP4R2_MARKER)
    return _cls(ts.MOCAP4R2_MARKERS)(
        header=_header(stamp_s, frame_id),
        frame_number=int(frame_number),
        markers=[
            Marker(
                id_type=MOCAP4R2_USE_NAME,
                marker_index=i,
                marker_name=str(lb),
                translation=_point(p),
            )
            for i, (lb, p) in enumerate(zip(labels, pos, strict=True))
        ],
    )


def _diag_cov(std: float | ArrayLike | None) -> np.ndarray:
    """Row-major 3×3 diagonal covariance of a scalar or 3-vector std; zeros ("unknown") if None."""
    if std is None:
        return np.zeros(9)
    s = np.broadcast_to(np.asarray(std, dtype=float), (3,))
    return np.diag(s**2).reshape(9).copy()


def imu_msg(
    stamp_s: Stamp,
    frame_id: str,
    gyro: ArrayLike,
    accel: ArrayLike,
    gyro_std: float | ArrayLike | None = None,
    accel_std: float | ArrayLike | None = None,
) -> Any:
    """``sensor_msgs/Imu`` without orientation (``orientation_covariance[0] = -1``).

    Covariances are diag(std²) (std scalar or per axis); None sends all zeros ("unknown").
    """
    ocov = np.zeros(9)
    ocov[0] = -1.0
    return _cls(ts.IMU)(
        header=_header(stamp_s, frame_id),
        orientation=_cls("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=ocov,
        angular_velocity=_vec3_msg(gyro),
        angular_velocity_covariance=_diag_cov(gyro_std),
        linear_acceleration=_vec3_msg(accel),
        linear_acceleration_covariance=_diag_cov(accel_std),
    )


def wrench_stamped_msg(stamp_s: Stamp, frame_id: str, force_n: ArrayLike, torque_nm: ArrayLike) -> Any:
    """``geometry_msgs/WrenchStamped`` (N, N·m in ``frame_id``)."""
    return _cls(ts.WRENCH_STAMPED)(
        header=_header(stamp_s, frame_id),
        wrench=_cls("geometry_msgs/msg/Wrench")(force=_vec3_msg(force_n), torque=_vec3_msg(torque_nm)),
    )


DiagnosticEntry = tuple[str, int, str, Mapping[str, str]]


def diagnostic_array_msg(
    stamp_s: Stamp,
    statuses: Sequence[DiagnosticEntry],
    hardware_id: str = "",
) -> Any:
    """``diagnostic_msgs/DiagnosticArray`` of (name, level, message, {key: value}) entries.

    ``level``: 0 OK, 1 WARN, 2 ERROR, 3 STALE (rclpy shows it as a one-byte ``bytes``).
    """
    Status = _cls(ts.DIAGNOSTIC_STATUS)
    KeyValue = _cls(ts.KEY_VALUE)
    out = []
    for name, level, message, values in statuses:
        if not 0 <= int(level) <= 3:
            raise ValueError(f"diagnostic level {level} of {name!r} is not 0..3")
        out.append(
            Status(
                level=int(level),
                name=str(name),
                message=str(message),
                hardware_id=str(hardware_id),
                values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()],
            )
        )
    return _cls(ts.DIAGNOSTIC_ARRAY)(header=_header(stamp_s, ""), status=out)
