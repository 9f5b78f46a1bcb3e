"""Fault injection through the whole live path: serial logger -> driver_node -> recorder_node.

Injected: device time glitches (+1000 s, 1e30, a line back), a port loss, a silence, a full
disk (retention makes room), a crash of the recorder (no close, its lock gone as with kill -9)
and a restart on the same folder that salvages. Afterwards every split reads back and the
counts add up: published = on disk + counted losses (disk full, deleted by retention) + what
the crash lost (the open split's unflushed messages, at most one chunk).
The real kill -9 of the `graph` process and two restarts: test_recorder.py.
"""

from __future__ import annotations

import os
import time

import numpy as np
from rclpy.parameter import Parameter
from test_driver_graph import Listener, PtyLogger
from test_recorder import _Quota, _read_all

from busdoor_ros.core.bags import imu_topic, read_recording
from busdoor_ros.core.recorder import BagRecorder
from busdoor_ros.nodes.common import imu_stamp_accel
from busdoor_ros.nodes.driver_node import DriverNode
from busdoor_ros.nodes.recorder_node import RecorderNode

RATE_HZ = 256.0


def _recorder(ros_graph, bags, name):
    return ros_graph.add(RecorderNode(name, context=ros_graph.context, parameter_overrides=[
        Parameter("directory", value=str(bags)), Parameter("topics", value=[imu_topic("left")]),
        Parameter("split_duration_s", value=1.0), Parameter("max_total_mb", value=100.0),
        Parameter("diagnostics_period_s", value=0.2)]))  # fmt: skip


def _session(ros_graph, logger, driver, listener, t0=None, timeout_s=40.0):
    """Run one logger to its end; t0: the device clock started then (monotonic s)."""
    if t0 is not None:  # the device kept counting since t0: its time matches the host's
        k0 = round((time.monotonic() - t0) * RATE_HZ)
        logger._line = lambda k, _line=logger._line: _line(k + k0)
    logger.start()
    logger.ready.set()
    assert ros_graph.spin_until(logger.done.is_set, timeout_s)
    assert ros_graph.spin_until(lambda: len(listener.samples) >= driver.counts["samples"], 10.0)
    ros_graph.spin_for(0.3)
    logger.close()


def test_live_path_under_faults_loses_only_what_it_counts(ros_graph, tmp_path, monkeypatch):
    link, bags = str(tmp_path / "busdoor-left"), tmp_path / "bags"
    script = {100: "jump", 250: "huge", 400: "backward", 600: "close", 900: "silence",
              1100: "jump"}  # fmt: skip
    first = PtyLogger(link, RATE_HZ, 1400, script, seed=1)
    quota = _Quota(monkeypatch, bags, limit=10**12)
    listener = ros_graph.add(Listener("left", context=ros_graph.context))
    recorder = _recorder(ros_graph, bags, "recorder_a")
    driver = ros_graph.add(DriverNode(context=ros_graph.context, parameter_overrides=[
        Parameter("port", value=link), Parameter("sensors", value=["left"]),
        Parameter("rate_hz", value=RATE_HZ), Parameter("silence_s", value=0.4),
        Parameter("reconnect_s", value=0.05), Parameter("diagnostics_period_s", value=0.2)]))
    assert ros_graph.spin_until(lambda: driver.connected, 5.0)
    ros_graph.spin_for(0.3)
    os.write(first.master, b"partial-line-before-start\n")
    quota.limit = quota.used() + 25_000  # the disk fills a few splits in
    t0 = time.monotonic()
    _session(ros_graph, first, driver, listener)
    stats_a = recorder.recorder.stats
    assert stats_a.disk_full_events >= 1 and stats_a.lost_messages > 0
    assert stats_a.splits_deleted >= 1  # retention made room, recording went on

    # Crash: the recorder vanishes without closing its split (what kill -9 leaves behind).
    rec_a = recorder.recorder
    crash_lost = rec_a._split_messages - rec_a._synced_messages
    ros_graph.executor.remove_node(recorder)
    ros_graph.nodes.remove(recorder)
    rec_a._writer, rec_a._lock = None, rec_a._lock.close()
    quota.limit = 10**12  # space again (the operator cleaned up)
    recorder_b = _recorder(ros_graph, bags, "recorder_b")  # restarts on the same folder
    ros_graph.spin_for(0.3)
    second = PtyLogger(link, RATE_HZ, 600, {200: "huge", 400: "close"}, seed=2)
    _session(ros_graph, second, driver, listener, t0=t0)
    recorder_b.recorder.release()

    # The driver counted every glitch and published everything else.
    injected = {kind: first.faults[kind] + second.faults[kind] for kind in first.faults}
    for kind, count in injected.items():
        assert driver.counts[kind] == count, kind
    assert driver.stamper.reboots == 0
    published = len(listener.samples)
    assert published == driver.counts["samples"]
    # The recorders took every message published while they ran.
    stats_b = recorder_b.recorder.stats
    assert stats_a.messages + stats_b.messages == published
    # Every split reads back (with --lenient: a port loss leaves a gap inside a split).
    on_disk = _read_all(bags)
    for split in sorted(p for p in bags.iterdir() if p.name.startswith("busdoor_")):
        assert read_recording(split, lenient=True).n_samples >= 1
    # Nothing on disk that was not published; nothing twice.
    sent = {s: a for s, a, _ in listener.samples}
    decoded = [imu_stamp_accel(data) for _, _, data in on_disk]
    assert len({d[0] for d in decoded}) == len(decoded)
    for stamp, *accel in decoded:
        np.testing.assert_array_equal(accel, sent[stamp])
    # The counts add up.
    lost = stats_a.lost_messages + stats_b.lost_messages
    deleted = stats_a.deleted_messages + stats_b.deleted_messages
    assert len(on_disk) + lost + deleted + crash_lost == published
    assert BagRecorder(bags).stats.salvaged_messages == 0  # nothing left behind in .partial/
