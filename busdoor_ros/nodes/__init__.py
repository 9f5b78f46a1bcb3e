"""Thin rclpy shells around busdoor_ros.core: parameters -> core objects, messages <-> arrays."""
