"""Fault injection through the whole live path: serial logger -> driver_node -> recorder_node.

Injected: device time glitches (+1000 s, 1e30, a line back), a port loss, a silence, a full
disk (retention makes room), a crash of the recorder (no close, its lock gone as with kill -9)
and a restart on the same folder that salvages. Afterwards every split reads back and the
counts add up: published = on disk + counted losses (disk full, deleted by retention) + what
the crash lost (the open split's unflushed messages, at most one chunk).
The real kill -9 of the `graph` process and two restarts: test_recorder.py. The recorder process
killed with SIGKILL at 10 random moments of a live stream, each restart reporting what the crash
cost: below.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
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


# ------------------------------------------------------------ SIGKILL of the recorder process

KILLS = 10
CHUNK_S = 0.5  # the recorder's chunk_s here: the bound each kill is held to
SPEED = 2.0  # x real time: 3 x 512 msg/s, so the ten lives are short


def _crash_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if "was left open by a crash" in line]


def test_sigkill_of_the_recorder_at_10_random_moments_loses_under_chunk_s_each(
    ros_graph, tmp_path
):
    """The recorder process killed with SIGKILL at 10 random moments of a live stream (a power
    cut as the process sees it), started again each time on the same folder. Each crash loses
    less than chunk_s of what the recorder had taken, and each restart says so: its log and its
    /diagnostics report the messages salvaged and lost, which match the stream exactly."""
    import re
    import signal
    import subprocess
    import sys
    import threading

    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import Imu

    from busdoor_ros.core.bags import _imu_serializer, frame_id
    from busdoor_ros.core.recording import SENSORS
    from busdoor_ros.nodes.common import SENSOR_QOS

    store = get_typestore(Stores.ROS2_JAZZY)
    serialize = {s: _imu_serializer(store, frame_id(s)) for s in SENSORS}
    topics = {s: f"/busdoor/{s}/imu" for s in SENSORS}
    node = ros_graph.add(Node("fault_source", context=ros_graph.context))
    pubs = {s: node.create_publisher(Imu, topics[s], SENSOR_QOS) for s in SENSORS}  # a driver
    diagnostics = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 50)
    published = []  # row stamps (ns), in order: every row is 3 messages
    stop = threading.Event()

    def source() -> None:  # a sensor at SPEED x real time, stamps its own (data) time
        t0, k = time.monotonic(), 0
        while not stop.is_set():
            due = t0 + k / (RATE_HZ * SPEED)
            if due > time.monotonic():
                time.sleep(min(0.004, due - time.monotonic()))
                continue
            stamp = 1_700_000_000 * 10**9 + round(k * 1e9 / RATE_HZ)
            for s in SENSORS:
                pubs[s].publish(serialize[s](stamp, np.array([0.0, 0.001 * k, 1.0])))
            published.append(stamp)
            k += 1

    bags = tmp_path / "bags"
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    command = [sys.executable, "-c", "from busdoor_ros.nodes.recorder_node import main; main()",
               "--ros-args",
               "-p", f"directory:={bags}", "-p", f"chunk_s:={CHUNK_S}",
               "-p", "split_duration_s:=3600.0", "-p", "diagnostics_period_s:=0.1"]  # fmt: skip
    rng = np.random.default_rng(25)
    feeder = threading.Thread(target=source, daemon=True)
    feeder.start()
    killed_at, logs, reported, seen = [], [], [], {""}
    try:
        for life in range(KILLS + 1):
            proc = subprocess.Popen(command, env=env, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True)  # fmt: skip
            n_diag = len(diagnostics)

            def status(n_diag=n_diag):  # this life's newest recorder status, once recording
                for array in reversed(diagnostics[n_diag:]):
                    for st in array.status:
                        values = {kv.key: kv.value for kv in st.values}
                        if st.name.endswith("recorder_node: bags") and (
                            values["current_split"] not in seen
                        ):
                            return values
                return None

            assert ros_graph.spin_until(lambda: status() is not None, 20.0), life
            reported.append(status())
            seen.add(reported[-1]["current_split"])
            if life == KILLS:
                break
            moment = time.monotonic() + rng.uniform(0.2, 0.8)  # the random moment
            ros_graph.spin_until(lambda moment=moment: time.monotonic() >= moment, 5.0)
            proc.send_signal(signal.SIGKILL)
            killed_at.append(published[-1])  # the newest row published when the kill came
            proc.wait(timeout=10)
            logs.append(proc.stdout.read())
        proc.send_signal(signal.SIGTERM)  # the last life stops cleanly
        out, _ = proc.communicate(timeout=20)
        logs.append(out)
        assert proc.returncode == 0, out[-2000:]
    finally:
        stop.set()
        proc.kill()
        feeder.join(5)

    splits = sorted(p for p in bags.iterdir() if p.name.startswith("busdoor_"))
    assert len(splits) == KILLS + 1  # one split per crash, plus the clean last one
    row = {stamp: k for k, stamp in enumerate(published)}
    from rosbags.rosbag2 import Reader

    for life, split in enumerate(splits):
        with Reader(split) as reader:
            stamps = [t for _, t, _ in reader.messages()]
        rows = sorted({row[t] for t in stamps})  # every message on disk was published
        assert rows == list(range(rows[0], rows[-1] + 1))  # no gap inside a life
        if life == KILLS:
            continue
        # the restart's log line and /diagnostics (life + 1) against the stream
        (line,) = _crash_lines(logs[life + 1])
        assert split.name in line
        salvaged, lost = (int(v) for v in re.search(
            r"salvaged (\d+) messages, lost (\d+) messages", line).groups())  # fmt: skip
        span_s = float(re.search(r"([\d.]+) s of data", line)[1])
        assert salvaged == len(stamps)
        assert reported[life + 1]["crashed_splits"] == "1"
        assert reported[life + 1]["crash_lost_messages"] == str(lost)
        assert 0 <= span_s < CHUNK_S  # what the recorder had taken and lost
        # published from the kill back to the last row on disk: the crash's whole cost,
        # what was still in flight to the recorder included
        lost_s = (killed_at[life] - published[rows[-1]]) / 1e9
        print(f"kill {life + 1}: {salvaged} salvaged, {lost} lost ({span_s:.3f} s taken, "
              f"{lost_s:.3f} s published since the last row on disk)")
        assert span_s <= lost_s + 1e-3 < CHUNK_S + 0.5  # + up to 0.5 s in flight
        assert lost == pytest.approx(span_s * RATE_HZ * 3, abs=3)  # one row per topic
