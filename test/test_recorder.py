"""core.recorder and recorder_node: splits, retention, crash recovery, replay of the splits."""

from __future__ import annotations

import os

import numpy as np
import pytest
import yaml

from busdoor_ros.core.bags import _imu_serializer, frame_id, imu_topic, read_recording
from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.recorder import (
    PARTIAL_DIR,
    BagRecorder,
    header_stamp_ns,
    read_mcap_prefix,
)
from busdoor_ros.core.recording import SENSORS, Recording, write_csv

IMU = "sensor_msgs/msg/Imu"
FS_HZ = 256.0
T0_NS = 1_700_000_000 * 10**9


@pytest.fixture(scope="module")
def serializers():
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    return {s: _imu_serializer(store, frame_id(s)) for s in SENSORS}


def _stream(serializers, n_rows: int, seed: int = 0):
    """(topic, stamp, data, accel) per message, three sensors per row, time order."""
    rng = np.random.default_rng(seed)
    accel = rng.normal(0.0, 1.0, (n_rows, len(SENSORS), 3))
    out = []
    for i in range(n_rows):
        stamp = T0_NS + round(i * 1e9 / FS_HZ)
        for j, s in enumerate(SENSORS):
            out.append((imu_topic(s), stamp, serializers[s](stamp, accel[i, j]), accel[i, j]))
    return out, accel


def _closed(directory):
    return sorted(p for p in directory.iterdir() if p.name.startswith("busdoor_"))


def test_header_stamp_read_from_cdr(serializers):
    stamp = T0_NS + 123_456_789
    assert header_stamp_ns(serializers["left"](stamp, np.zeros(3))) == stamp


def test_split_by_duration_loses_nothing_and_every_split_opens(tmp_path, serializers):
    messages, accel = _stream(serializers, n_rows=int(5.5 * FS_HZ))
    recorder = BagRecorder(tmp_path, split_duration_s=2.0)
    for topic, stamp, data, _ in messages:
        recorder.write(topic, IMU, stamp, data)
    assert recorder.stats.splits_closed == 2  # the third is open until close()
    recorder.close()
    splits = _closed(tmp_path)
    assert [p.name[:13] for p in splits] == ["busdoor_00001", "busdoor_00002", "busdoor_00003"]
    recs = [read_recording(p) for p in splits]
    assert [r.n_samples for r in recs] == [512, 512, len(accel) - 1024]
    for s, j in zip(SENSORS, range(3), strict=True):
        got = np.concatenate([r.accel_ms2(s) for r in recs])
        np.testing.assert_array_equal(got, accel[:, j])
    time_s = np.concatenate([r.time_s for r in recs])  # float s near 1.7e9: ~0.2 us resolution
    np.testing.assert_allclose(time_s - T0_NS / 1e9, np.arange(len(accel)) / FS_HZ, atol=1e-6)
    assert not list((tmp_path / PARTIAL_DIR).iterdir())


def test_split_by_size_and_retention(tmp_path, serializers):
    messages, _ = _stream(serializers, n_rows=1200)
    size_mb = 0.15
    recorder = BagRecorder(tmp_path, split_duration_s=None, split_size_mb=size_mb, max_splits=3)
    for topic, stamp, data, _ in messages:
        recorder.write(topic, IMU, stamp, data)
    recorder.release()
    total_bytes = sum(len(m[2]) for m in messages)
    assert recorder.stats.splits_closed == int(np.ceil(total_bytes / (size_mb * 1e6)))
    splits = _closed(tmp_path)
    assert len(splits) == 3
    assert recorder.stats.splits_deleted == recorder.stats.splits_closed - 3
    assert splits == recorder.stats.closed[-3:]  # the newest are kept
    per_split = size_mb * 1e6 // len(messages[0][2])
    for path in splits[:-1]:
        assert read_recording(path).n_samples * 3 <= per_split
    # Disk budget: the oldest go until the rest fits (the newest is always kept).
    budget_mb = 1.5 * sum(f.stat().st_size for f in splits[-1].iterdir()) / 1e6
    again = BagRecorder(tmp_path, max_total_mb=budget_mb)
    assert _closed(tmp_path) == splits[-1:]
    assert again.stats.splits_deleted == 2


def test_numbering_continues_after_a_restart(tmp_path, serializers):
    messages, _ = _stream(serializers, n_rows=10)
    for _ in range(2):
        recorder = BagRecorder(tmp_path)
        for topic, stamp, data, _ in messages:
            recorder.write(topic, IMU, stamp, data)
        recorder.release()
    assert [p.name[:13] for p in _closed(tmp_path)] == ["busdoor_00001", "busdoor_00002"]


