"""rosbag2 input/output and message conversions, without ROS (through ``rosbags``).

All (de)serialisation uses the Jazzy type store of :mod:`biomech_ekf.bag.typestore`, offline
and live (rclpy ``raw=True``), so the conversions of :mod:`biomech_ekf.bag.conversions` serve
both.
"""

from biomech_ekf.bag.conversions import (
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
from biomech_ekf.bag.reader import (
    BagContents,
    BagReader,
    TopicSummary,
    bag_contents,
    check_marker_units,
    iter_raw,
    read_measurements,
    read_topic,
    topic_types,
)
from biomech_ekf.bag.typestore import deserialize, jazzy_store, message_class, serialize
from biomech_ekf.bag.writer import BagWriter

__all__ = [
    "BagContents",
    "BagReader",
    "BagWriter",
    "TopicSummary",
    "bag_contents",
    "check_marker_units",
    "deserialize",
    "diagnostic_array_msg",
    "imu_msg",
    "imu_sample_from_imu",
    "iter_raw",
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
    "read_measurements",
    "read_topic",
    "seconds_from_stamp",
    "serialize",
    "stamp_from_ns",
    "stamp_from_seconds",
    "topic_types",
    "wrench_sample_from_wrench_stamped",
    "wrench_stamped_msg",
]
