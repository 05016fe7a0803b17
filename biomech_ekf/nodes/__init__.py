"""ROS 2 nodes: a thin rclpy layer over the ROS-free pipeline.

- :mod:`biomech_ekf.nodes.fusion_node`: the live fusion node (``fusion_node``);
- :mod:`biomech_ekf.nodes.player_node`: a rosbag2 player without ``ros2 bag`` (``play``);
- :mod:`biomech_ekf.nodes.ros_common`: QoS, parameter declaration and time helpers.

Every message is (de)serialised with the rosbags type store of :mod:`biomech_ekf.bag`, live
too (``raw=True`` subscriptions, publishers of CDR bytes), so live and offline runs convert
alike. Importing this package does not import rclpy; the modules do.
"""
