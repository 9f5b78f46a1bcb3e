"""The live graph at real time while gap_node diagnoses back to back: the diagnosis worker runs
at its lower priority (`nice`) and never delays the live path. Replay (the bundled sample),
analyzer, gap and recorder share one executor as in `graph`; the replay runs flat out until
the gap window is full, then at real time."""

from __future__ import annotations

import multiprocessing
import os
import time

from busdoor_interfaces.msg import ModalEstimate
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Imu

from busdoor_ros.nodes.analyzer_node import AnalyzerNode
from busdoor_ros.nodes.common import ANALYSIS_QOS, imu_stamp_accel, ns_from_time
from busdoor_ros.nodes.gap_node import GapNode
from busdoor_ros.nodes.recorder_node import RecorderNode
from busdoor_ros.nodes.replay_node import ReplayNode

FS_HZ = 256
HOP_S = 1.0
GAP_WINDOW_S = 15.0  # gap_node's shortest window
LIVE_S = 8.0  # real-time seconds with the diagnoses back to back


def _nice_of_threads(pid: int) -> set[int]:
    tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    return {os.getpriority(os.PRIO_PROCESS, tid) for tid in tids}


def test_back_to_back_diagnoses_at_low_priority_delay_nothing_live(ros_graph, tmp_path):
    ctx = ros_graph.context
    gap = ros_graph.add(GapNode(context=ctx, parameter_overrides=[
        Parameter("window_s", value=GAP_WINDOW_S), Parameter("min_window_s", value=GAP_WINDOW_S),
        Parameter("update_period_s", value=0.1), Parameter("n_blocks", value=4)]))  # fmt: skip
    analyzer = ros_graph.add(AnalyzerNode(context=ctx, parameter_overrides=[
        Parameter("window_s", value=10.0), Parameter("min_window_s", value=5.0),
        Parameter("hop_s", value=HOP_S)]))  # fmt: skip
    recorder = ros_graph.add(RecorderNode(context=ctx, parameter_overrides=[
        Parameter("directory", value=str(tmp_path / "bags"))]))
    arrivals: dict[int, float] = {}  # left/imu stamp -> monotonic arrival
    latencies: list[float] = []  # estimate arrival - arrival of its window's last sample
    listener = ros_graph.add(Node("live_listener", context=ctx))
    counts = {"portal": 0, "left": 0, "right": 0}

    def on_imu(sensor, data):
        counts[sensor] += 1
        if sensor == "left":
            arrivals[imu_stamp_accel(data)[0]] = time.monotonic()

    for s in counts:
        listener.create_subscription(Imu, f"/busdoor/{s}/imu", lambda d, s=s: on_imu(s, d),
                                     ANALYSIS_QOS, raw=True)  # fmt: skip
    live = {"since": None}

    def on_estimate(msg: ModalEstimate):
        stamp = ns_from_time(msg.header.stamp)
        last = max((t for t in arrivals if t <= stamp), default=None)
        if live["since"] is not None and last is not None and arrivals[last] > live["since"]:
            latencies.append(time.monotonic() - arrivals[last])

    listener.create_subscription(ModalEstimate, "/busdoor/left/estimate", on_estimate, 50)
    replay = ros_graph.add(ReplayNode(context=ctx, parameter_overrides=[
        Parameter("rate_factor", value=0.0), Parameter("min_subscribers", value=4)]))

    # flat out until the gap window is full, then real time
    assert ros_graph.spin_until(lambda: replay._rows_started and replay._row >= (
        GAP_WINDOW_S + 0.5) * FS_HZ, 60.0)  # fmt: skip
    replay.set_parameters([Parameter("rate_factor", value=1.0)])
    live["since"] = time.monotonic()
    runs_before, busy = gap.runs, []
    while time.monotonic() - live["since"] < LIVE_S:
        ros_graph.spin_for(0.2)
        busy.append(gap._worker is not None and gap._worker.is_alive())

    # the diagnoses ran back to back (a loaded machine makes each one slower, not rarer) in a
    # worker at the parameter's niceness
    assert sum(busy) >= 0.8 * len(busy) and gap.error is None
    own = os.getpriority(os.PRIO_PROCESS, 0)
    # this gap node's worker (an earlier test's may still be winding down)
    (worker,) = [c for c in multiprocessing.active_children() if c.pid in gap._pool._processes]
    assert _nice_of_threads(worker.pid) == {min(19, own + 10)} == {gap.worker_nice}
    assert _nice_of_threads(os.getpid()) == {own}  # the live nodes keep theirs
    # nothing lost: once the replay stops, every node has taken every message published
    ros_graph.executor.remove_node(replay)
    published = sum(replay.counts.values())

    def taken():
        into_analyzer = sum(ch.counters.received for ch in analyzer.analyzer.channels.values())
        return [sum(counts.values()), sum(gap.received.values()),
                recorder.recorder.stats.messages,
                into_analyzer + sum(len(p) for p in analyzer._pending.values())]  # fmt: skip

    ros_graph.spin_until(lambda: taken() == [published] * 4, 5.0)
    assert taken() == [published] * 4
    # the analyzer kept its hop: each live estimate within HOP_S of its window's last sample
    assert len(latencies) >= LIVE_S / HOP_S - 2
    print(f"latency max {max(latencies):.3f} s, {gap.runs - runs_before} diagnoses done")
    assert max(latencies) < HOP_S
