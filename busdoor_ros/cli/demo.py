"""`busdoor demo`: the product's main job in miniature, one process, one executor.

The graph is built from two lists, so later stages join it without touching the loop:
- NODE_FACTORIES: f(setup) -> Node, the working nodes (models, then the replay).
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

from busdoor_ros.cli.options import non_negative, positive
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
    """What the replay delivered, per sensor topic."""
    from busdoor_ros.core.recording import SENSORS
    from busdoor_ros.nodes.common import imu_topic

    topics = {imu_topic(s): imu_topic(s) for s in SENSORS}
    node = ImuSummary("demo_measured", topics, context=setup.context)
    setup.nodes["imu_summary"] = node
    return node


def model_factory(setup: DemoSetup, door: str):
    """The thesis' SDOF (m = 80 kg, k = 344531.52 N/m, c = 670 N s/m) base-excited by the portal."""
    from rclpy.parameter import Parameter

    from busdoor_ros.nodes.common import imu_topic
    from busdoor_ros.nodes.model_node import ModelNode

    node = ModelNode(
        context=setup.context,
        cli_args=["--ros-args", "-r", f"__node:=model_{door}"],
        parameter_overrides=[
            Parameter("base_topic", value=imu_topic("portal")),
            Parameter("output_sensor", value=door),
        ],
    )
    setup.nodes[f"model_{door}"] = node
    return node


def model_summary_factory(setup: DemoSetup):
    """What the model nodes predicted: one door sample per portal sample."""
    from busdoor_ros.nodes.common import imu_topic, model_imu_topic

    topics = {model_imu_topic(d): imu_topic("portal") for d in DOORS}
    node = ImuSummary("demo_predicted", topics, context=setup.context)
    setup.nodes["model_summary"] = node
    return node


def analyzer_factory(setup: DemoSetup):
    from busdoor_ros.nodes.analyzer_node import demo_factory

    return demo_factory(setup)


def gap_factory(setup: DemoSetup):
    from busdoor_ros.nodes.gap_node import demo_factory

    return demo_factory(setup)


DOORS = ("left", "right")
NODE_FACTORIES: list[Callable[[DemoSetup], object]] = [
    functools.partial(model_factory, door=d) for d in DOORS
] + [replay_factory]
# Reporters join the graph first (the replay waits for subscribers) and print in this order.
REPORTERS: list[Callable[[DemoSetup], object]] = [
    imu_summary_factory,
    model_summary_factory,
    analyzer_factory,
    gap_factory,
]


@functools.cache
def _imu_summary_class():
    from rclpy.node import Node
    from sensor_msgs.msg import Imu

    from busdoor_ros.nodes.common import ANALYSIS_QOS, ns_from_time, with_namespace

    class _ImuSummary(Node):
        """Per topic: messages, rate from the stamps, RMS of y (m/s^2)."""

        def __init__(self, name: str, topics: dict[str, str], **kwargs) -> None:
            super().__init__(name, **with_namespace(kwargs))
            topics = {self.resolve_topic_name(t): self.resolve_topic_name(s)
                      for t, s in topics.items()}  # as the replay counts them: absolute
            self.sources = topics  # topic -> replayed topic whose count it must reach
            self.stats = {topic: [0, None, None, 0.0] for topic in topics}
            for topic in topics:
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
                self.stats[t][0] >= self.expected.get(src, 0) for t, src in self.sources.items()
            )

        def report(self) -> str:
            lines = [f"{'topic':<28}{'messages':>10}{'rate_hz':>10}{'y_rms_m/s^2':>14}"]
            for topic, (n, first, last, sum_sq) in self.stats.items():
                rate = (n - 1) / ((last - first) / 1e9) if n > 1 and last > first else float("nan")
                rms = np.sqrt(sum_sq / n) if n else float("nan")
                lines.append(f"{topic:<28}{n:>10}{rate:>10.2f}{rms:>14.4f}")
            return "\n".join(lines)

    return _ImuSummary


def ImuSummary(name: str, topics: dict[str, str], **kwargs):  # noqa: N802 - built lazily
    return _imu_summary_class()(name, topics, **kwargs)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "demo",
        help="replay the bundled sample through the node graph and print what arrived",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--recording", help="CSV or bag to replay instead of the bundled sample")
    p.add_argument(
        "--rate-factor", type=non_negative, default=0.0,
        help="x real time; 0 (default) = as fast as the graph takes it",
    )
    p.add_argument("--timeout-s", type=positive, default=600.0, help="give up after this long")
    p.add_argument("--settle-s", type=non_negative, default=30.0,
                   help="wait after the replay, at most")
    p.set_defaults(run=run_demo, inputs=("recording",), outputs=())


def run_demo(args) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # stay on this machine
    import rclpy
    from rclpy.context import Context

    from busdoor_ros.nodes.common import make_executor

    context = Context()
    rclpy.init(context=context)
    executor = make_executor(context=context)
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
