"""Bags: exact CSV <-> bag round trips, the Imu contract inside the bag, ROS 1, damaged bags."""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore
from scipy.signal import welch

from busdoor_ros.cli import main as busdoor
from busdoor_ros.core.bags import (
    IMU_MSGTYPE,
    read_bag,
    read_recording,
    sensor_from_topic,
    write_bag,
)
from busdoor_ros.core.bags import bundled_sample as find_sample
from busdoor_ros.core.errors import BagError, RecordingError
from busdoor_ros.core.recording import G_MS2, Recording, read_csv, stamps_ns

# thesis layout, no header, in g, a few decimals as a logger writes them
THESIS_CSV = "\n".join(
    f"{i / 256:.8f}," + ",".join(f"{v:.4f}" for v in row)
    for i, row in enumerate(
        np.random.default_rng(3).normal(0, 0.05, (64, 9)) + [0, 0, 1, 0, 0, 1, 0, 0, 1]
    )
) + "\n"


def small_recording(n: int = 40) -> Recording:
    rng = np.random.default_rng(11)
    accel = {s: rng.normal(0, 0.3, (n, 3)) + [0, 0, G_MS2] for s in ("portal", "left", "right")}
    return Recording(np.arange(n) / 256 + 5.0, accel, "m/s^2", "test")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_thesis_csv_bag_csv_round_trip_is_exact(tmp_path, storage):
    src = tmp_path / "thesis.csv"
    src.write_text(THESIS_CSV)
    bag, out = tmp_path / "bag", tmp_path / "back.csv"
    assert busdoor(["csv2bag", str(src), str(bag), "--storage", storage]) == 0
    assert busdoor(["bag2csv", str(bag), str(out)]) == 0
    original, back = read_csv(src), read_csv(out)
    assert back.units == "g" and back.sensors == original.sensors
    np.testing.assert_array_equal(back.time_s, original.time_s)
    for s in original.sensors:
        np.testing.assert_array_equal(back.accel[s], original.accel[s])  # the CSV's own floats
    # the decimals come back as written: no 0.012300000000000002
    assert back.accel["left"][0, 1] == float(THESIS_CSV.split(",")[5])


def test_bundled_bag_gives_back_the_bundled_csv_byte_for_byte(tmp_path, bundled_sample):
    out = tmp_path / "sample.csv"
    assert busdoor(["bag2csv", str(bundled_sample.bag), str(out)]) == 0
    assert out.read_bytes() == bundled_sample.csv.read_bytes()


def test_bag_holds_the_imu_contract(tmp_path):
    rec = small_recording()
    write_bag(rec, tmp_path / "bag")
    seen = {}
    with AnyReader([tmp_path / "bag"]) as reader:
        for conn, log_ns, raw in reader.messages():
            assert conn.msgtype == IMU_MSGTYPE
            msg = reader.deserialize(raw, conn.msgtype)
            stamp_ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            assert stamp_ns == log_ns  # log time is the data's own time
            assert msg.orientation_covariance[0] == -1
            assert msg.angular_velocity_covariance[0] == -1
            a = msg.linear_acceleration
            seen.setdefault(conn.topic, []).append((stamp_ns, msg.header.frame_id, a.x, a.y, a.z))
    assert sorted(seen) == sorted(f"/busdoor/{s}/imu" for s in rec.sensors)
    for s in rec.sensors:
        rows = seen[f"/busdoor/{s}/imu"]
        assert {r[1] for r in rows} == {f"busdoor_{s}"}
        assert [r[0] for r in rows] == stamps_ns(rec.time_s).tolist()
        np.testing.assert_array_equal(np.array([r[2:] for r in rows]), rec.accel[s])


def test_bare_storage_files_read_too(tmp_path):
    rec = small_recording()
    for storage, suffix in (("mcap", ".mcap"), ("sqlite3", ".db3")):
        write_bag(rec, tmp_path / storage, storage=storage)
        bare = next((tmp_path / storage).glob(f"*{suffix}"))
        back = read_recording(bare)
        np.testing.assert_array_equal(back.accel["right"], rec.accel["right"])


