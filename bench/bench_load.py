"""Load: N sensors at R Hz each through driver_node (one pty per sensor) and analyzer_node.

Per rate level a writer thread plays N data loggers (`t_us,ax,ay,az` lines, paced, written
non-blocking: a line the pty will not take is an overrun, as a real UART FIFO would drop it).
Counted: lines written, samples the drivers published, messages the analyzer took. The same
run measures a bare rclpy loop (a thread publishing the same Imu messages on N topics, one
counting subscriber, same executor) as the transport's own ceiling.

    .venv/bin/python bench/bench_load.py [--sensors 6] [--rates 250,500,1000,2000] [--seconds 6]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
import tty

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

from busdoor_ros.nodes.analyzer_node import AnalyzerNode  # noqa: E402
from busdoor_ros.nodes.common import (  # noqa: E402
    ANALYSIS_QOS,
    EXECUTORS,
    NAMESPACE,
    SENSOR_QOS,
    imu_topic,
    make_executor,
    make_imu,
    with_namespace,
)
from busdoor_ros.nodes.driver_node import DriverNode  # noqa: E402

SENSOR_NAMES = ["portal", "left", "right", "portal2", "left2", "right2", "s7", "s8", "s9"]


class CountingAnalyzer(AnalyzerNode):
    def __init__(self, **kwargs) -> None:
        self.received = 0
        super().__init__(**kwargs)

    def _on_imu(self, sensor, msg) -> None:
        self.received += 1
        super()._on_imu(sensor, msg)


class Counter(Node):
    def __init__(self, sensors, **kwargs) -> None:
        super().__init__("counter", **with_namespace(kwargs))
        self.received = 0
        for s in sensors:
            self.create_subscription(Imu, imu_topic(s), self._on, ANALYSIS_QOS)

    def _on(self, _msg) -> None:
        self.received += 1


def _spin(executor, seconds: float, until=lambda: False) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not until():
        executor.spin_once(timeout_sec=0.01)


def _paced(rate_hz: float, seconds: float, emit) -> None:
    """Call emit(k) for every k due, in 2 ms batches, for `seconds`."""
    start, k, n = time.monotonic(), 0, int(rate_hz * seconds)
    while k < n:
        due = min(n, int((time.monotonic() - start) * rate_hz) + 1)
        while k < due:
            emit(k)
            k += 1
        time.sleep(0.002)


def _spin_while_writing(executor, rate_hz: float, seconds: float, emit) -> float:
    """Spin while a thread calls emit(k) at rate_hz for `seconds`; this process's CPU %."""
    writer = threading.Thread(target=_paced, args=(rate_hz, seconds, emit), daemon=True)
    cpu0, wall0 = time.process_time(), time.monotonic()
    writer.start()
    while writer.is_alive():
        executor.spin_once(timeout_sec=0.01)
    return 100 * (time.process_time() - cpu0) / (time.monotonic() - wall0)


def run_driver_level(
    n_sensors: int, rate_hz: float, seconds: float, domain: int, executor_kind: str,
    one_port: bool = False,
) -> dict:  # fmt: skip
    """one_port: one logger printing all sensors on a line (one pty, one driver)."""
    sensors = SENSOR_NAMES[:n_sensors]
    groups = [sensors] if one_port else [[s] for s in sensors]
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    executor = make_executor(executor_kind, context, threads=4)
    tmp = tempfile.mkdtemp(prefix="bench_load_")
    ptys, nodes = [], []
    for group in groups:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        link = os.path.join(tmp, group[0])
        os.symlink(os.ttyname(slave), link)
        ptys.append((master, slave))
        overrides = [
            Parameter("port", value=link),
            Parameter("sensors", value=group),
            Parameter("rate_hz", value=rate_hz),
        ]
        name = f"driver_{group[0]}"
        nodes.append(DriverNode(node_name=name, context=context, parameter_overrides=overrides))
    analyzer = CountingAnalyzer(context=context, parameter_overrides=[
        Parameter("sensors", value=sensors), Parameter("reference_sensor", value=sensors[0]),
        Parameter("window_s", value=10.0), Parameter("min_window_s", value=2.0),
        Parameter("hop_s", value=1.0), Parameter("fs_hz", value=rate_hz)])  # fmt: skip
    for node in [*nodes, analyzer]:
        executor.add_node(node)
    _spin(executor, 5.0, lambda: all(n.connected for n in nodes))
    _spin(executor, 0.5)
    rng = np.random.default_rng(0)
    noise = rng.normal(0, 0.3, (4096, 3))
    written, overrun = [0], [0]

    def emit(k: int) -> None:
        t_us = round(k * 1e6 / rate_hz)
        a = noise[k % 4096] + 0.5 * np.sin(2 * np.pi * 10.4 * k / rate_hz)
        group = ",".join(f"{v:.5f}" for v in a)
        per_line = len(groups[0])
        line = (f"{t_us}" + f",{group}" * per_line + "\n").encode()
        for master, _ in ptys:
            try:
                os.write(master, line)
                written[0] += per_line
            except BlockingIOError:
                overrun[0] += per_line

    cpu_pct = _spin_while_writing(executor, rate_hz, seconds, emit)
    published = lambda: sum(n.counts["samples"] * len(n.sensors) for n in nodes)  # noqa: E731
    _spin(executor, 3.0, lambda: analyzer.received >= published() >= written[0] - 2 * n_sensors)
    result = {
        "planned": int(rate_hz * seconds) * n_sensors,
        "written": written[0],
        "overrun": overrun[0],
        "published": published(),
        "received": analyzer.received,
        "faults": sum(n.counts[k] for n in nodes for k in ("torn", "garbled", "field_count")),
        "cpu_pct": cpu_pct,
        "estimates": analyzer.updates,
    }
    executor.shutdown()
    for node in [*nodes, analyzer]:
        node.destroy_node()
    for master, slave in ptys:
        os.close(master)
        os.close(slave)
    context.try_shutdown()
    return result


