"""ROS-free measurement and estimate records: what the pipeline consumes and produces.

Times are seconds (float) on the clock of the message header stamps. Positions are metres in
the mocap (world) frame, angular velocities rad/s and specific forces m/s² in the IMU frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Median absolute marker coordinate above which coordinates look like millimetres.
MILLIMETRE_THRESHOLD = 50.0


@dataclass(frozen=True)
class MarkerFrame:
    """One mocap frame: labelled marker positions; NaN rows are occluded markers.

    A frame without labels is a total occlusion; ``stamped_at_arrival`` marks one whose stamp is
    its arrival time (an empty ``MarkerArray`` carries no header stamp). ``ambiguous_labels``:
    labels the message carried more than once, dropped from the frame (the pipeline counts them).
    """

    stamp_s: float
    labels: tuple[str, ...]
    positions_m: np.ndarray  # (k, 3)
    frame_id: str = ""
    source: str = "markers"
    stamped_at_arrival: bool = False
    ambiguous_labels: tuple[str, ...] = ()


@dataclass(frozen=True)
class ImuSample:
    """One sample of one IMU (``sensor_msgs/Imu`` convention, REP 145)."""

    stamp_s: float
    frame_id: str
    angular_velocity_rad_s: np.ndarray  # (3,)
    linear_acceleration_m_s2: np.ndarray  # (3,)
    angular_velocity_covariance: np.ndarray | None = None  # (3, 3), None: use configured std
    linear_acceleration_covariance: np.ndarray | None = None
    orientation_xyzw: np.ndarray | None = None  # None when the message says "no orientation"
    source: str = ""  # topic, or "" when the frame_id alone names the IMU


@dataclass(frozen=True)
class WrenchSample:
    """One external wrench (force plate) on a named plate, expressed in ``frame_id``."""

    stamp_s: float
    plate: str
    force_n: np.ndarray  # (3,)
    torque_nm: np.ndarray  # (3,)
    frame_id: str = ""


Measurement = MarkerFrame | ImuSample | WrenchSample


@dataclass(frozen=True)
class Estimate:
    """The filter's estimate at ``stamp_s`` plus the torques computed from it."""

    stamp_s: float
    coordinate_names: tuple[str, ...]
    position: np.ndarray  # z (m or rad)
    velocity: np.ndarray  # ż
    acceleration: np.ndarray  # z̈
    effort: np.ndarray  # generalised forces from inverse dynamics (N or N·m)
    position_std: np.ndarray  # sqrt(diag P_zz)
    marker_labels: tuple[str, ...] = ()
    marker_positions_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    # std of velocity and effort (estimation/uncertainty.py); empty when not computed
    velocity_std: np.ndarray = field(default_factory=lambda: np.zeros(0))
    effort_std: np.ndarray = field(default_factory=lambda: np.zeros(0))
