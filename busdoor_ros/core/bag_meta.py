"""What rosbag2 metadata should say about our bags, and rosbags does not write by itself:
the QoS each topic was offered with (so `ros2 bag play` offers it again), `ros_distro: jazzy`,
and the time origin csv2bag added to a CSV's stamps (so bag2csv gives the CSV's time back).

QoS profiles are plain dicts here (core never imports rclpy):
{"reliability": "reliable" | "best_effort", "durability": "volatile" | "transient_local",
 "history": "keep_last" | "keep_all", "depth": int}.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from busdoor_ros.core.errors import BagError

ROS_DISTRO = "jazzy"
TIME_ORIGIN_KEY = "busdoor.csv_time_origin_ns"  # custom_data: ns added to the CSV's time
# What replay_node offers on every Imu topic (nodes.common.REPLAY_QOS): reliable, deep history.
REPLAY_QOS = {"reliability": "reliable", "durability": "volatile", "history": "keep_last",
              "depth": 10000}
# What driver_node offers (REP 2003 sensor data QoS, rclpy's qos_profile_sensor_data).
SENSOR_QOS = {"reliability": "best_effort", "durability": "volatile", "history": "keep_last",
              "depth": 5}


def rosbags_qos(profile: dict):
    """A QoS dict -> rosbags' Qos (for Writer.add_connection's offered_qos_profiles)."""
    # rosbags: half a second of imports, paid only where a bag is written
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    never = QosTime(sec=0x7FFFFFFF, nsec=0xFFFFFFFF)  # rmw's "infinite" as rosbag2 writes it
    try:
        return Qos(
            history=QosHistory[profile["history"].upper()],
            depth=int(profile["depth"]),
            reliability=QosReliability[profile["reliability"].upper()],
            durability=QosDurability[profile["durability"].upper()],
            deadline=never,
            lifespan=never,
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=never,
            avoid_ros_namespace_conventions=False,
        )
    except (KeyError, AttributeError, TypeError, ValueError) as exc:
        raise BagError(f"not a QoS profile: {profile!r} ({exc!r})") from None


def stamp_distro(bag: Path) -> None:
    """Rewrite `ros_distro: rosbags` (rosbags' fixed value) to jazzy in metadata.yaml."""
    meta = Path(bag) / "metadata.yaml"
    text = meta.read_text()
    new = text.replace("  ros_distro: rosbags\n", f"  ros_distro: {ROS_DISTRO}\n", 1)
    if new != text:
        meta.write_text(new)


def csv_time_origin_ns(bag: Path) -> int:
    """The ns csv2bag added to the CSV's time (0 for a bag of other origin)."""
    meta = Path(bag) / "metadata.yaml"
    if not meta.is_file():
        return 0
    try:
        info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
        return int((info.get("custom_data") or {}).get(TIME_ORIGIN_KEY, 0))
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise BagError(f"{meta}: unreadable metadata ({exc!r})") from None
