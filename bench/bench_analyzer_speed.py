"""Speed of the analyzer: estimate update time, and the input rate the node keeps up with.

    export ROS_DOMAIN_ID=23 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    .venv/bin/python bench/bench_analyzer_speed.py

1. One estimate update (3 sensors, 60 s windows at 256 Hz: both door fits, spectra, checks):
   median over repeated Analyzer.estimate_at calls, wall and process CPU time (the CPU time is
   what the update costs; the wall time adds whatever the other processes on the machine take),
   beside one 15360-point numpy rfft measured the same way in the same run.
2. Throughput: a publisher process sends sensor_msgs/Imu on the 3 topics at a paced rate for a
   few seconds; in this process either the analyzer node or a bare rclpy subscriber that only
   counts takes them. A rate is sustained when every message arrives and the backlog is gone
   within 0.5 s of the publisher's end. Rates are multiples of the default load 3 x 256 Hz.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import numpy as np

from busdoor_ros.core.modal import Analyzer, AnalyzerConfig
from busdoor_ros.core.recording import stamps_ns
from busdoor_ros.core.sim import Scenario, simulate

DEFAULT_LOAD = 3 * 256  # msg/s
FACTORS = (1, 2, 4, 6, 8)
SECONDS = 4.0

PUBLISHER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    import rclpy
    from busdoor_ros.nodes import common
    from sensor_msgs.msg import Imu
    rate, seconds = float(sys.argv[1]), float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node("speed_publisher", namespace=common.NAMESPACE)
    sensors = ("portal", "left", "right")
    pubs = [node.create_publisher(Imu, common.imu_topic(s), common.REPLAY_QOS) for s in sensors]
    deadline = time.monotonic() + 10
    while any(p.get_subscription_count() == 0 for p in pubs) and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.01)
    time.sleep(0.5)
    per_sensor = rate / 3
    n = int(per_sensor * seconds)
    rng = np.random.default_rng(0)
    t0 = time.monotonic()
    for i in range(n):
        stamp = int(i * 1e9 / 256)  # data time at the nominal 256 Hz, whatever the send rate
        for s, pub in zip(sensors, pubs):
            pub.publish(common.make_imu(stamp, (0.1, rng.standard_normal(), 9.8),
                                        common.frame_id(s)))
        wait = t0 + (i + 1) / per_sensor - time.monotonic()
        if wait > 0:
            time.sleep(wait)
    print(3 * n, time.monotonic() - t0, flush=True)
    time.sleep(2.0)
    node.destroy_node()
    rclpy.shutdown()
    """
)


def update_time_ms():
    rec = simulate(Scenario(duration_s=62.0), seed=1).recording
    an = Analyzer(AnalyzerConfig())
    ns = stamps_ns(rec.time_s)
    for s in rec.sensors:
        an.push(s, ns, rec.accel_ms2(s))
    b = int(61e9)
    x = np.random.default_rng(0).standard_normal(15360)
    return _median_ms(lambda: an.estimate_at(b), 40), _median_ms(lambda: np.fft.rfft(x), 200)


def _median_ms(func, n):
    wall, cpu = [], []
    for _ in range(n):
        t, c = time.perf_counter(), time.process_time()
        func()
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - t)
    return 1000 * float(np.median(wall)), 1000 * float(np.median(cpu))


def callback_capacity() -> tuple[float, int]:
    """Messages per CPU second the analyzer node's own work sustains (its Imu callback with
    the batching, pushes and every hop's estimate), fed 60 s of 3-sensor data directly, no DDS;
    and the number of estimates made."""
    from busdoor_ros.nodes import common

    rec = simulate(Scenario(duration_s=80.0), seed=2).recording
    ns = stamps_ns(rec.time_s)
    from rclpy.serialization import serialize_message

    msgs = [  # serialized, as the node's raw subscriptions receive them
        (s, serialize_message(common.make_imu(int(ns[i]), rec.accel_ms2(s)[i], common.frame_id(s))))
        for i in range(rec.n_samples)
        for s in rec.sensors
    ]
    return node_capacity(msgs)


