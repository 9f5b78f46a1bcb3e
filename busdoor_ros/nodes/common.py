"""What every node shares: topic names, QoS, Imu <-> numpy, stamps, and the main() runner."""

from __future__ import annotations

import contextlib
import functools
import signal
import sys
import time

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import (
    ExternalShutdownException,
    MultiThreadedExecutor,
    SingleThreadedExecutor,
)
from rclpy.experimental import EventsExecutor
from rclpy.qos import (
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu

from busdoor_ros.core import imu_cdr
from busdoor_ros.core.bags import frame_id as _bag_frame_id
from busdoor_ros.core.errors import ParameterError

# Every node's default namespace: its relative topics resolve below it (/busdoor/left/imu).
# `-r __ns:=/bus7` (or graph.yaml's namespace) moves every topic of a node; /diagnostics stays.
NAMESPACE = "/busdoor"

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


def qos_dict(profile: QoSProfile) -> dict:
    """An rclpy QoS profile as core.bag_meta's plain dict (what a bag records as offered)."""
    return {
        "reliability": profile.reliability.name.lower(),
        "durability": profile.durability.name.lower(),
        "history": profile.history.name.lower(),
        "depth": int(profile.depth),
    }


FRAME_PREFIX = _bag_frame_id("")  # busdoor_: frame ids are <frame_prefix><sensor>, as in bags

# Parameters: every node declares a table name -> (default, description, read_only, range),
# range None, (low, high) or, for integers, (low, high, step); a default that is a
# Parameter.Type declares the parameter without a value (left unset unless given).
# REP 145 parameters of the nodes that publish sensor_msgs/Imu:
IMU_PARAMETERS = {
    "frame_prefix": (FRAME_PREFIX, "header.frame_id = <frame_prefix><sensor> (REP 145; "
                     "config/frames.yaml has their static transforms)", True, None),
    "accel_stddev_ms2": (0.0, "linear-acceleration noise std dev [m/s^2]: the covariance "
                         "diagonal is its square; 0 = unknown (all zeros, REP 145)", True,
                         (0.0, 1000.0)),
}


def descriptor(default, text: str, read_only: bool = False, rng=None) -> ParameterDescriptor:
    """A ParameterDescriptor with the range of a float or int parameter."""
    desc = ParameterDescriptor(description=text, read_only=read_only)
    if rng is not None and isinstance(default, float):
        desc.floating_point_range = [FloatingPointRange(from_value=rng[0], to_value=rng[1])]
    elif rng is not None and isinstance(default, int) and not isinstance(default, bool):
        step = rng[2] if len(rng) > 2 else 0
        desc.integer_range = [IntegerRange(from_value=rng[0], to_value=rng[1], step=step)]
    return desc


def declare_parameters(node, table: dict) -> dict:
    """Declare every parameter of `table` on `node`; returns name -> value (None if unset)."""
    for name, (default, text, read_only, rng) in table.items():
        node.declare_parameter(name, default, descriptor(default, text, read_only, rng))
    return parameter_values(node, table)


def parameter_values(node, names) -> dict:
    values = {}
    for name in names:
        try:
            values[name] = node.get_parameter(name).value
        except ParameterUninitializedException:
            values[name] = None
    return values


def frame_id(sensor: str, prefix: str = FRAME_PREFIX) -> str:
    return f"{prefix}{sensor}"


def with_namespace(node_kwargs: dict) -> dict:
    """A node's keyword arguments with the default namespace unless the caller gave one."""
    return {"namespace": NAMESPACE, **node_kwargs}


def topic(*parts: str) -> str:
    """A busdoor topic name, relative to the node's namespace: topic('left', 'estimate') ->
    'left/estimate' (/busdoor/left/estimate by default). Every node names its topics here."""
    return "/".join(parts)


def imu_topic(sensor: str) -> str:
    return topic(sensor, "imu")


def model_imu_topic(sensor: str) -> str:
    return topic("model", sensor, "imu")


def time_from_ns(stamp_ns: int) -> Time:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def ns_from_time(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def make_imu(stamp_ns: int, accel_ms2, frame: str, accel_stddev_ms2: float = 0.0) -> Imu:
    """An Imu carrying only linear acceleration (m/s^2); orientation and rates marked absent
    (REP 145: covariance[0] = -1); the acceleration covariance diagonal is the noise variance
    (all zeros when accel_stddev_ms2 is 0: unknown)."""
    msg = Imu()
    variance = float(accel_stddev_ms2) ** 2
    msg.linear_acceleration_covariance[0] = msg.linear_acceleration_covariance[4] = variance
    msg.linear_acceleration_covariance[8] = variance
    msg.header.stamp = time_from_ns(stamp_ns)
    msg.header.frame_id = frame
    msg.orientation_covariance[0] = -1.0
    msg.angular_velocity_covariance[0] = -1.0
    ax, ay, az = accel_ms2
    msg.linear_acceleration.x = float(ax)
    msg.linear_acceleration.y = float(ay)
    msg.linear_acceleration.z = float(az)
    return msg


class ImuPublishers:
    """One sensor_msgs/Imu publisher per sensor on <sensor>/imu, each with one message that
    publish() refills: publish() serializes at once, and building a fresh Imu per sample costs
    more than the rest of the publish path (the driver's and the replay's hot loop)."""

    def __init__(self, node, sensors, qos, frame_prefix: str = FRAME_PREFIX,
                 accel_stddev_ms2: float = 0.0) -> None:
        self.sensors = tuple(sensors)
        self.frames = {s: frame_id(s, frame_prefix) for s in self.sensors}
        self.pubs = {s: node.create_publisher(Imu, imu_topic(s), qos) for s in self.sensors}
        self._pairs = [
            (self.pubs[s], make_imu(0, (0.0, 0.0, 0.0), self.frames[s], accel_stddev_ms2))
            for s in self.sensors
        ]

    def publish(self, stamp_ns: int, accels_ms2) -> None:
        """One sample: accels_ms2 holds an (x, y, z) in m/s^2 per sensor, in order."""
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        for (pub, msg), (ax, ay, az) in zip(self._pairs, accels_ms2, strict=True):
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
            accel = msg.linear_acceleration
            accel.x, accel.y, accel.z = ax, ay, az
            pub.publish(msg)


def imu_accel(msg: Imu) -> np.ndarray:
    """(3,) linear acceleration of an Imu in m/s^2."""
    a = msg.linear_acceleration
    return np.array((a.x, a.y, a.z))


def imu_stamp_accel(msg: bytes | Imu) -> tuple[int, float, float, float]:
    """(header stamp in ns, linear acceleration x, y, z) of a sensor_msgs/Imu: serialized
    little-endian CDR (what Fast DDS delivers) is read in place (core.imu_cdr), anything else
    deserialized the ordinary way."""
    if isinstance(msg, bytes | bytearray | memoryview):
        fields = imu_cdr.stamp_accel(msg)
        if fields is not None:
            return fields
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
    raise ParameterError(f"executor {kind!r} is not one of {EXECUTORS}")


def _events_executor(context):
    """rclpy.experimental.EventsExecutor, whose faulthandler.enable() writes to sys.stderr and
    fails where that has no file descriptor (captured output, pytest): the process's own
    stderr stands in for the call, so a crash in C++ still shows a Python trace there."""
    captured = sys.stderr
    try:
        if sys.__stderr__ is not None:
            sys.stderr = sys.__stderr__
        return EventsExecutor(context=context)
    finally:
        sys.stderr = captured


def spin_until(executor, stop=lambda: False, timeout_s: float | None = None,
               slice_s: float = 0.1) -> bool:
    """Spin `executor` until stop() is true (returns True), timeout_s passes or its context
    shuts down (a signal through rclpy's handlers, or Ctrl-C): False. Every loop of the suite
    (run, Graph.spin, the demo, the test fixture) spins here.

    spin_once in slices, not spin(): the events executor's spin() ignores SIGINT/SIGTERM and
    busy-waits at 100 % CPU (rclpy 7.1.6), its spin_once(timeout) does neither. stop() is
    checked between slices, so a slice is the longest it may lag.
    """
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    context = executor.context
    try:
        while not stop():
            if not context.ok():
                return False
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                return bool(stop())
            executor.spin_once(timeout_sec=slice_s if remaining is None
                               else min(slice_s, remaining))
    except (KeyboardInterrupt, ExternalShutdownException):
        return False
    except Exception:
        # a signal that shuts the context down between the check and spin_once fails the wait
        # set's timer there (RCLError 'context is not valid'; exit 1 of `graph`, loaded machine)
        if context.ok():
            raise
        return False
    return True


def unless_shut_down(context, fn, *args, **kwargs):
    """fn(*args, **kwargs), except that a failure because a signal shut `context` down under it
    (rclpy's signal thread won the race: a publish or graph query on the dead context,
    'rcl_shutdown already called') ends quietly, returning None. On a live context every
    failure propagates."""
    try:
        return fn(*args, **kwargs)
    except Exception:
        if context.ok():
            raise


def quiet_on_shutdown(method):
    """unless_shut_down for a callback of a node (or of an object with its `context`): the
    events executor logs an exception escaping a callback as FATAL."""
    @functools.wraps(method)
    def guarded(self, *args, **kwargs):
        return unless_shut_down(self.context, method, self, *args, **kwargs)
    return guarded


def run(node_class, args=None) -> None:
    """Entry point body shared by every node: init, spin until Ctrl-C, shut down cleanly.

    A node that ends on a failure it recorded in `node.error` exits with status 1.
    """
    # SIGINT/SIGTERM: during start-up (which can take seconds on a loaded PC) they interrupt
    # construction, a clean exit; once spinning rclpy's handler shuts the context down on its
    # signal thread and the loop ends. Python's own handler must then not raise
    # KeyboardInterrupt inside a callback (the events executor logs that as FATAL), nor shut
    # down itself: the teardown then raced rclpy's signal thread, which triggers guard
    # conditions the executor's shutdown destroys (graph's segfaults). Ours does nothing.
    spinning = []

    def on_signal(signum, frame) -> None:
        if not spinning:
            raise KeyboardInterrupt

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        rclpy.init(args=args)
        node = node_class()
        executor = make_executor()
        executor.add_node(node)
        spinning.append(True)
    except KeyboardInterrupt:  # a signal before the spin: a clean exit, the process ends
        unless_shut_down(rclpy.get_default_context(), rclpy.try_shutdown)
        return
    except Exception:
        if rclpy.ok():
            raise
        return  # a signal during start-up: the context is gone, nothing to clean up
    try:  # until a signal or the node shuts the context down
        unless_shut_down(node.context, spin_until, executor)
    finally:
        error = getattr(node, "error", None)
        # the node's callbacks leave the executor before it goes: the events executor aborts
        # the process ("callback manager with callbacks remaining") when destroyed with any
        with contextlib.suppress(Exception):  # a context a signal shut down: nothing to detach
            executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
        unless_shut_down(rclpy.get_default_context(), rclpy.try_shutdown)
    if error:
        raise SystemExit(1)
