"""Replay throughput: replay_node flat out vs a bare rclpy publish/subscribe loop, same run.

Both deliver the same Imu messages (the bundled sample's first SECONDS, 3 sensors) to one
in-process subscriber per topic with the default QoS (reliable, depth 10) on the executor the
nodes ship with (nodes.common.make_executor), and both lose nothing: the bare loop publishes
one row and spins until it has arrived, the replay node publishes one row per timer callback.
Runs alternate so machine load hits both alike; the table gives the median of REPEATS.

    ROS_DOMAIN_ID=21 .venv/bin/python bench/bench_replay.py [seconds] [repeats]
"""

from __future__ import annotations

import os
import statistics
import sys
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

from busdoor_ros.core.bags import bundled_sample  # noqa: E402
from busdoor_ros.core.recording import read_csv, stamps_ns  # noqa: E402
from busdoor_ros.nodes.common import (  # noqa: E402
    NAMESPACE,
    REPLAY_QOS,
    frame_id,
    imu_topic,
    make_executor,
    make_imu,
)
from busdoor_ros.nodes.replay_node import ReplayNode  # noqa: E402


class Counter(Node):
    def __init__(self, sensors, **kwargs) -> None:
        super().__init__("counter", start_parameter_services=False, namespace=NAMESPACE, **kwargs)
        self.n = 0
        for s in sensors:
            self.create_subscription(Imu, imu_topic(s), self._take, 10)  # default QoS

    def _take(self, _msg) -> None:
        self.n += 1


def graph():
    context = Context()
    rclpy.init(context=context)
    return context, make_executor(context=context)


def close(context, executor, nodes) -> None:
    executor.shutdown()
    for node in nodes:
        node.destroy_node()
    context.try_shutdown()


def run_bare(rec) -> tuple[int, float]:
    context, executor = graph()
    talker = Node("bare_talker", context=context, start_parameter_services=False,
                  namespace=NAMESPACE)
    counter = Counter(rec.sensors, context=context)
    for node in (talker, counter):
        executor.add_node(node)
    pubs = [talker.create_publisher(Imu, imu_topic(s), REPLAY_QOS) for s in rec.sensors]
    rows = [
        [make_imu(ns, rec.accel_ms2(s)[i], frame_id(s)) for s in rec.sensors]
        for i, ns in enumerate(stamps_ns(rec.time_s).tolist())
    ]
    while any(p.get_subscription_count() < 1 for p in pubs):
        executor.spin_once(timeout_sec=0.01)
    sent = 0
    start = time.perf_counter()
    for row in rows:
        for pub, msg in zip(pubs, row, strict=True):
            pub.publish(msg)
        sent += len(row)
        while counter.n < sent:
            executor.spin_once(timeout_sec=1.0)
    elapsed = time.perf_counter() - start
    close(context, executor, (talker, counter))
    return counter.n, elapsed


def run_replay(csv_path, seconds) -> tuple[int, float]:
    context, executor = graph()
    counter = Counter(("portal", "left", "right"), context=context)
    executor.add_node(counter)
    params = [Parameter("recording", value=str(csv_path)), Parameter("rate_factor", value=0.0),
              Parameter("stop_s", value=float(seconds))]
    replay = ReplayNode(context=context, parameter_overrides=params)
    executor.add_node(replay)
    while not getattr(replay, "_rows_started", False):  # subscribers matched, replay begins
        executor.spin_once(timeout_sec=0.01)
    start = time.perf_counter()
    while not (replay.done and counter.n == sum(replay.counts.values())):
        executor.spin_once(timeout_sec=1.0)
    elapsed = time.perf_counter() - start
    close(context, executor, (replay, counter))
    return counter.n, elapsed


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 3
    csv_path = bundled_sample("csv")
    rec = read_csv(csv_path)
    rec = rec.select(None, rec.time_s[0] + seconds)
    expected = rec.n_samples * len(rec.sensors)
    rates = {"bare rclpy loop": [], "replay_node": []}
    for _ in range(repeats):
        for name, run in (("bare rclpy loop", lambda: run_bare(rec)),
                          ("replay_node", lambda: run_replay(csv_path, seconds))):
            n, elapsed = run()
            assert n == expected, f"{name}: {n} of {expected} messages arrived"
            rates[name].append(n / elapsed)
    base = statistics.median(rates["bare rclpy loop"])
    print(f"{expected} Imu messages per run ({seconds:g} s x 3 sensors), median of {repeats}")
    print(f"{'method':<18}{'msg/s':>10}{'ratio':>8}   runs (msg/s)")
    for name, values in rates.items():
        median = statistics.median(values)
        runs = ", ".join(f"{v:.0f}" for v in values)
        print(f"{name:<18}{median:>10.0f}{median / base:>8.2f}   {runs}")


if __name__ == "__main__":
    main()