@pytest.mark.parametrize("cut", ["clean", "torn"])
def test_crash_loses_at_most_the_pending_chunk(tmp_path, serializers, cut):
    """A recorder dropped without close() (a crash): the next one salvages the flushed chunks."""
    messages, accel = _stream(serializers, n_rows=1500)  # ~1.5 MB: one 1 MiB chunk written
    recorder = BagRecorder(tmp_path, split_duration_s=None)
    for topic, stamp, data, _ in messages:
        recorder.write(topic, IMU, stamp, data)
    storage = recorder._writer.storage
    pending = sum(len(v) for v in storage.chunk.msgs.values())  # not yet in a written chunk
    flushed = len(messages) - pending
    assert 0 < pending < len(messages) and flushed > 0
    (partial,) = (tmp_path / PARTIAL_DIR).iterdir()
    (mcap,) = partial.glob("*.mcap")
    if cut == "torn":  # power lost in the middle of writing the next chunk
        with mcap.open("ab") as f:
            f.write(b"\x06" + (10**6).to_bytes(8, "little") + os.urandom(5000))
    del recorder, storage  # no close(): no summary, footer or metadata.yaml

    assert len(read_mcap_prefix(mcap)) == flushed
    again = BagRecorder(tmp_path)
    assert again.stats.salvaged_messages == flushed
    (split,) = _closed(tmp_path)
    rec = read_recording(split)
    assert rec.n_samples == flushed // 3
    for j, s in enumerate(SENSORS):
        np.testing.assert_array_equal(rec.accel_ms2(s), accel[: flushed // 3, j])


def test_parameters_checked(tmp_path):
    with pytest.raises(ParameterError, match="split_duration_s"):
        BagRecorder(tmp_path, split_duration_s=0.0)
    with pytest.raises(ParameterError, match="max_splits"):
        BagRecorder(tmp_path, max_splits=0)
    with pytest.raises(ParameterError, match="prefix"):
        BagRecorder(tmp_path, prefix="a/b")
    with pytest.raises(ParameterError, match="chunk_s"):
        BagRecorder(tmp_path, chunk_s=0.0)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_crash_anywhere_loses_at_most_chunk_s_and_the_restart_says_what(
    tmp_path, serializers, seed
):
    """Cut a stream at a random message without close(): the next start salvages all but the
    pending chunk (under chunk_s of data, far under the 1 MiB = 4 s of a size bound alone) and
    reports exactly the messages and the data span the crash lost."""
    chunk_s = 0.5
    messages, _ = _stream(serializers, n_rows=int(6 * FS_HZ), seed=seed)
    cut = int(np.random.default_rng(seed).integers(len(messages) // 4, len(messages)))
    recorder = BagRecorder(tmp_path, split_duration_s=None, chunk_s=chunk_s, fsync=False)
    for topic, stamp, data, _ in messages[:cut]:
        recorder.write(topic, IMU, stamp, data)
    _crash(recorder)
    del recorder

    again = BagRecorder(tmp_path)
    (crash,) = again.stats.crashes
    kept = _read_all(tmp_path)
    assert kept == [m[:3] for m in messages[: len(kept)]]  # a prefix of what was written
    lost_span_s = (messages[cut - 1][1] - kept[-1][1]) / 1e9
    assert 0 < lost_span_s < chunk_s
    assert crash.salvaged_messages == len(kept) == again.stats.salvaged_messages
    assert crash.lost_messages == cut - len(kept) == again.stats.crash_lost_messages
    assert crash.lost_span_s == pytest.approx(lost_span_s, abs=1e-9)


def test_a_split_without_a_complete_chunk_is_reported_not_dropped_silently(
    tmp_path, serializers
):
    messages, _ = _stream(serializers, n_rows=50)  # 0.2 s of data: no chunk reached the disk
    recorder = BagRecorder(tmp_path, split_duration_s=None, fsync=False)
    for topic, stamp, data, _ in messages:
        recorder.write(topic, IMU, stamp, data)
    _crash(recorder)
    del recorder
    again = BagRecorder(tmp_path)
    (crash,) = again.stats.crashes
    assert (crash.salvaged_messages, crash.lost_messages) == (0, len(messages))
    assert crash.lost_span_s == pytest.approx(49 / FS_HZ, abs=1e-6)
    assert not _closed(tmp_path)


def test_a_stream_that_stops_still_reaches_the_disk_within_chunk_s(
    tmp_path, serializers, monkeypatch
):
    """The wall-clock half of the bound: the node's timer calls flush_due() while no message
    comes (a silent sensor); the pending chunk is written once chunk_s has passed."""
    import busdoor_ros.core.recorder as core_recorder

    clock = [1000.0]
    monkeypatch.setattr(core_recorder.time, "monotonic", lambda: clock[0])
    messages, _ = _stream(serializers, n_rows=20)
    recorder = BagRecorder(tmp_path, split_duration_s=None, chunk_s=1.0, fsync=False)
    for topic, stamp, data, _ in messages:
        recorder.write(topic, IMU, stamp, data)
    (mcap,) = (tmp_path / PARTIAL_DIR).glob("*/*.mcap")
    clock[0] += 0.9
    recorder.flush_due()
    assert mcap.stat().st_size < 100  # at most the header: no chunk yet
    clock[0] += 0.1
    recorder.flush_due()
    assert len(read_mcap_prefix(mcap)) == len(messages)
    recorder.release()


@pytest.mark.parametrize("t0_ns", [0, T0_NS])
def test_split_names_carry_the_wall_clock_and_the_stamps_the_data(tmp_path, serializers, t0_ns):
    import time

    messages, _ = _stream(serializers, n_rows=10)
    before = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    recorder = BagRecorder(tmp_path)
    for topic, stamp, data, _ in messages:
        recorder.write(topic, IMU, stamp - T0_NS + t0_ns, data)
    recorder.release()
    after = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    (split,) = _closed(tmp_path)
    assert before <= split.name.rsplit("_", 1)[1] <= after  # not 19700101T000000Z
    assert _read_all(tmp_path)[0][1] == t0_ns


# ------------------------------------------------------------ graph: replay -> recorder -> replay


def test_recorder_node_records_a_replay_and_each_split_replays(ros_graph, tmp_path):
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import Imu

    from busdoor_ros.nodes.common import ns_from_time
    from busdoor_ros.nodes.recorder_node import RecorderNode
    from busdoor_ros.nodes.replay_node import ReplayNode

    rng = np.random.default_rng(3)
    n = int(3 * FS_HZ)
    rec = Recording(np.arange(n) / FS_HZ + 100.0,
                    {s: np.round(rng.normal(0, 0.2, (n, 3)), 6) for s in SENSORS}, "g")  # fmt: skip
    csv = tmp_path / "in.csv"
    write_csv(rec, csv)
    bags = tmp_path / "bags"
    recorder = ros_graph.add(RecorderNode(context=ros_graph.context, parameter_overrides=[
        Parameter("directory", value=str(bags)), Parameter("split_duration_s", value=1.2),
        Parameter("reliable", value=True)]))  # fmt: skip
    replay = ros_graph.add(ReplayNode(context=ros_graph.context, parameter_overrides=[
        Parameter("recording", value=str(csv)), Parameter("rate_factor", value=0.0)]))  # fmt: skip
    assert ros_graph.spin_until(lambda: replay.done, 30.0)
    assert ros_graph.spin_until(lambda: recorder.recorder.stats.messages == 3 * n, 10.0)
    recorder.close()
    splits = _closed(bags)
    assert len(splits) == 3  # 1.2 + 1.2 + 0.6 s
    for split in splits:  # what ros2 bag play needs to offer the topics again
        info = yaml.safe_load((split / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert info["ros_distro"] == "jazzy"
        for topic in info["topics_with_message_count"]:
            (offered,) = topic["topic_metadata"]["offered_qos_profiles"]  # one publisher: replay
            assert offered["reliability"] == "reliable"  # replay_node's REPLAY_QOS
    recs = [read_recording(p) for p in splits]
    for s in SENSORS:
        got = np.concatenate([r.accel_ms2(s) for r in recs])
        np.testing.assert_array_equal(got, rec.accel_ms2(s))

    # A closed split replays with replay_node, every sample.
    class Listener(Node):
        def __init__(self, **kwargs):
            super().__init__("listener", **kwargs)
            self.stamps = []
            self.create_subscription(Imu, imu_topic("left"), self._on, 10)

        def _on(self, msg):
            self.stamps.append(ns_from_time(msg.header.stamp))

    ros_graph.executor.remove_node(replay)
    replay.destroy_node()
    listener = ros_graph.add(Listener(context=ros_graph.context))
    again = ros_graph.add(ReplayNode(context=ros_graph.context, parameter_overrides=[
        Parameter("recording", value=str(splits[1])), Parameter("rate_factor", value=0.0),
        Parameter("sensors", value=["left"])]))  # fmt: skip
    assert ros_graph.spin_until(lambda: again.done, 20.0)
    assert ros_graph.spin_until(lambda: len(listener.stamps) == recs[1].n_samples, 5.0)
    np.testing.assert_array_equal(np.array(listener.stamps) / 1e9, recs[1].time_s)


# SIGINT takes the same path as SIGTERM (rclpy's handler); every executor the graph offers
@pytest.mark.parametrize(("sig", "executor"), [("SIGTERM", "events"),
                                               ("SIGTERM", "single_threaded"),
                                               ("SIGINT", "multi_threaded")])
def test_graph_process_flushes_the_recorder_on_a_signal(ros_graph, tmp_path, sig, executor):
    """`graph` as systemd runs it: stopped by a signal, the open split is closed, nothing lost."""
    import signal
    import subprocess
    import sys

    n = int(2 * FS_HZ)
    rec = Recording(np.arange(n) / FS_HZ, {s: np.full((n, 3), 0.01) for s in SENSORS}, "g")
    write_csv(rec, tmp_path / "in.csv")
    bags = tmp_path / "bags"
    config = tmp_path / "graph.yaml"
    config.write_text(f"""
busdoor_graph:
  ros__parameters: {{source: replay, nodes: [recorder_node], executor: {executor}, threads: 2}}
/**/replay_node:
  ros__parameters: {{recording: "{tmp_path / "in.csv"}", rate_factor: 4.0}}
/**/recorder_node:
  ros__parameters: {{directory: "{bags}", split_duration_s: 3600.0, reliable: true,
                     diagnostics_period_s: 0.1}}
""")
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node

    taken = []  # the recorder's message count, from its /diagnostics

    def on_diagnostics(array) -> None:
        taken.extend(int(kv.value) for st in array.status if st.name.endswith("recorder_node: bags")
                     for kv in st.values if kv.key == "messages")

    watcher = ros_graph.add(Node("flush_watcher", context=ros_graph.context))
    watcher.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 100)
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    command = [sys.executable, "-m", "busdoor_ros.graph", "--config", str(config)]
    proc = subprocess.Popen(
        command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True
    )
    try:
        # the signal comes once every message reached the recorder (on a loaded machine the
        # last ones can take seconds): what is tested is the flush, not the delivery time
        assert ros_graph.spin_until(lambda: taken and taken[-1] == 3 * n, timeout_s=60), taken[-3:]
        assert list((bags / PARTIAL_DIR).iterdir())  # a split is open
        proc.send_signal(getattr(signal, sig))
        assert proc.wait(timeout=15) == 0
    finally:
        proc.kill()
    (split,) = _closed(bags)
    assert read_recording(split).n_samples == n
    assert not list((bags / PARTIAL_DIR).iterdir())


# ------------------------------------------------------------ faults: crash, second recorder,
# look-alikes, disk full


def _read_all(directory) -> list:
    """(topic, stamp, data) of every message in every closed split of `directory`."""
    from rosbags.rosbag2 import Reader

    out = []
    for split in _closed(directory):
        with Reader(split) as reader:
            out += [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    return out


def _crash(recorder) -> None:
    """What kill -9 leaves: the open split in .partial/, no close, the lock gone with the pid."""
    recorder._lock.close()


@pytest.mark.parametrize("stamps", ["keep", "now"])
def test_starts_after_a_crash_keep_every_split_with_its_own_index(tmp_path, serializers, stamps):
    messages, _ = _stream(serializers, n_rows=1500)  # one 1 MiB chunk reaches the disk
    written = []
    for start in range(3):
        recorder = BagRecorder(tmp_path, split_duration_s=None, max_splits=10)
        shift = 0 if stamps == "keep" else start * 10**9  # 'now' stamps: later each start
        batch = [(t, s + shift, d) for t, s, d, _ in messages]
        for topic, stamp, data in batch:
            recorder.write(topic, IMU, stamp, data)
        if start == 0:
            pending = sum(len(v) for v in recorder._writer.storage.chunk.msgs.values())
            written += batch[: len(batch) - pending]  # what the crash leaves on disk
            _crash(recorder)
            del recorder
        else:
            recorder.release()  # a clean stop works after a crash
            written += batch
    indices = [int(p.name.split("_")[1]) for p in _closed(tmp_path)]
    assert len(indices) == 3 == len(set(indices))
    assert sorted(_read_all(tmp_path)) == sorted(written)  # every split kept, nothing twice


def test_a_second_recorder_in_the_same_folder_is_refused(tmp_path, serializers):
    messages, _ = _stream(serializers, n_rows=600)
    first = BagRecorder(tmp_path, split_duration_s=None)
    for topic, stamp, data, _ in messages[:900]:
        first.write(topic, IMU, stamp, data)
    with pytest.raises(ParameterError, match=rf"{tmp_path}.*in use by another recorder"):
        BagRecorder(tmp_path, split_duration_s=None)
    for topic, stamp, data, _ in messages[900:]:
        first.write(topic, IMU, stamp, data)
    first.release()
    assert len(_read_all(tmp_path)) == len(messages)  # the first one's split is whole
    BagRecorder(tmp_path).release()  # free again once the first is done


def test_retention_and_salvage_touch_only_what_the_recorder_wrote(tmp_path, serializers):
    from busdoor_ros.core.bags import write_bag

    n = 64
    rec = Recording(np.arange(n) / FS_HZ, {s: np.zeros((n, 3)) for s in SENSORS}, "g")
    look_alike = tmp_path / "busdoor_00003_20260101T000000Z"  # a bag someone copied in
    write_bag(rec, look_alike)
    foreign = tmp_path / PARTIAL_DIR / "notes"
    foreign.mkdir(parents=True)
    (foreign / "keep.txt").write_text("mine")
    (tmp_path / PARTIAL_DIR / "readme.txt").write_text("mine too")
    messages, _ = _stream(serializers, n_rows=int(6 * FS_HZ))
    recorder = BagRecorder(tmp_path, split_duration_s=1.0, max_splits=1)
    for topic, stamp, data, _ in messages:
        recorder.write(topic, IMU, stamp, data)
    recorder.release()
    assert recorder.stats.splits_deleted == 5
    assert read_recording(look_alike).n_samples == n
    assert (foreign / "keep.txt").read_text() == "mine"
    assert (tmp_path / PARTIAL_DIR / "readme.txt").exists()
    own = [p for p in _closed(tmp_path) if p != look_alike]
    assert len(own) == 1 and int(own[0].name.split("_")[1]) > 3  # numbered past the look-alike


class _Quota:
    """A disk of `limit` bytes under `root`: writes through Path.open fail with ENOSPC beyond it
    (rosbags opens its files with Path.open). Deleting files frees space, as on a real disk."""

    def __init__(self, monkeypatch, root, limit: int) -> None:
        import errno
        import pathlib

        self.root, self.limit = str(root), limit
        real_open = pathlib.Path.open
        quota = self

        class File:
            def __init__(self, handle):
                self._handle = handle

            def write(self, data):
                if quota.used() + len(data) > quota.limit:
                    raise OSError(errno.ENOSPC, "No space left on device")
                return self._handle.write(data)

            def __getattr__(self, name):
                return getattr(self._handle, name)

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                self._handle.close()

        def open_(path, mode="r", *args, **kwargs):
            handle = real_open(path, mode, *args, **kwargs)
            inside = str(path).startswith(quota.root)
            return File(handle) if inside and any(c in mode for c in "wax+") else handle

        monkeypatch.setattr(pathlib.Path, "open", open_)

    def used(self) -> int:
        return sum(os.path.getsize(os.path.join(d, f))
                   for d, _, files in os.walk(self.root) for f in files)  # fmt: skip


def test_disk_full_frees_space_by_retention_and_counts_every_lost_message(
    tmp_path, serializers, monkeypatch
):
    messages, _ = _stream(serializers, n_rows=int(40 * FS_HZ))  # ~40 s, ~12 MB of messages
    quota = _Quota(monkeypatch, tmp_path, limit=1_000_000)
    recorder = BagRecorder(tmp_path, split_duration_s=4.0, max_total_mb=100.0, fsync=False)
    for topic, stamp, data, _ in messages:
        recorder.write(topic, IMU, stamp, data)  # never raises
    recorder.release()
    stats = recorder.stats
    assert stats.disk_full_events >= 1 and stats.lost_messages > 0
    assert stats.splits_deleted >= 1  # retention made room, recording went on
    assert quota.used() <= quota.limit
    kept = _read_all(tmp_path)
    assert kept[-1][1] > messages[-int(5 * FS_HZ) * 3][1]  # recording in the last 5 s
    # After the disk is freed a restart salvages what was abandoned; the counts add up.
    quota.limit = 10**9
    again = BagRecorder(tmp_path, fsync=False)
    again.release()
    on_disk = _read_all(tmp_path)
    assert set(on_disk) <= {(t, s, d) for t, s, d, _ in messages}  # nothing not written
    assert len(on_disk) == len(set(on_disk))
    deleted = stats.deleted_messages + again.stats.deleted_messages
    assert stats.messages == len(messages) == len(on_disk) + stats.lost_messages + deleted


def test_disk_full_at_start_does_not_refuse_to_start(tmp_path, serializers, monkeypatch):
    messages, _ = _stream(serializers, n_rows=1500)
    recorder = BagRecorder(tmp_path, split_duration_s=None)
    for topic, stamp, data, _ in messages:
        recorder.write(topic, IMU, stamp, data)
    _crash(recorder)
    del recorder
    quota = _Quota(monkeypatch, tmp_path, limit=0)
    quota.limit = quota.used()  # not one byte free: salvage cannot write its copy
    again = BagRecorder(tmp_path, fsync=False)
    assert again.stats.unsalvaged_splits == 1
    again.write(*messages[0][:1], IMU, *messages[0][1:3])  # counted, not raised
    assert again.stats.lost_messages == 1
    again.release()
    assert list((tmp_path / PARTIAL_DIR).iterdir())  # kept for a later start
    quota.limit = 10**9
    BagRecorder(tmp_path).release()
    assert len(_read_all(tmp_path)) > 0


def test_graph_killed_with_sigkill_then_started_twice_keeps_every_split(tmp_path):
    """The service after a power cut: kill -9 of `graph`, two more starts with the same
    replayed stamps (`stamps: keep`, the split names collide): every start exits 0 and every
    split, salvaged or not, reads back."""
    import signal
    import subprocess
    import sys
    import time

    from busdoor_ros.core.recorder import LOCK_FILE

    n = int(4 * FS_HZ)
    rng = np.random.default_rng(9)
    rec = Recording(np.arange(n) / FS_HZ + 1000.0,
                    {s: np.round(rng.normal(0, 0.2, (n, 3)), 6) for s in SENSORS}, "g")  # fmt: skip
    write_csv(rec, tmp_path / "in.csv")
    bags = tmp_path / "bags"
    config = tmp_path / "graph.yaml"
    config.write_text(f"""
busdoor_graph:
  ros__parameters: {{source: replay, nodes: [recorder_node], exit_when_done: true}}
/**/replay_node:
  ros__parameters: {{recording: "{tmp_path / "in.csv"}", rate_factor: 2.0, stamps: keep}}
/**/recorder_node:
  ros__parameters: {{directory: "{bags}", split_duration_s: 0.5, reliable: true}}
""")
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    command = [sys.executable, "-m", "busdoor_ros.graph", "--config", str(config)]
    codes = []
    for start in range(3):
        proc = subprocess.Popen(command, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)  # fmt: skip
        try:
            if start == 0:
                deadline = time.monotonic() + 30
                while time.monotonic() < deadline and len(_closed(bags) if bags.exists()
                                                          else []) < 2:  # fmt: skip
                    time.sleep(0.05)
                time.sleep(0.1)  # splits closed, one open
                proc.send_signal(signal.SIGKILL)
                proc.wait(timeout=10)
                assert list((bags / PARTIAL_DIR).iterdir())  # the open split a crash leaves
            else:
                out, _ = proc.communicate(timeout=60)
                codes.append(proc.returncode)
                assert proc.returncode == 0, out[-3000:]
                crashes = [line for line in out.splitlines() if "left open by a crash" in line]
                assert len(crashes) == (start == 1), out[-3000:]  # the restart says what it cost
                for line in crashes:  # the default chunk_s (1 s) bounds it
                    assert float(line.split(" messages, ")[-1].split(" s of data")[0]) < 1.0
        finally:
            proc.kill()
    assert codes == [0, 0]
    splits = _closed(bags)
    indices = [int(p.name.split("_")[1]) for p in splits]
    assert len(indices) == len(set(indices))
    per_run = 3 * n
    total = sum(read_recording(p).n_samples for p in splits) * 3
    assert 2 * per_run < total <= 3 * per_run  # both clean runs whole, plus what run 1 kept
    assert (bags / LOCK_FILE).exists() and not list((bags / PARTIAL_DIR).iterdir())
