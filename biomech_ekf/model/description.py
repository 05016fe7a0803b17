"""What a model file says, before Pinocchio sees it: :class:`ModelDescription` (URDF text and the
marker / IMU entries, as :func:`biomech_ekf.model.model_file.read_model_description` and the
templates of :mod:`biomech_ekf.model.templates` produce it) and the parsed entries
:class:`MarkerSpec` and :class:`ImuSpec` that :class:`biomech_ekf.model.body_model.BodyModel`
holds (the format: :mod:`biomech_ekf.model.body_model`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin


@dataclass(frozen=True)
class MarkerSpec:
    """One skin marker: ``label`` on URDF link ``segment``, at ``position_m`` in its frame."""

    label: str
    segment: str
    position_m: np.ndarray | None  # None: to be placed by static calibration


#: Largest |time_offset_s| of an IMU (s): a clock further off is a clock to fix (or a stamp jump).
MAX_IMU_TIME_OFFSET_S = 1.0


@dataclass(frozen=True)
class ImuSpec:
    """One IMU on link ``segment``: pose (r̅_s, A̅_s) of the IMU frame in the segment frame."""

    name: str
    segment: str
    position_m: np.ndarray
    orientation_xyzw: np.ndarray
    frame_id: str
    topic: str | None = None
    cluster_m: dict[str, np.ndarray] = field(default_factory=dict)
    # δ_s (s) added to this IMU's header stamps to put them on the marker clock
    # (calibration/time_offset.py); 0: the clocks agree
    time_offset_s: float = 0.0

    @property
    def rotation(self) -> np.ndarray:
        """A̅_s: rotation matrix from IMU frame to segment frame."""
        x, y, z, w = self.orientation_xyzw
        return pin.Quaternion(w, x, y, z).toRotationMatrix()

    @property
    def input_topic(self) -> str:
        """The Imu topic this IMU is heard on: its ``topic``, else ``imu/<name>`` (relative, as
        ROS resolves it in the node's namespace)."""
        return self.topic or f"imu/{self.name}"

    @property
    def placement(self) -> pin.SE3:
        """The IMU pose in its segment frame as an SE3."""
        return pin.SE3(self.rotation, np.asarray(self.position_m, dtype=float))


@dataclass(frozen=True)
class ModelDescription:
    """What a model file resolves to before Pinocchio sees it (templates produce the same)."""

    name: str
    urdf_xml: str
    markers: dict[str, dict[str, Any]]
    imus: dict[str, dict[str, Any]]
    source: str  # for error messages: the file or template it came from
    #: labels the lab's files carry that the model deliberately does not track (``untracked_markers``)
    untracked_markers: tuple[str, ...] = ()


def topic_key(topic: str) -> str:
    """An IMU topic as samples carry it in ``ImuSample.source``: absolute (``imu/x`` → ``/imu/x``),
    as the node's resolved subscriptions and a bag's topics are named."""
    return "/" + topic.lstrip("/")


def imus_by_topic(imus: tuple[ImuSpec, ...]) -> dict[str, int]:
    """``topic_key(topic)`` → index of each IMU configured with a ``topic`` (``imu_by_topic``)."""
    return {topic_key(s.topic): i for i, s in enumerate(imus) if s.topic}
