"""Messages: what a ROS message is and how it becomes a measurement, without ROS.

- :mod:`~biomech_ekf.msgs.typestore`: the one type store (Jazzy + ``mocap4r2_msgs``) and the
  type names; every (de)serialisation, offline and live (rclpy ``raw=True``), goes through it;
- :mod:`~biomech_ekf.msgs.conversions`: messages ↔ the ROS-free records of
  :mod:`biomech_ekf.measurements`;
- :mod:`~biomech_ekf.msgs.fast_cdr`: field-skipping readers of MarkerArray and Imu CDR bytes;
- :mod:`~biomech_ekf.msgs.cdr_templates`: output CDR bytes from preallocated templates;
- :mod:`~biomech_ekf.msgs.routes`: the one route table, message type → (decode, convert,
  source key), used by the bag reader and both nodes.
"""

from biomech_ekf.msgs.conversions import (
    diagnostic_array_msg,
    imu_msg,
    imu_sample_from_imu,
    joint_state_msg,
    joint_state_truth_msg,
    joint_trajectory_msg,
    joint_trajectory_truth_msg,
    marker_array_msg,
    marker_frame_from_marker_array,
    marker_frame_from_mocap4r2,
    mocap4r2_markers_msg,
    ns_from_seconds,
    ns_from_stamp,
    seconds_from_stamp,
    stamp_from_ns,
    stamp_from_seconds,
    wrench_sample_from_wrench_stamped,
    wrench_stamped_msg,
)
from biomech_ekf.msgs.routes import Route, route
from biomech_ekf.msgs.typestore import deserialize, jazzy_store, message_class, serialize

__all__ = [
    "Route",
    "deserialize",
    "diagnostic_array_msg",
    "imu_msg",
    "imu_sample_from_imu",
    "jazzy_store",
    "joint_state_msg",
    "joint_state_truth_msg",
    "joint_trajectory_msg",
    "joint_trajectory_truth_msg",
    "marker_array_msg",
    "marker_frame_from_marker_array",
    "marker_frame_from_mocap4r2",
    "message_class",
    "mocap4r2_markers_msg",
    "ns_from_seconds",
    "ns_from_stamp",
    "route",
    "seconds_from_stamp",
    "serialize",
    "stamp_from_ns",
    "stamp_from_seconds",
    "wrench_sample_from_wrench_stamped",
    "wrench_stamped_msg",
]
