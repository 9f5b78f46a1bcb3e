"""Two buses on one DDS domain: two graphs, namespaces /bus1 and /bus2, each replaying its own
recording into its own analyzer and model, with no crosstalk; their diagnostics share the
absolute /diagnostics and tell the buses apart by name, at 1 Hz, stamped with the wall clock."""

from __future__ import annotations

import os
import time

import numpy as np

from busdoor_ros.core.recording import Recording, write_csv
from busdoor_ros.core.sim import Scenario, simulate
from busdoor_ros.graph import DEFAULTS, Graph

OFFSET_S = {"/bus1": 0.0, "/bus2": 1000.0}  # bus2's recording starts 1000 s later
DURATION_S = {"/bus1": 9.0, "/bus2": 10.0}  # and has more rows: counts tell them apart


def _recording(namespace: str) -> Recording:
    sim = simulate(Scenario(duration_s=DURATION_S[namespace], fs_hz=128.0), seed=3)
    rec = sim.recording
    return Recording(rec.time_s + OFFSET_S[namespace], rec.accel, rec.units, namespace)


def test_two_namespaced_graphs_on_one_domain_do_not_talk(tmp_path):
    import rclpy
    from busdoor_interfaces.msg import ModalEstimate
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context

    from busdoor_ros.nodes.common import make_executor

    recs = {ns: _recording(ns) for ns in OFFSET_S}
    params = tmp_path / "graph.yaml"
    sections = [f"""
{ns}/replay_node:
  ros__parameters: {{recording: "{tmp_path / f"{ns[1:]}.csv"}", rate_factor: 0.0}}"""
                for ns in OFFSET_S]
    params.write_text("\n".join(sections) + """
/**/analyzer_node:
  ros__parameters: {window_s: 6.0, min_window_s: 4.0, hop_s: 1.0}
/**/model_node:
  ros__parameters: {base_topic: portal/imu, output_sensor: left, fs_hz: 128.0}
""")
    for ns, rec in recs.items():
        write_csv(rec, tmp_path / f"{ns[1:]}.csv")
    domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    graphs, contexts = {}, []
    got = {ns: [] for ns in OFFSET_S}
    diagnostics: list[tuple[float, DiagnosticArray]] = []
    try:
        for ns in OFFSET_S:
            context = Context()
            contexts.append(context)
            rclpy.init(args=["graph", "--ros-args", "--params-file", str(params)],
                       context=context, domain_id=domain)
            plan = {**DEFAULTS, "nodes": ["analyzer_node", "model_node"], "namespace": ns}
            graphs[ns] = Graph(plan, context)
        # a listener of its own, in the default namespace, on a third participant
        context = Context()
        contexts.append(context)
        rclpy.init(context=context, domain_id=domain)
        listener = rclpy.create_node("listener", context=context)
        for ns in OFFSET_S:
            listener.create_subscription(ModalEstimate, f"{ns}/left/estimate", got[ns].append, 100)
        listener.create_subscription(
            DiagnosticArray, "/diagnostics", lambda m: diagnostics.append((time.time(), m)), 100)
        executor = make_executor(context=context)
        executor.add_node(listener)

        def spin_all(until, timeout_s):
            deadline = time.monotonic() + timeout_s
            while not until() and time.monotonic() < deadline:
                for graph in graphs.values():
                    for _ in range(30):  # flat-out replay: one row per callback
                        graph.executor.spin_once(timeout_sec=0.0)
                executor.spin_once(timeout_sec=0.002)
            return until()

        def finished():
            return all(g.source.done and g.node("model_node").published == recs[ns].n_samples
                       for ns, g in graphs.items())

        assert spin_all(finished, 240.0), {ns: g.source.counts for ns, g in graphs.items()}
        expected_windows = {ns: int(DURATION_S[ns]) - 4 for ns in OFFSET_S}  # hops 4 .. T-1 s
        spin_all(lambda: all(len(got[ns]) >= expected_windows[ns] for ns in OFFSET_S), 20.0)
        spin_all(lambda: False, 2.5)  # two more diagnostics periods, and any stray message
        for ns, graph in graphs.items():
            rec = recs[ns]
            assert graph.source.counts == {f"{ns}/{s}/imu": rec.n_samples for s in rec.sensors}
            analyzer = graph.node("analyzer_node")
            for sensor, c in analyzer.history[-1].counters.items():
                # the other bus's stamps (1000 s apart, other rows) would be gaps, out of
                # order or more messages than this bus has
                assert (c.gaps, c.out_of_order, c.duplicates) == (0, 0, 0), (ns, sensor, c)
                assert 0.8 * rec.n_samples < c.received <= rec.n_samples, (ns, sensor, c)
            assert graph.node("model_node").published == rec.n_samples
            stamps_s = np.array([m.header.stamp.sec + m.header.stamp.nanosec / 1e9
                                 for m in got[ns]])
            assert len(stamps_s) == len(analyzer.history)
            low, high = rec.time_s[0], rec.time_s[-1] + 1.0
            assert np.all((stamps_s >= low) & (stamps_s <= high)), (ns, stamps_s)
        # /diagnostics: one topic, the namespace in every name, 1 Hz, stamped with now
        names = {s.name for _, m in diagnostics for s in m.status}
        for ns in OFFSET_S:
            for status in ("replay_node: left", "analyzer_node: left", "model_node: model"):
                assert f"{ns[1:]}/{status}" in names, (status, sorted(names))
        per_node = {}
        for arrived, msg in diagnostics:
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec / 1e9
            assert abs(stamp - arrived) < 5.0  # the node clock, not the data's 1970 or 1000 s
            per_node.setdefault(msg.status[0].name.split(":")[0], []).append(arrived)
        for node, arrivals in per_node.items():
            assert len(arrivals) >= 2, node  # republished: the last status again, each second
            gaps = np.diff(arrivals)
            assert np.median(gaps) > 0.5, (node, gaps)  # ~1 Hz, not at the data rate
    finally:
        for graph in graphs.values():
            graph.close()
        for context in contexts:
            context.try_shutdown()
