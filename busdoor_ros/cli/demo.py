"""`busdoor demo`: the product's main job in miniature, one process, one executor.

The graph is built from two lists, so later stages join it without touching the loop:
- NODE_FACTORIES: f(setup) -> Node, the working nodes (replay first; analyzer, model, gap later).
- REPORTERS: f(setup) -> Node with report() -> str, subscribers that print what arrived.
Any node may define settled() -> bool; after the replay is done the demo spins until every such
node is settled (or --settle-s passes), then prints each reporter's report in list order.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from busdoor_ros.core.bags import bundled_sample
from busdoor_ros.core.errors import RecordingError


@dataclass
class DemoSetup:
    """What factories get: the Context to create nodes in, the recording, the CLI arguments."""

    context: object
    recording: str
    args: object
    nodes: dict[str, object] = field(default_factory=dict)  # name -> node, filled as built


def replay_factory(setup: DemoSetup):
    from rclpy.parameter import Parameter

    from busdoor_ros.nodes.replay_node import ReplayNode

    params = [
        Parameter("recording", value=setup.recording),
        Parameter("rate_factor", value=float(setup.args.rate_factor)),
    ]
    node = ReplayNode(context=setup.context, parameter_overrides=params)
    setup.nodes["replay"] = node
    return node


def imu_summary_factory(setup: DemoSetup):
    node = ImuSummary(context=setup.context)
    setup.nodes["imu_summary"] = node
    return node


NODE_FACTORIES: list[Callable[[DemoSetup], object]] = [replay_factory]
REPORTERS: list[Callable[[DemoSetup], object]] = [imu_summary_factory]


@functools.cache
def _imu_summary_class():
    from rclpy.node import Node
    from sensor_msgs.msg import Imu

    from busdoor_ros.core.recording import SENSORS
    from busdoor_ros.nodes.common import ANALYSIS_QOS, imu_topic, ns_from_time

    class _ImuSummary(Node):
        """Per topic: messages, rate from the stamps, RMS of y (m/s^2)."""

        def __init__(self, sensors=SENSORS, **kwargs) -> None:
            super().__init__("demo_imu_summary", **kwargs)
            self.stats = {imu_topic(s): [0, None, None, 0.0] for s in sensors}
            for s in sensors:
                topic = imu_topic(s)
                self.create_subscription(
                    Imu, topic, lambda msg, t=topic: self._take(t, msg), ANALYSIS_QOS
                )
            self.expected: dict[str, int] | None = None  # set to the replay's counts when done

        def _take(self, topic: str, msg) -> None:
            st = self.stats[topic]
            stamp_ns = ns_from_time(msg.header.stamp)
            st[0] += 1
            st[1] = stamp_ns if st[1] is None else st[1]
            st[2] = stamp_ns
            st[3] += msg.linear_acceleration.y ** 2

        def settled(self) -> bool:
            return self.expected is not None and all(
                self.stats[t][0] >= n for t, n in self.expected.items() if t in self.stats
            )

        def report(self) -> str:
            lines = [f"{'topic':<22}{'messages':>10}{'rate_hz':>10}{'y_rms_m/s^2':>14}"]
            for topic, (n, first, last, sum_sq) in self.stats.items():
                rate = (n - 1) / ((last - first) / 1e9) if n > 1 and last > first else float("nan")
                rms = np.sqrt(sum_sq / n) if n else float("nan")
                lines.append(f"{topic:<22}{n:>10}{rate:>10.2f}{rms:>14.4f}")
            return "\n".join(lines)

    return _ImuSummary


def ImuSummary(**kwargs):  # noqa: N802 - a class built lazily so the CLI imports without rclpy
    return _imu_summary_class()(**kwargs)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "demo",
        help="replay the bundled sample through the node graph and print what arrived",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--recording", help="CSV or bag to replay instead of the bundled sample")
    p.add_argument(
        "--rate-factor", type=float, default=0.0,
        help="x real time; 0 (default) = as fast as the graph takes it",
    )
    p.add_argument("--timeout-s", type=float, default=600.0, help="give up after this long")
    p.add_argument("--settle-s", type=float, default=30.0, help="wait after the replay, at most")
    p.set_defaults(run=run_demo)


def run_demo(args) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # stay on this machine
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    recording = args.recording or str(bundled_sample("bag"))
    setup = DemoSetup(context, recording, args)
    nodes = []
    try:
        # reporters first: the replay waits for subscribers, so they must exist when it starts
        reporters = [factory(setup) for factory in REPORTERS]
        nodes = reporters + [factory(setup) for factory in NODE_FACTORIES]
        for node in nodes:
            executor.add_node(node)
        replay = setup.nodes["replay"]
        start = time.monotonic()
        while not replay.done and time.monotonic() - start < args.timeout_s:
            executor.spin_once(timeout_sec=0.1)
        if replay.error:
            raise RecordingError(replay.error)
        if not replay.done:
            raise RecordingError(f"{recording}: replay not done after {args.timeout_s} s")
        elapsed_s = time.monotonic() - start
        for node in nodes:
            if hasattr(node, "expected"):
                node.expected = dict(replay.counts)
        settle_until = time.monotonic() + args.settle_s
        waiting = [n for n in nodes if hasattr(n, "settled")]
        while not all(n.settled() for n in waiting) and time.monotonic() < settle_until:
            executor.spin_once(timeout_sec=0.05)
        total = sum(replay.counts.values())
        print(f"replayed {recording}: {total} Imu messages in {elapsed_s:.1f} s "
              f"({total / elapsed_s:.0f} msg/s)")
        for reporter in reporters:
            print(reporter.report())
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        context.try_shutdown()
    return 0
