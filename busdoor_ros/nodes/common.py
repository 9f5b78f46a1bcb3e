"""What every node shares: topic names, QoS, Imu <-> numpy, stamps, and the main() runner."""

from __future__ import annotations

import faulthandler
import signal
import struct
import sys

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from rclpy.executors import (
    ExternalShutdownException,
    MultiThreadedExecutor,
    SingleThreadedExecutor,
)
from rclpy.impl.implementation_singleton import rclpy_implementation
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


# Executors, fastest first. rclpy's events executor (C++, one thread) runs the whole graph at
# 7 x real time flat out on 2 cores, the single-threaded one at 1.8 x, the multi-threaded one
# at 0.44 x at best and it stalls at times (its main thread rebuilds the wait set holding the
# GIL while the workers idle): bench/bench_soak.py --executor. Heavy work (gap diagnosis) runs
# in a worker process and the driver reads its port in its own thread: no executor threads needed.
EXECUTORS = ("events", "single_threaded", "multi_threaded")


def make_executor(kind: str = "events", context=None, threads: int = 0):
    """An rclpy executor by name; `threads` (0 = one per CPU) for the multi-threaded one."""
    if kind == "events":
        return _events_executor(context or rclpy.get_default_context())
    if kind == "single_threaded":
        return SingleThreadedExecutor(context=context)
    if kind == "multi_threaded":
        return MultiThreadedExecutor(num_threads=threads or None, context=context)
    raise ValueError(f"executor {kind!r} is not one of {EXECUTORS}")


def _events_executor(context):
    """rclpy.experimental.EventsExecutor(), whose faulthandler.enable() on sys.stderr fails
    where that has no file descriptor (captured output, pytest): here on the process's own."""
    if sys.__stderr__ is not None:
        faulthandler.enable(file=sys.__stderr__)  # a crash in C++ still shows a Python trace
    executor = rclpy_implementation.EventsExecutor(context)
    context.on_shutdown(executor.wake)
    return executor


def run(node_class, args=None) -> None:
    """Entry point body shared by every node: init, spin until Ctrl-C, shut down cleanly.

    A node that ends on a failure it recorded in `node.error` exits with status 1.
    """
    # SIGINT/SIGTERM: during start-up (which can take seconds on a loaded PC) they interrupt
    # construction, a clean exit; once spinning rclpy's handler shuts the context down and the
    # loop ends. Python's own handler must then not raise KeyboardInterrupt inside a callback
    # as well (the events executor logs that as FATAL): ours, which rclpy chains to, does not.
    spinning = []

    def on_signal(signum, frame) -> None:
        if not spinning:
            raise KeyboardInterrupt
        rclpy.try_shutdown()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        rclpy.init(args=args)
        node = node_class()
    except KeyboardInterrupt:
        rclpy.try_shutdown()
        return
    except Exception:
        if rclpy.ok():
            raise
        return  # a signal during start-up: the context is gone, nothing to clean up
    executor = make_executor()
    spinning.append(True)
    try:
        executor.add_node(node)
        # spin_once in a loop, not spin(): the events executor's spin() ignores SIGINT/SIGTERM
        # and busy-waits at 100 % CPU (rclpy 7.1.6), its spin_once(timeout) does neither
        while node.context.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if node.context.ok():
            raise  # a real failure; a publish on a context a signal shut down is none
    finally:
        error = getattr(node, "error", None)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    if error:
        raise SystemExit(1)
