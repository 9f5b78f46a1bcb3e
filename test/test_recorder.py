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
    recorder.close()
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
        recorder.close()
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
                                               ("SIGINT", "multi_threaded")])  # fmt: skip
def test_graph_process_flushes_the_recorder_on_a_signal(tmp_path, sig, executor):
    """`graph` as systemd runs it: stopped by a signal, the open split is closed, nothing lost."""
    import signal
    import subprocess
    import sys
    import time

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
  ros__parameters: {{directory: "{bags}", split_duration_s: 3600.0, reliable: true}}
""")
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    command = [sys.executable, "-m", "busdoor_ros.graph", "--config", str(config)]
    proc = subprocess.Popen(
        command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and "done; published" not in proc.stdout.readline():
            pass
        time.sleep(0.5)  # the last messages reach the recorder
        assert list((bags / PARTIAL_DIR).iterdir())  # a split is open
        proc.send_signal(getattr(signal, sig))
        assert proc.wait(timeout=15) == 0
    finally:
        proc.kill()
    (split,) = _closed(bags)
    assert read_recording(split).n_samples == n
    assert not list((bags / PARTIAL_DIR).iterdir())
