"""`busdoor demo`: the product's main job in miniature, one process, one executor.

The graph is config/demo.yaml's plan, built by busdoor_ros.graph.Graph as `graph --config
config/demo.yaml` builds it (and the launch file, one process per node): the replay, a model
per door leaf, the analyzer and the gap node. The demo adds its reporters: two subscribers
counting what the replay and the models published, and a report of the analyzer's and the
gap node's latest results. After the replay is done the demo spins until every reporter is
settled (or --settle-s passes), then prints each report in that order.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from busdoor_ros.cli.options import non_negative, positive
from busdoor_ros.core.bags import bundled_sample
from busdoor_ros.core.errors import RecordingError
from busdoor_ros.core.modal import summary_table
from busdoor_ros.core.recording import SENSORS
from busdoor_ros.graph import default_config, load_plan

DOORS = ("left", "right")  # the output_sensor of config/demo.yaml's model nodes


@dataclass(frozen=True)
class Reporter:
    """What the demo prints about one node once it is settled."""

    report: object  # () -> str
    settled: object  # () -> bool


def analyzer_settled(node) -> bool:
    """Estimates exist and no message arrived for a second (the stream ended)."""
    lasts = [t for t in node.last_rx_s.values() if t is not None]
    return bool(node.history) and bool(lasts) and time.monotonic() - max(lasts) > 1.0


def analyzer_report(node) -> str:
    """The newest estimate of every door sensor, as `busdoor analyze` prints it."""
    if not node.history:
        return "analyzer: no estimate yet"
    last = node.history[-1]
    head = f"analyzer: window ending at t = {last.t_end_s:g} s ({node.updates} updates)"
    return head + "\n" + summary_table(last)


def gap_settled(node) -> bool:
    """A diagnosis of data that stopped arriving has been published."""
    quiet = time.monotonic() - node.last_msg_s > 0.5
    return quiet and node.published_run_s > node.last_msg_s


def gap_report(node) -> str:
    """One paragraph on the latest diagnosis."""
    from busdoor_ros.nodes.diagnostics import where_text  # rclpy: only once the demo runs

    if node.error:
        return f"gap_node: diagnosis failed: {node.error}"
    if node.last is None:
        return "gap_node: no diagnosis yet (window shorter than min_window_s?)"
    d = node.last
    where = ", ".join(f"{w['kind']} {where_text(w)} {100 * w['share']:.0f} %" for w in d.where[:4])
    return (f"gap_node: {node.runs} diagnoses; latest: {d.verdict}, effect {d.effect} "
            f"(effects {'+'.join(d.effects) or 'none'}), held-out gap {d.gap_before:.4g} -> "
            f"{d.gap_after:.4g}, floor {d.gap_floor:.3g}; where: {where}")


def imu_summary(name: str, topics: dict[str, str], context):
    """A node counting the Imu of `topics` (topic -> replayed topic whose count it must reach):
    per topic messages, rate from the stamps, RMS of y (m/s^2)."""
    from rclpy.node import Node  # rclpy: only once the demo runs (the CLI starts without it)
    from sensor_msgs.msg import Imu

    from busdoor_ros.nodes.common import ANALYSIS_QOS, ns_from_time, with_namespace

    class ImuSummary(Node):
        def __init__(self) -> None:
            super().__init__(name, **with_namespace({"context": context}))
            resolved = {self.resolve_topic_name(t): self.resolve_topic_name(s)
                        for t, s in topics.items()}  # as the replay counts them: absolute
            self.sources = resolved
            self.stats = {topic: [0, None, None, 0.0] for topic in resolved}
            for topic in resolved:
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

    return ImuSummary()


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
    import rclpy  # rclpy: only once the demo runs (the CLI starts without it)
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from busdoor_ros.graph import Graph
    from busdoor_ros.nodes.common import imu_topic, model_imu_topic, spin_until

    config = default_config("demo.yaml")
    plan = load_plan(config)
    recording = args.recording or str(bundled_sample("bag"))
    context = Context()
    rclpy.init(context=context, args=["busdoor-demo", "--ros-args", "--params-file", str(config)])
    summaries, graph = [], None
    try:
        # reporters first: the replay waits for subscribers, so they must exist when it starts
        summaries = [
            imu_summary("demo_measured", {imu_topic(s): imu_topic(s) for s in SENSORS}, context),
            imu_summary("demo_predicted", {model_imu_topic(d): imu_topic("portal") for d in DOORS},
                        context),
        ]
        graph = Graph(plan, context, overrides={"replay_node": [
            Parameter("recording", value=recording),
            Parameter("rate_factor", value=float(args.rate_factor)),
        ]})
        for node in summaries:
            graph.executor.add_node(node)
        analyzer, gap = graph.node("analyzer_node"), graph.node("gap_node")
        reporters = [Reporter(n.report, n.settled) for n in summaries] + [
            Reporter(lambda: analyzer_report(analyzer), lambda: analyzer_settled(analyzer)),
            Reporter(lambda: gap_report(gap), lambda: gap_settled(gap)),
        ]
        replay = graph.source
        start = time.monotonic()
        spin_until(graph.executor, lambda: replay.done, args.timeout_s)
        if replay.error:
            raise RecordingError(replay.error)
        if not replay.done:
            raise RecordingError(f"{recording}: replay not done after {args.timeout_s} s")
        elapsed_s = time.monotonic() - start
        for node in summaries:
            node.expected = dict(replay.counts)
        spin_until(graph.executor, lambda: all(r.settled() for r in reporters), args.settle_s,
                   0.05)
        total = sum(replay.counts.values())
        print(f"replayed {recording}: {total} Imu messages in {elapsed_s:.1f} s "
              f"({total / elapsed_s:.0f} msg/s)")
        for reporter in reporters:
            print(reporter.report())
    finally:
        if graph is not None:
            graph.close()  # the executor, then the graph's nodes
        for node in summaries:
            node.destroy_node()
        context.try_shutdown()
    return 0
