"""A simulated session as a rosbag2 recording plus a ground-truth YAML.

Topics (every header stamp = the capture time; log time = stamp + ``transport_delay_s``):

* ``/markers`` — ``visualization_msgs/MarkerArray``: one SPHERE per visible label (``ns`` =
  label, ``pose.position`` in m, ``frame_id`` = the session's world frame). Frames without a
  visible marker are not written (an empty MarkerArray carries no stamp). With
  ``occluded_as_delete`` every label is sent, occluded ones with action DELETE.
* ``/imu/<imu name>`` (or the IMU's own ``topic``) — ``sensor_msgs/Imu``: ``frame_id`` = the
  IMU's frame_id, covariances diag(σ²) of the configured noise, no orientation
  (``orientation_covariance[0] = -1``).
* ``/force_plate/<plate>`` — ``geometry_msgs/WrenchStamped`` (when simulated): the wrench the
  floor exerts on the foot, in the world frame about the world origin (``frame_id`` = world).
* ``/truth/joint_states`` — ``sensor_msgs/JointState``: z, ż, τ at the marker stamps;
* ``/truth/joint_state_full`` — ``trajectory_msgs/JointTrajectory``, one point per stamp:
  z, ż, z̈, τ at the marker stamps.

The truth that has no message (IMU poses and gyro biases, gaps, still window) goes to a YAML
file, ``<bag>/truth.yaml`` by default (see :func:`write_truth_yaml`).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from biomech_ekf.bag.writer import BagWriter
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.msgs import conversions as cv
from biomech_ekf.msgs import typestore as ts
from biomech_ekf.simulation.session import SimulatedSession

MARKER_TOPIC = "/markers"
TRUTH_JOINT_STATES_TOPIC = "/truth/joint_states"
TRUTH_FULL_TOPIC = "/truth/joint_state_full"
FORCE_PLATE_PREFIX = "/force_plate/"
TRUTH_YAML = "truth.yaml"


def plate_topic(plate: str) -> str:
    """Topic of force plate ``plate``."""
    return f"{FORCE_PLATE_PREFIX}{plate}"


def _floats(values: Any) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=float).reshape(-1)]


def truth_document(session: SimulatedSession, model: BodyModel) -> dict[str, Any]:
    """The ground truth without a message, as plain YAML-able data (IMU poses: the subject's)."""
    config = session.config
    imus = {}
    subject = session.subject if session.subject is not None else model
    for spec, topic in zip(subject.imus, session.imu_topics, strict=True):
        imus[spec.name] = {
            "segment": spec.segment,
            "position_m": _floats(spec.position_m),
            "orientation_xyzw": _floats(spec.orientation_xyzw),
            "frame_id": spec.frame_id,
            "topic": topic,
            "gyro_bias_rad_s": _floats(session.gyro_biases.get(spec.name, np.zeros(3))),
        }
    mismatch = {
        "marker_placement_m": float(config.marker_placement_m),
        "segment_scale_fraction": float(config.segment_scale_fraction),
        "soft_tissue_m": float(config.soft_tissue_m),
    }
    return {
        "model": session.model_name,
        **({"subject": mismatch} if any(mismatch.values()) else {}),
        "world_frame": config.world_frame,
        "coordinate_names": list(session.coordinate_names),
        "imus": imus,
        "gaps": [
            {"labels": sorted(labels), "start_s": float(start), "end_s": float(end)}
            for labels, start, end in session.gaps
        ],
        "still_window": {
            "start_s": float(session.still_window[0]),
            "end_s": float(session.still_window[1]),
        },
        "force_plates": {
            plate: {"segment": segment, "topic": plate_topic(plate), "frame_id": config.world_frame}
            for plate, segment in session.plate_segments.items()
        },
        "noise": {
            "marker_noise_m": float(config.marker_noise_m),
            "gyro_noise_rad_s": float(config.gyro_noise_rad_s),
            "accel_noise_m_s2": float(config.accel_noise_m_s2),
            "accel_axis_error": float(config.accel_axis_error),
            "accel_bias_m_s2": float(config.accel_bias_m_s2),
            "dropout_probability": float(config.dropout_probability),
        },
        "rates_hz": {"markers": float(config.marker_rate_hz), "imu": float(config.imu_rate_hz)},
        "imu_time_offset_s": float(config.imu_time_offset_s),
        "seed": int(config.seed),
    }


def write_truth_yaml(session: SimulatedSession, model: BodyModel, path: str | Path) -> Path:
    """Write :func:`truth_document` to ``path`` (IMU name → segment, position_m,
    orientation_xyzw, gyro_bias_rad_s; gaps; still window; plates; noise); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(truth_document(session, model), sort_keys=False), encoding="utf-8")
    return path


def write_session_bag(
    session: SimulatedSession,
    model: BodyModel,
    path: str | Path,
    storage: Literal["sqlite3", "mcap"] = "sqlite3",
    *,
    truth_path: str | Path | None = None,
    transport_delay_s: float = 0.0,
    occluded_as_delete: bool = False,
) -> Path:
    """Write ``session`` as a rosbag2 at ``path`` (must not exist) and its truth YAML.

    ``truth_path``: where the truth YAML goes (default ``<path>/truth.yaml``).
    ``transport_delay_s``: constant added to every log time (header stamps stay the capture
    times). Returns the bag path.
    """
    path = Path(path)
    config = session.config
    delay_ns = cv.ns_from_seconds(transport_delay_s)
    names = list(session.coordinate_names)
    # (stamp ns, rank, topic, message factory): written in log-time order. Stamps travel as
    # builtin_interfaces/Time: exact, and unambiguous for every builder.
    items: list[tuple[int, int, str, Callable[[], Any]]] = []
    for frame in session.marker_frames:
        visible = np.all(np.isfinite(frame.positions_m), axis=1)
        if not occluded_as_delete and not visible.any():
            continue
        keep = np.ones_like(visible) if occluded_as_delete else visible
        labels = [lb for lb, k in zip(frame.labels, keep, strict=True) if k]
        ns = cv.ns_from_seconds(frame.stamp_s)
        make: Callable[[], Any] = partial(
            cv.marker_array_msg, cv.stamp_from_ns(ns), labels, frame.positions_m[keep], frame.frame_id
        )
        items.append((ns, 0, MARKER_TOPIC, make))
    topic_of_frame = dict(zip(session.imu_frame_ids, session.imu_topics, strict=True))
    for sample in session.imu_samples:
        ns = cv.ns_from_seconds(sample.stamp_s)
        make = partial(
            cv.imu_msg,
            cv.stamp_from_ns(ns),
            sample.frame_id,
            sample.angular_velocity_rad_s,
            sample.linear_acceleration_m_s2,
            config.gyro_noise_rad_s,
            config.accel_noise_m_s2,
        )
        items.append((ns, 1, topic_of_frame[sample.frame_id], make))
    for wrench in session.wrench_samples:
        ns = cv.ns_from_seconds(wrench.stamp_s)
        make = partial(cv.wrench_stamped_msg, cv.stamp_from_ns(ns), wrench.frame_id, wrench.force_n, wrench.torque_nm)
        items.append((ns, 2, plate_topic(wrench.plate), make))
    truth = session.marker_truth
    for k, t in enumerate(truth.times):
        ns = cv.ns_from_seconds(float(t))
        stamp = cv.stamp_from_ns(ns)
        z, zd, zdd, tau = truth.z[k], truth.zd[k], truth.zdd[k], truth.tau[k]
        items.append((ns, 3, TRUTH_JOINT_STATES_TOPIC, partial(cv.joint_state_truth_msg, stamp, names, z, zd, tau)))
        items.append((ns, 4, TRUTH_FULL_TOPIC, partial(cv.joint_trajectory_truth_msg, stamp, names, z, zd, zdd, tau)))
    items.sort(key=lambda item: (item[0], item[1]))
    types = {
        MARKER_TOPIC: ts.MARKER_ARRAY,
        TRUTH_JOINT_STATES_TOPIC: ts.JOINT_STATE,
        TRUTH_FULL_TOPIC: ts.JOINT_TRAJECTORY,
    }
    types.update({topic: ts.IMU for topic in session.imu_topics})
    types.update({plate_topic(p): ts.WRENCH_STAMPED for p in session.plate_segments})
    with BagWriter(path, storage=storage) as bag:
        for topic, msgtype in types.items():
            bag.add_topic(topic, msgtype)
        for stamp, _, topic, make in items:
            bag.write(topic, cv.stamp_from_ns(stamp + delay_ns), make())
    write_truth_yaml(session, model, path / TRUTH_YAML if truth_path is None else truth_path)
    return path
