"""busdoor_ros: live bus door vibration monitoring on ROS 2 Jazzy."""

__version__ = "0.1.0"
