"""An imported lab recording as a rosbag2, with the same messages the simulator writes.

* ``/markers`` — ``visualization_msgs/MarkerArray`` per frame: the visible markers (an occluded
  one is omitted; a frame with none visible is an empty array, which the pipeline reads as a
  total occlusion stamped at arrival = its log time);
* ``/force_plate/<name>`` — ``geometry_msgs/WrenchStamped``: the wrench the ground exerts on the
  foot, lab frame (``frame_id`` world), about the lab origin;
* ``/imu/<name>`` — ``sensor_msgs/Imu`` without orientation and with unknown (zero) covariances.

Log time = header stamp. Next to ``metadata.yaml`` the bag gets ``lab_import.yaml`` (what was
imported and how) and, when it has plates, ``force_plates.yaml``: a ROS 2 parameter file for
``biomech-ekf replay --params`` (or the node) with each plate's topic, origin (the lab origin)
and the foot it acts on where the lab's setup said so (OpenSim ``applied_to_body``).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from biomech_ekf.bag.writer import BagWriter
from biomech_ekf.lab_import.records import LabFileError, LabRecording
from biomech_ekf.msgs import conversions as cv
from biomech_ekf.msgs import typestore as ts

MARKER_TOPIC = "/markers"
FORCE_PLATE_PREFIX = "/force_plate/"
IMPORT_YAML = "lab_import.yaml"
PLATES_YAML = "force_plates.yaml"

#: OpenSim body names → segment of the full-body model.
_BODY_SEGMENT = {
    "calcn_r": "r_foot",
    "talus_r": "r_foot",
    "toes_r": "r_foot",
    "foot_r": "r_foot",
    "calcn_l": "l_foot",
    "talus_l": "l_foot",
    "toes_l": "l_foot",
    "foot_l": "l_foot",
}


def segment_of_body(body: str) -> str | None:
    """The full-body segment of an OpenSim body name (``calcn_r`` → ``r_foot``), else None."""
    return _BODY_SEGMENT.get(body.strip().lower())


def _empty_marker_array() -> Any:
    return ts.message_class(ts.MARKER_ARRAY)(markers=[])


def write_lab_bag(
    recording: LabRecording,
    path: str | Path,
    *,
    frame_id: str = "world",
    storage: Literal["sqlite3", "mcap"] = "sqlite3",
) -> Path:
    """Write the recording (already in the Z-up mocap frame) as a rosbag2 at ``path``."""
    path = Path(path)
    if len(recording.markers) > 1:
        raise LabFileError("more than one marker file given: import one trial (one TRC or C3D) per bag.")
    items: list[tuple[int, int, str, Callable[[], Any]]] = []
    types: dict[str, str] = {}
    make: Callable[[], Any]  # builds one message when it is written
    for traj in recording.markers:
        types[MARKER_TOPIC] = ts.MARKER_ARRAY
        labels = np.array(traj.labels, dtype=object)
        for k, t in enumerate(traj.times_s):
            ns = cv.ns_from_seconds(float(t))
            visible = np.all(np.isfinite(traj.positions_m[k]), axis=1)
            if visible.any():
                make = partial(
                    cv.marker_array_msg,
                    cv.stamp_from_ns(ns),
                    list(labels[visible]),
                    traj.positions_m[k][visible],
                    frame_id,
                )
            else:
                make = _empty_marker_array
            items.append((ns, 0, MARKER_TOPIC, make))
    names = [p.name for p in recording.plates]
    if len(set(names)) != len(names):
        raise LabFileError(f"force plate names {names} repeat: give each file's plates their own names.")
    for plate in recording.plates:
        topic = f"{FORCE_PLATE_PREFIX}{plate.name}"
        types[topic] = ts.WRENCH_STAMPED
        for k, t in enumerate(plate.times_s):
            ns = cv.ns_from_seconds(float(t))
            make = partial(cv.wrench_stamped_msg, cv.stamp_from_ns(ns), frame_id, plate.force_n[k], plate.moment_nm[k])
            items.append((ns, 2, topic, make))
    for imu in recording.imus:
        types[imu.topic] = ts.IMU
        for k, t in enumerate(imu.times_s):
            ns = cv.ns_from_seconds(float(t))
            make = partial(cv.imu_msg, cv.stamp_from_ns(ns), imu.frame_id, imu.gyro_rad_s[k], imu.accel_m_s2[k])
            items.append((ns, 1, imu.topic, make))
    if not items:
        raise LabFileError("nothing to write: the files hold no marker, plate or IMU sample.")
    if items and min(i[0] for i in items) < 0:
        raise LabFileError("a file starts before time 0; rosbag2 log times must be >= 0 (shift the time column).")
    items.sort(key=lambda item: (item[0], item[1]))
    with BagWriter(path, storage=storage) as bag:
        for topic, msgtype in types.items():
            bag.add_topic(topic, msgtype)
        for ns, _, topic, make in items:
            bag.write(topic, ns, make())
    (path / IMPORT_YAML).write_text(
        yaml.safe_dump(import_document(recording, frame_id), sort_keys=False), encoding="utf-8"
    )
    if recording.plates:
        (path / PLATES_YAML).write_text(plates_parameter_text(recording), encoding="utf-8")
    return path


def import_document(recording: LabRecording, frame_id: str) -> dict[str, Any]:
    """What ``lab_import.yaml`` records."""
    doc: dict[str, Any] = {"frame_id": frame_id, "notes": list(recording.notes)}
    doc["markers"] = [
        {
            "source": m.source,
            "topic": MARKER_TOPIC,
            "rate_hz": m.rate_hz,
            "frames": int(m.times_s.size),
            "start_s": float(m.times_s[0]),
            "labels": list(m.labels),
            "occluded_share": float(np.mean(~np.all(np.isfinite(m.positions_m), axis=2))),
        }
        for m in recording.markers
    ]
    doc["force_plates"] = [
        {
            "name": p.name,
            "source": p.source,
            "topic": f"{FORCE_PLATE_PREFIX}{p.name}",
            "rate_hz": p.rate_hz,
            "samples": int(p.times_s.size),
            "applied_to_body": p.applied_to_body,
            "segment": segment_of_body(p.applied_to_body) if p.applied_to_body else None,
            "surface_centre_m": None if p.centre_m is None else [float(v) for v in p.centre_m],
            "moment_about": "lab origin",
        }
        for p in recording.plates
    ]
    doc["imus"] = [
        {"name": s.name, "frame_id": s.frame_id, "topic": s.topic, "source": s.source, "samples": int(s.times_s.size)}
        for s in recording.imus
    ]
    return doc


def plates_parameter_text(recording: LabRecording) -> str:
    """A ROS 2 parameter file with the plates (segment left to fill where unknown)."""
    lines = [
        "# Force plates of an imported recording (biomech-ekf import): pass to biomech-ekf replay --params.",
        "# Wrenches are in the lab frame about the lab origin, so every origin_m is 0 and rpy_rad 0.",
        "fusion_node:",
        "  ros__parameters:",
        "    force_plates:",
        f"      names: [{', '.join(p.name for p in recording.plates)}]",
    ]
    for p in recording.plates:
        segment = segment_of_body(p.applied_to_body) if p.applied_to_body else None
        lines += [
            f"      {p.name}:",
            f"        topic: force_plate/{p.name}",
            f"        segment: {segment or 'FILL_IN'}"
            + ("" if segment else "  # the segment this plate pushes on (e.g. r_foot, l_foot)"),
            "        origin_m: [0.0, 0.0, 0.0]",
            "        rpy_rad: [0.0, 0.0, 0.0]",
        ]
    return "\n".join(lines) + "\n"