def test_ros1_bag_reads(tmp_path):
    rec = small_recording()
    store = get_typestore(Stores.ROS1_NOETIC)
    Imu, Header, Time = (store.types[t] for t in (
        IMU_MSGTYPE, "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    Quaternion, Vector3 = store.types["geometry_msgs/msg/Quaternion"], store.types[
        "geometry_msgs/msg/Vector3"]
    path = tmp_path / "old.bag"
    absent = np.array([-1.0] + [0.0] * 8)
    with Writer1(path) as writer:
        conns = {s: writer.add_connection(f"/busdoor/{s}/imu", IMU_MSGTYPE, typestore=store)
                 for s in rec.sensors}
        for i, ns in enumerate(stamps_ns(rec.time_s).tolist()):
            for s in rec.sensors:
                x, y, z = rec.accel[s][i]
                msg = Imu(
                    header=Header(seq=i, stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9),
                                  frame_id=f"busdoor_{s}"),
                    orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
                    orientation_covariance=absent,
                    angular_velocity=Vector3(x=0.0, y=0.0, z=0.0),
                    angular_velocity_covariance=absent,
                    linear_acceleration=Vector3(x=x, y=y, z=z),
                    linear_acceleration_covariance=np.zeros(9),
                )
                writer.write(conns[s], ns, store.serialize_ros1(msg, IMU_MSGTYPE))
    back = read_recording(path)
    assert back.units == "m/s^2" and back.sensors == rec.sensors
    np.testing.assert_array_equal(back.time_s, rec.time_s)
    for s in rec.sensors:
        np.testing.assert_array_equal(back.accel[s], rec.accel[s])


