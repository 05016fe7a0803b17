"""rosbag2 input/output without ROS (through ``rosbags``): reading and writing bag files.

What a message is and how it becomes a measurement (type store, conversions, fast CDR readers,
the route table) is :mod:`biomech_ekf.msgs`; every (de)serialisation uses its Jazzy type store,
offline and live (rclpy ``raw=True``).
"""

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
from biomech_ekf.bag.writer import BagWriter

__all__ = [
    "BagContents",
    "BagReader",
    "BagWriter",
    "TopicSummary",
    "bag_contents",
    "check_marker_units",
    "iter_raw",
    "read_measurements",
    "read_topic",
    "topic_types",
]
