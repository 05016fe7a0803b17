"""Command-line entry points (thin wrappers over the ROS-free core)."""
