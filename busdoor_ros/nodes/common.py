"""What every node shares: topic names, QoS, Imu <-> numpy, stamps, and the main() runner."""

from __future__ import annotations

import struct

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from rclpy.executors import ExternalShutdownException
from rclpy.qos import (
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu

from busdoor_ros.core.bags import frame_id, imu_topic  # noqa: F401 (the names bags are written with)

# REP 2003: live drivers publish with sensor data QoS (best effort, shallow).
SENSOR_QOS = qos_profile_sensor_data
# Replay must not lose a sample: reliable with deep history; best-effort subscribers still match.
REPLAY_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.RELIABLE
)
# Subscribers that analyse the streams take both of the above.
ANALYSIS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.BEST_EFFORT
)


def model_imu_topic(sensor: str) -> str:
    return f"/busdoor/model/{sensor}/imu"


def time_from_ns(stamp_ns: int) -> Time:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def ns_from_time(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def make_imu(stamp_ns: int, accel_ms2, frame: str) -> Imu:
    """An Imu carrying only linear acceleration (m/s^2); orientation and rates marked absent."""
    msg = Imu()
    msg.header.stamp = time_from_ns(stamp_ns)
    msg.header.frame_id = frame
    msg.orientation_covariance[0] = -1.0
    msg.angular_velocity_covariance[0] = -1.0
    ax, ay, az = accel_ms2
    msg.linear_acceleration.x = float(ax)
    msg.linear_acceleration.y = float(ay)
    msg.linear_acceleration.z = float(az)
    return msg


def imu_accel(msg: Imu) -> np.ndarray:
    """(3,) linear acceleration of an Imu in m/s^2."""
    a = msg.linear_acceleration
    return np.array((a.x, a.y, a.z))


def imu_stamp_accel(msg: bytes | Imu) -> tuple[int, float, float, float]:
    """(header stamp in ns, linear acceleration x, y, z) of a sensor_msgs/Imu.

    Serialized little-endian CDR (what Fast DDS delivers) is read in place: stamp at byte 4,
    frame_id's length at 12, then, 8-aligned from byte 4, orientation (4), its covariance (9),
    angular velocity (3) and its covariance (9) doubles before the linear acceleration.
    Anything else is deserialized the ordinary way.
    """
    if isinstance(msg, bytes | bytearray | memoryview) and bytes(msg[:2]) == b"\x00\x01":
        sec, nanosec, n_frame = struct.unpack_from("<iII", msg, 4)
        offset = (12 + n_frame + 7) & ~7
        return (sec * 1_000_000_000 + nanosec, *struct.unpack_from("<3d", msg, 4 + offset + 200))
    if not isinstance(msg, Imu):
        msg = deserialize_message(bytes(msg), Imu)
    a = msg.linear_acceleration
    return ns_from_time(msg.header.stamp), a.x, a.y, a.z


def run(node_class, args=None) -> None:
    """Entry point body shared by every node: init, spin until Ctrl-C, shut down cleanly.

    A node that ends on a failure it recorded in `node.error` exits with status 1.
    """
    rclpy.init(args=args)
    node = node_class()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        error = getattr(node, "error", None)
        node.destroy_node()
        rclpy.try_shutdown()
    if error:
        raise SystemExit(1)