def run_bare_level(
    n_sensors: int, rate_hz: float, seconds: float, domain: int, executor_kind: str
) -> dict:
    sensors = SENSOR_NAMES[:n_sensors]
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    executor = make_executor(executor_kind, context, threads=4)
    talker = Node("talker", context=context, namespace=NAMESPACE)
    pubs = [talker.create_publisher(Imu, imu_topic(s), SENSOR_QOS) for s in sensors]
    counter = Counter(sensors, context=context)
    executor.add_node(talker)
    executor.add_node(counter)
    _spin(executor, 1.0)
    sent = [0]
    msg = make_imu(0, (0.1, 0.2, 9.8), "bench")

    def emit(k: int) -> None:
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(round(k * 1e9 / rate_hz), 10**9)
        for pub in pubs:
            pub.publish(msg)
            sent[0] += 1

    cpu_pct = _spin_while_writing(executor, rate_hz, seconds, emit)
    _spin(executor, 3.0, lambda: counter.received >= sent[0])
    result = {"published": sent[0], "received": counter.received,
              "cpu_pct": cpu_pct}  # fmt: skip
    executor.shutdown()
    talker.destroy_node()
    counter.destroy_node()
    context.try_shutdown()
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sensors", type=int, default=6)
    parser.add_argument("--rates", default="250,500,1000,2000")
    parser.add_argument("--seconds", type=float, default=6.0)
    parser.add_argument("--one-port", action="store_true", help="all sensors on one line")
    parser.add_argument("--executor", default="events", choices=EXECUTORS, help="both sides'")
    parser.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    args = parser.parse_args()
    rates = [float(r) for r in args.rates.split(",")]
    n = args.sensors
    layout = "all on one port" if args.one_port else "one port each"
    print(f"# {n} sensors ({layout}), {args.executor} executor, {args.seconds:g} s per level, "
          f"{os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.1f}, Python {sys.version.split()[0]}")  # fmt: skip
    header = (
        f"{'Hz/sensor':>9} {'msg/s':>7} | {'written':>8} {'overrun':>7} {'published':>9} "
        f"{'analyzed':>8} {'kept %':>7} {'CPU %':>6} | {'bare sent':>9} {'bare rcvd':>9} "
        f"{'kept %':>7} {'CPU %':>6} | {'driver/bare':>11}"
    )
    print(header)
    print("-" * len(header))
    for rate in rates:
        d = run_driver_level(n, rate, args.seconds, args.domain, args.executor, args.one_port)
        b = run_bare_level(n, rate, args.seconds, args.domain, args.executor)
        kept = 100 * d["received"] / d["planned"]
        bare_kept = 100 * b["received"] / max(b["published"], 1)
        print(
            f"{rate:9.0f} {rate * n:7.0f} | {d['written']:8d} {d['overrun']:7d} "
            f"{d['published']:9d} {d['received']:8d} {kept:7.2f} {d['cpu_pct']:6.0f} | "
            f"{b['published']:9d} {b['received']:9d} {bare_kept:7.2f} {b['cpu_pct']:6.0f} | "
            f"{kept / bare_kept:11.3f}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