def node_capacity(msgs) -> tuple[float, int]:
    """(messages per CPU second, estimates made) of a fresh analyzer_node's own callback fed
    `msgs`, (sensor, serialized Imu) pairs, directly: no DDS."""
    import rclpy
    from rclpy.context import Context

    from busdoor_ros.nodes.analyzer_node import AnalyzerNode

    context = Context()
    rclpy.init(context=context)
    node = AnalyzerNode(context=context)
    t = time.process_time()
    for sensor, msg in msgs:
        node._on_imu(sensor, msg)
    cpu = time.process_time() - t
    n_estimates = node.updates
    node.destroy_node()
    context.try_shutdown()
    return len(msgs) / cpu, n_estimates


def throughput(kind: str, rate: float):
    import rclpy
    from rclpy.context import Context
    from sensor_msgs.msg import Imu

    from busdoor_ros.nodes import common
    from busdoor_ros.nodes.analyzer_node import AnalyzerNode

    context = Context()
    rclpy.init(context=context)
    executor = common.make_executor(context=context)
    if kind == "analyzer":
        node = AnalyzerNode(context=context)

        def count():
            pending = sum(len(p) for p in node._pending.values())
            return pending + sum(c.counters.received for c in node.analyzer.channels.values())

    else:
        node = rclpy.create_node("bare_subscriber", context=context, namespace=common.NAMESPACE)
        received = [0]

        def on_msg(_msg):
            received[0] += 1

        for s in ("portal", "left", "right"):
            node.create_subscription(Imu, common.imu_topic(s), on_msg, common.ANALYSIS_QOS)

        def count():
            return received[0]

    executor.add_node(node)
    pub = subprocess.Popen(
        [sys.executable, "-c", PUBLISHER, str(rate), str(SECONDS)],
        stdout=subprocess.PIPE,
        text=True,
        env=os.environ.copy(),
    )
    while not _printed(pub):  # the publisher prints when it has sent everything
        executor.spin_once(timeout_sec=0.01)
    sent, pub_s = (float(v) for v in pub.stdout.readline().split())
    end = time.monotonic()
    while count() < sent and time.monotonic() - end < 3.0:
        executor.spin_once(timeout_sec=0.01)
    lag_s = time.monotonic() - end
    got = count()
    pub.wait()
    executor.shutdown()
    node.destroy_node()
    context.try_shutdown()
    return int(sent), int(got), lag_s, sent / pub_s


def _printed(proc) -> bool:
    import select

    ready, _, _ = select.select([proc.stdout], [], [], 0)
    return bool(ready)


def main() -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    (upd_wall, upd_cpu), (fft_wall, fft_cpu) = update_time_ms()
    print("estimate update, 3 sensors, 60 s windows at 256 Hz (median):")
    for what, upd, fft in (("CPU ", upd_cpu, fft_cpu), ("wall", upd_wall, fft_wall)):
        print(f"  {what} {upd:7.2f} ms = {upd / fft:5.1f} x one 15360-point rfft ({fft:.3f} ms)")
    print()
    capacity, n_est = callback_capacity()
    print(
        f"analyzer node's own work (callback, pushes, {n_est} estimates over 80 s of data): "
        f"{capacity:,.0f} msg per CPU second = {capacity / DEFAULT_LOAD:.0f} x the default load\n"
    )
    print(
        f"{'rate msg/s':>10s} {'x load':>6s} {'subscriber':>10s} {'sent':>6s} {'got':>6s} "
        f"{'lag s':>6s} {'kept up':>7s}"
    )
    best = {"bare": 0, "analyzer": 0}
    for factor in FACTORS:
        rate = factor * DEFAULT_LOAD
        for kind in ("bare", "analyzer"):
            sent, got, lag, achieved = throughput(kind, rate)
            ok = got >= sent and lag <= 0.5 and achieved >= 0.95 * rate
            if ok:
                best[kind] = max(best[kind], rate)
            print(
                f"{rate:10.0f} {factor:6d} {kind:>10s} {sent:6d} {got:6d} {lag:6.2f} "
                f"{'yes' if ok else 'NO':>7s}"
            )
    print(
        f"\nhighest sustained rate: analyzer {best['analyzer']} msg/s "
        f"({best['analyzer'] / DEFAULT_LOAD:g} x default load), bare subscriber {best['bare']} "
        f"msg/s; ratio analyzer / bare = {best['analyzer'] / max(best['bare'], 1):.2f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
