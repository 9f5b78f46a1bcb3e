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

SLOTS = 5  # recorder processes side by side, each on its own folder: DDS discovery of a new
KILLS_PER_SLOT = 2  # process takes seconds here, so the 10 kills overlap in time
CHUNK_S = 0.5  # the recorders' chunk_s: the bound each kill is held to


def _crash_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if "was left open by a crash" in line]


def test_sigkill_of_the_recorder_at_10_random_moments_loses_under_chunk_s_each(
    ros_graph, tmp_path
):
    """Recorder processes killed with SIGKILL at 10 random moments of a live stream (a power
    cut as the process sees it), each started again on its folder. Each crash loses less than
    chunk_s of what the recorder had taken, and each restart says so: its log and its
    /diagnostics report the messages salvaged and lost, which match the stream exactly."""
    import re
    import signal
    import subprocess
    import sys
    import threading

    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import Imu

    from busdoor_ros.core.bags import _imu_serializer, frame_id
    from busdoor_ros.core.recording import SENSORS
    from busdoor_ros.nodes.common import SENSOR_QOS

    store = get_typestore(Stores.ROS2_JAZZY)
    serialize = {s: _imu_serializer(store, frame_id(s)) for s in SENSORS}
    node = ros_graph.add(Node("fault_source", context=ros_graph.context))
    # a live driver's QoS (best effort): on a loaded machine the transport may drop a message,
    # which no recorder ever sees; what is checked is what the recorders took
    pubs = {s: node.create_publisher(Imu, f"/busdoor/{s}/imu", SENSOR_QOS)
            for s in SENSORS}  # fmt: skip
    statuses = {}  # slot -> the newest recorder status values
    lock = threading.Lock()

    def on_diagnostics(array) -> None:
        for st in array.status:
            match = re.fullmatch(r"busdoor/recorder_s(\d): bags", st.name)
            if match:
                with lock:
                    statuses[int(match[1])] = {kv.key: kv.value for kv in st.values}

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 100)
    published = []  # row stamps (ns), in order: every row is 3 messages
    stop = threading.Event()

    def source() -> None:  # a sensor at real time, stamped with its own (data) time
        t0, k = time.monotonic(), 0
        while not stop.is_set():
            due = t0 + k / RATE_HZ
            if due > time.monotonic():
                time.sleep(max(0.0, min(0.004, due - time.monotonic())))
                continue
            stamp = 1_700_000_000 * 10**9 + round(k * 1e9 / RATE_HZ)
            for s in SENSORS:
                pubs[s].publish(serialize[s](stamp, np.array([0.0, 0.001 * k, 1.0])))
            published.append(stamp)
            k += 1

    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    runs = {slot: {"killed_at": [], "logs": [], "reported": [], "error": None}
            for slot in range(SLOTS)}  # fmt: skip

    def slot_lives(slot: int) -> None:  # start, kill at a random moment, ..., stop cleanly
        run, rng = runs[slot], np.random.default_rng(25 + slot)
        command = [sys.executable, "-c", "from busdoor_ros.nodes.recorder_node import main; "
                   "main()", "--ros-args", "-r", f"__node:=recorder_s{slot}",
                   "-p", f"directory:={tmp_path / f'bags{slot}'}", "-p", f"chunk_s:={CHUNK_S}",
                   "-p", "split_duration_s:=3600.0",
                   "-p", "diagnostics_period_s:=0.1"]  # fmt: skip
        seen = {""}
        try:
            for life in range(KILLS_PER_SLOT + 1):
                proc = subprocess.Popen(command, env=env, stdout=subprocess.PIPE,
                                        stderr=subprocess.STDOUT, text=True)  # fmt: skip
                deadline = time.monotonic() + 60
                while True:  # this life's first status while recording: it has begun
                    with lock:
                        status = statuses.get(slot)
                    if status and status["current_split"] not in seen:
                        break
                    if proc.poll() is not None or time.monotonic() > deadline:
                        proc.kill()
                        raise AssertionError(f"slot {slot} life {life}: no status (exit "
                                             f"{proc.poll()}, last {status}):\n"
                                             f"{proc.communicate()[0][-3000:]}")
                    time.sleep(0.02)
                seen.add(status["current_split"])
                run["reported"].append(status)
                if life == KILLS_PER_SLOT:
                    break
                time.sleep(rng.uniform(0.3, 1.0))  # the random moment
                proc.send_signal(signal.SIGKILL)
                run["killed_at"].append(published[-1])  # the newest row published then
                proc.wait(timeout=10)
                run["logs"].append(proc.stdout.read())
            proc.send_signal(signal.SIGTERM)  # the last life stops cleanly
            out, _ = proc.communicate(timeout=20)
            run["logs"].append(out)
            assert proc.returncode == 0, out[-2000:]
        except BaseException as exc:  # reported by the main thread
            run["error"] = exc
            proc.kill()

    feeder = threading.Thread(target=source, daemon=True)
    feeder.start()
    slots = [threading.Thread(target=slot_lives, args=(k,), daemon=True) for k in range(SLOTS)]
    for t in slots:
        t.start()
    try:
        assert ros_graph.spin_until(lambda: not any(t.is_alive() for t in slots), 120.0)
    finally:
        stop.set()
        feeder.join(5)
    for run in runs.values():
        if run["error"] is not None:
            raise run["error"]

    row = {stamp: k for k, stamp in enumerate(published)}
    kills = 0
    for slot, run in runs.items():
        bags = tmp_path / f"bags{slot}"
        splits = {p.name: p for p in bags.iterdir() if p.name.startswith("busdoor_")}
        on_disk = {}  # split name -> (last row, messages): each published once, in order
        for name, split in splits.items():
            with Reader(split) as reader:
                by_topic = {}
                for conn, stamp, _ in reader.messages():
                    by_topic.setdefault(conn.topic, []).append(row[stamp])
            for rows in by_topic.values():
                assert rows == sorted(set(rows))
            on_disk[name] = (max(r[-1] for r in by_topic.values()),
                             sum(len(r) for r in by_topic.values()))  # fmt: skip
        # one crash line per kill, in the next life's log, with /diagnostics saying the same
        for life in range(KILLS_PER_SLOT):
            (line,) = _crash_lines(run["logs"][life + 1])
            name = re.search(r"split (\S+) was left open", line)[1]
            salvaged, lost = (int(v) for v in re.search(
                r"salvaged (\d+) messages, lost (\d+) messages", line).groups())  # fmt: skip
            span_s = float(re.search(r"([\d.]+) s of data", line)[1])
            assert run["reported"][life + 1]["crashed_splits"] == "1"
            assert run["reported"][life + 1]["crash_lost_messages"] == str(lost)
            # what the recorder had taken and lost: a chunk closes once its oldest message is
            # chunk_s old, so it holds at most chunk_s and the row that reached it
            assert 0 <= span_s <= CHUNK_S + 1.0 / RATE_HZ
            # what that span holds: the three topics arrive apart by a few rows (more on a
            # loaded machine), so a chunk may end on different rows of each
            assert lost <= (span_s + 0.1) * RATE_HZ * 3
            kills += 1
            if salvaged == 0:  # killed before its first chunk: the crash left no split
                assert name not in splits
                print(f"kill {kills}: 0 salvaged, {lost} lost ({span_s:.3f} s taken)")
                continue
            last_row, messages = on_disk.pop(name)
            assert salvaged == messages
            # published from the kill back to the last row on disk: the crash's whole cost, with
            # what was still on its way to the recorder (on a loaded machine, seconds: not held
            # to a bound here; the recorder never had it)
            lost_s = (run["killed_at"][life] - published[last_row]) / 1e9
            print(f"kill {kills}: {salvaged} salvaged, {lost} lost ({span_s:.3f} s taken, "
                  f"{lost_s:.3f} s published since the last row on disk)")
            # the report never claims more than was lost (a row is published before it is
            # listed, and the log rounds to 1 ms)
            assert span_s <= lost_s + 1 / RATE_HZ + 1e-3
        assert len(on_disk) == 1  # and the clean last life's split
    assert kills == SLOTS * KILLS_PER_SLOT == 10