def _write_raw(path, messages, msgtype=IMU_MSGTYPE):
    """messages: (topic, stamp_ns, (x, y, z)) in write order; a minimal hand-made rosbag2."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = store.types
    with Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for topic, ns, accel in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            if msgtype == IMU_MSGTYPE:
                msg = types[IMU_MSGTYPE](
                    header=types["std_msgs/msg/Header"](
                        stamp=types["builtin_interfaces/msg/Time"](
                            sec=ns // 10**9, nanosec=ns % 10**9), frame_id="f"),
                    orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                    orientation_covariance=np.zeros(9),
                    angular_velocity=types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                    angular_velocity_covariance=np.zeros(9),
                    linear_acceleration=types["geometry_msgs/msg/Vector3"](
                        x=accel[0], y=accel[1], z=accel[2]),
                    linear_acceleration_covariance=np.zeros(9),
                )
            else:
                msg = types[msgtype](data="hello")
            writer.write(conns[topic], ns, store.serialize_cdr(msg, msgtype))


def test_unaligned_and_duplicated_messages_are_dropped_and_counted(tmp_path):
    step = 10_000_000
    msgs = []
    for i in range(6):
        msgs.append(("/busdoor/left/imu", i * step, (i, 0.0, 9.8)))
        if i != 3:  # right misses sample 3
            msgs.append(("/busdoor/right/imu", i * step, (-i, 0.0, 9.8)))
    msgs.append(("/busdoor/left/imu", 2 * step, (99.0, 0.0, 9.8)))  # a duplicate stamp
    msgs.append(("/imu/data", 0, (0.0, 0.0, 0.0)))  # a foreign topic, only one stamp shared
    _write_raw(tmp_path / "bag", msgs[:-1])
    rec = read_bag(tmp_path / "bag")
    assert rec.sensors == ("left", "right")
    np.testing.assert_array_equal(rec.time_s, np.arange(6) * step / 1e9)
    np.testing.assert_array_equal(rec.accel["left"][:, 0], [0, 1, 2, 3, 4, 5])  # first of a dup
    # right's one dropped sample is bridged by the cubic on its own stamps (a line stays one)
    np.testing.assert_allclose(rec.accel["right"][:, 0], [0, -1, -2, -3, -4, -5], atol=1e-12)
    assert rec.skipped_rows == {
        "duplicated stamp (left)": 1,
        "samples right dropped (counted; single ones bridged by the cubic)": 1,
    }
    assert rec.alignment["right"]["gaps"] == 1 and rec.alignment["right"]["missing"] == 1
    _write_raw(tmp_path / "foreign", msgs)
    with pytest.raises(BagError, match=r"topic /imu/data: sensor imu_data: 1 sample\(s\), need 2"):
        read_bag(tmp_path / "foreign")


def test_sensor_names_come_from_topics():
    assert sensor_from_topic("/busdoor/portal/imu") == "portal"
    assert sensor_from_topic("/busdoor/model/left/imu") == "model_left"
    assert sensor_from_topic("/imu/data") == "imu_data"


def test_bag_without_imu_topic(tmp_path):
    _write_raw(tmp_path / "bag", [("/chatter", 0, None)], msgtype="std_msgs/msg/String")
    with pytest.raises(BagError, match=r"bag: no sensor_msgs/msg/Imu topic.*/chatter"):
        read_bag(tmp_path / "bag")


@pytest.mark.parametrize(("storage", "suffix"), [("mcap", ".mcap"), ("sqlite3", ".db3")])
@pytest.mark.parametrize("damage", ["truncate", "scribble"])
def test_damaged_bags_raise_bag_error_naming_the_file(tmp_path, storage, suffix, damage):
    bag = tmp_path / "bag"
    write_bag(small_recording(400), bag, storage=storage)
    data_file = next(bag.glob(f"*{suffix}"))
    data = bytearray(data_file.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    else:
        middle = len(data) // 2
        data[middle:middle + 64] = b"\xa5" * 64
    data_file.write_bytes(bytes(data))
    with pytest.raises(BagError, match=str(bag)):
        read_bag(bag)


def test_metadata_claiming_more_messages_is_truncation(tmp_path):
    bag = tmp_path / "bag"
    write_bag(small_recording(), bag)
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace("message_count: 40", "message_count: 41", 1))
    with pytest.raises(BagError, match="truncated"):
        read_bag(bag)


def test_cli_errors_are_one_line_exit_2(tmp_path, capsys):
    src = tmp_path / "thesis.csv"
    src.write_text(THESIS_CSV)
    assert busdoor(["csv2bag", str(src), str(tmp_path / "bag")]) == 0
    capsys.readouterr()
    assert busdoor(["csv2bag", str(src), str(tmp_path / "bag")]) == 2  # no overwriting
    assert busdoor(["bag2csv", str(src), str(tmp_path / "x.csv")]) == 2  # a CSV is not a bag
    assert busdoor(["bag2csv", str(tmp_path / "nothing"), str(tmp_path / "x.csv")]) == 2
    not_a_bag = tmp_path / "empty_dir"
    not_a_bag.mkdir()
    assert busdoor(["bag2csv", str(not_a_bag), str(tmp_path / "x.csv")]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 4
    assert all(line.startswith("busdoor ") and str(tmp_path) in line for line in lines)


def test_lenient_csv2bag_reports_skipped_rows(tmp_path, capsys):
    src = tmp_path / "thesis.csv"
    rows = THESIS_CSV.splitlines()
    rows[5] = rows[5].replace(rows[5].split(",")[3], "oops")
    rows[9] = rows[8]  # duplicated stamp
    src.write_text("\n".join(rows) + "\n")
    assert busdoor(["csv2bag", str(src), str(tmp_path / "strict")]) == 2
    assert busdoor(["csv2bag", str(src), str(tmp_path / "bag"), "--lenient"]) == 0
    err = capsys.readouterr().err
    assert "skipped 1 row(s): non-numeric" in err
    assert "skipped 1 row(s): duplicated stamp" in err
    assert read_bag(tmp_path / "bag").n_samples == len(rows) - 2


def test_read_recording_dispatches_and_keeps_units_explicit(tmp_path, bundled_sample):
    assert read_recording(bundled_sample.csv).units == "g"
    write_bag(small_recording(), tmp_path / "bag")
    assert read_recording(tmp_path / "bag").units == "m/s^2"
    assert read_recording(tmp_path / "bag", units="m/s^2").units == "m/s^2"
    with pytest.raises(RecordingError, match="m/s\\^2 by definition"):
        read_recording(bundled_sample.bag, units="g")


def test_bundled_sample_is_found_small_and_shows_the_thesis_peaks(bundled_sample):
    # the locator the node and the demo use finds the same files as the fixture
    assert find_sample("bag") == bundled_sample.bag and find_sample("csv") == bundled_sample.csv
    size = bundled_sample.csv.stat().st_size + sum(
        p.stat().st_size for p in bundled_sample.bag.iterdir()
    )
    assert size <= 5_000_000
    truth = json.loads((bundled_sample.csv.parent / "sample_truth.json").read_text())
    rec = read_csv(bundled_sample.csv)
    assert rec.fs_hz == 256.0 and rec.sensors == ("portal", "left", "right")
    for leaf in ("left", "right"):
        y = rec.axis_ms2(leaf, "y")
        f, psd = welch(y - y.mean(), fs=rec.fs_hz, nperseg=2048)  # 0.125 Hz bins
        low, high = (f > 0.5) & (f < 5.0), (f > 5.0) & (f < 30.0)
        low_peak_hz, high_peak_hz = f[low][np.argmax(psd[low])], f[high][np.argmax(psd[high])]
        # like the thesis' Figure 3.2: the bus bounce near 1.7 Hz, the door near 10.44 Hz
        assert 1.4 <= low_peak_hz <= 2.0
        assert abs(low_peak_hz - truth["excitation_hz"]) <= 0.25
        assert 9.5 <= high_peak_hz <= 11.0
        # a peak of a noisy spectrum, pulled down by the excitation falling off above 2 Hz
        assert abs(high_peak_hz - truth["f0_hz"][leaf]) <= 0.5


def test_write_bag_refuses_bad_input(tmp_path):
    with pytest.raises(BagError, match="storage"):
        write_bag(small_recording(), tmp_path / "a", storage="rosbag1")
    early = Recording(np.array([-1.0, 0.0]), {"left": np.zeros((2, 3))}, "g")
    with pytest.raises(BagError, match=">= 0"):
        write_bag(early, tmp_path / "b")


# ---------------------------------------------------------------- metadata, start time


def _bag_info(bag) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def test_bag_metadata_names_jazzy_and_the_offered_qos(tmp_path):
    write_bag(small_recording(), tmp_path / "bag")
    info = _bag_info(tmp_path / "bag")
    assert info["ros_distro"] == "jazzy"
    for topic in info["topics_with_message_count"]:
        (qos,) = topic["topic_metadata"]["offered_qos_profiles"]
        assert (qos["reliability"], qos["history"], qos["depth"]) == ("reliable", "keep_last",
                                                                        10000)
    with AnyReader([tmp_path / "bag"]) as reader:  # and rosbags reads the profiles back
        for conn in reader.connections:
            (qos,) = conn.ext.offered_qos_profiles
            assert qos.reliability.name == "RELIABLE"


def test_csv2bag_starts_at_the_csv_modification_time_and_round_trips(tmp_path):
    src = tmp_path / "thesis.csv"
    src.write_text(THESIS_CSV)
    mtime_s = 1_772_366_400  # 2026-03-01T12:00:00Z
    os.utime(src, (mtime_s, mtime_s))
    assert busdoor(["csv2bag", str(src), str(tmp_path / "bag")]) == 0
    info = _bag_info(tmp_path / "bag")
    assert info["starting_time"]["nanoseconds_since_epoch"] == mtime_s * 10**9
    back = tmp_path / "back.csv"
    assert busdoor(["bag2csv", str(tmp_path / "bag"), str(back)]) == 0
    np.testing.assert_array_equal(read_csv(back).time_s, read_csv(src).time_s)  # exact


@pytest.mark.parametrize(("option", "start_ns"), [
    ("2025-01-02T03:04:05Z", 1_735_787_045 * 10**9),
    ("2025-01-02T03:04:05", 1_735_787_045 * 10**9),  # no zone: UTC
    ("1735787045.5", 1_735_787_045_500_000_000),
    ("keep", None),  # the CSV's own time
])
def test_csv2bag_start_time_option(tmp_path, option, start_ns):
    src = tmp_path / "thesis.csv"
    src.write_text(THESIS_CSV)
    assert busdoor(["csv2bag", str(src), str(tmp_path / "bag"), "--start-time", option]) == 0
    first_ns = stamps_ns(read_csv(src).time_s[:1])[0]
    expected = first_ns if start_ns is None else start_ns
    assert _bag_info(tmp_path / "bag")["starting_time"]["nanoseconds_since_epoch"] == expected


def test_csv2bag_start_time_now_and_a_bad_value(tmp_path):
    src = tmp_path / "thesis.csv"
    src.write_text(THESIS_CSV)
    before = time.time_ns()
    assert busdoor(["csv2bag", str(src), str(tmp_path / "bag"), "--start-time", "now"]) == 0
    start = _bag_info(tmp_path / "bag")["starting_time"]["nanoseconds_since_epoch"]
    assert before <= start <= time.time_ns()
    assert busdoor(["csv2bag", str(src), str(tmp_path / "b2"), "--start-time", "soon"]) == 2
