"""Bags of sensor_msgs/msg/Imu <-> Recording, through rosbags (no ROS install needed).

Written: rosbag2 (format 9, as ROS 2 Jazzy writes it) in mcap (zstd chunks) or sqlite3, one
topic /busdoor/<sensor>/imu per sensor, m/s^2, header stamp = log time = the recording's time.
Read: rosbag2 directories, bare .mcap / .db3 files and ROS 1 .bag files. Every Imu topic
becomes a sensor (or the topics a topic map names); topics with their own clocks are put on one
time grid by core.align, and what cannot be aligned is counted in Recording.skipped_rows.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import numpy as np

from busdoor_ros.core.bag_meta import REPLAY_QOS, TIME_ORIGIN_KEY, rosbags_qos, stamp_distro
from busdoor_ros.core.errors import BagError, RecordingError
from busdoor_ros.core.imu_cdr import stamp_accel
from busdoor_ros.core.outputs import atomic_output
from busdoor_ros.core.recording import SENSORS, Recording, stamps_ns

# read_recording: for the callers that import it from bags
from busdoor_ros.core.sources import SensorSamples, assemble, read_recording  # noqa: F401

IMU_MSGTYPE = "sensor_msgs/msg/Imu"
STORAGES = ("mcap", "sqlite3")
BAG_SUFFIXES = (".mcap", ".db3", ".bag")  # bare rosbag2 storage files and ROS 1 bags
_ROSBAG2_VERSION = 9  # the rosbag2 metadata version ROS 2 Jazzy writes
_TOPIC = re.compile(r"/busdoor/(.+)/imu")


# Topic and frame names, as in nodes/common.py (core must not import rclpy, so they live here too).
def imu_topic(sensor: str) -> str:
    return f"/busdoor/{sensor}/imu"


def frame_id(sensor: str) -> str:
    return f"busdoor_{sensor}"


def sensor_from_topic(topic: str) -> str:
    """'/busdoor/left/imu' -> 'left'; any other topic -> its name with '/' as '_'."""
    match = _TOPIC.fullmatch(topic)
    name = match.group(1) if match else topic.strip("/")
    return name.replace("/", "_") or "imu"


_SAMPLES = {"bag": "sample_mcap", "csv": "sample.csv"}


def bundled_sample(kind: str = "bag") -> Path:
    """The bundled sample ('bag' or 'csv'): in the source tree, else in share/busdoor_ros/bags
    of the install prefix (pip: sys.prefix; colcon: the package's prefix or AMENT_PREFIX_PATH)."""
    name = _SAMPLES[kind]
    here = Path(__file__).resolve()
    share = Path("share") / "busdoor_ros" / "bags" / name
    prefixes = [Path(sys.prefix), *(Path(p) for p in here.parents[3:6])]
    prefixes += [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    candidates = [here.parents[2] / "bags" / name] + [prefix / share for prefix in prefixes]
    for candidate in candidates:
        if candidate.exists():
            return candidate
    looked = [str(c) for c in candidates]
    raise RecordingError(f"bundled sample {name} not found; looked in {looked}")


def is_bag_path(path: str | Path) -> bool:
    """A rosbag2 directory, a bare .mcap/.db3 storage file or a ROS 1 .bag."""
    path = Path(path)
    return path.suffix.lower() in BAG_SUFFIXES or is_bag_dir(path)


def is_bag_dir(path: str | Path) -> bool:
    """A rosbag2 directory: metadata.yaml or storage files in it (a crashed recorder's bag
    keeps its .mcap splits)."""
    path = Path(path)
    return path.is_dir() and ((path / "metadata.yaml").exists() or any(
        p.suffix.lower() in BAG_SUFFIXES for p in path.iterdir()))


def is_sensor_folder(path: str | Path) -> bool:
    """A folder of one file per sensor, each named after its sensor (portal.csv, left.csv)."""
    path = Path(path)
    return path.is_dir() and not is_bag_dir(path) and any(
        p.is_file() and p.stem in SENSORS for p in path.iterdir())


def find_recordings(folder: str | Path) -> list[Path]:
    """The recordings in a fleet folder (not itself a rosbag2 directory): CSV files, bag files,
    rosbag2 directories and folders of per-sensor files directly inside it, sorted by name."""
    folder = Path(folder)
    if not folder.is_dir() or (folder / "metadata.yaml").exists():
        raise RecordingError(f"{folder}: not a folder of recordings")
    found = [
        p
        for p in sorted(folder.iterdir())
        if (p.is_dir() and ((p / "metadata.yaml").exists() or is_sensor_folder(p)))
        or (p.is_file() and (p.suffix.lower() == ".csv" or p.suffix.lower() in BAG_SUFFIXES))
    ]
    if not found:
        raise RecordingError(f"{folder}: no CSV or bag recordings in it")
    return found


# ---------------------------------------------------------------- writing


def write_bag(
    rec: Recording, path: str | Path, storage: str = "mcap", time_origin_ns: int = 0
) -> None:
    """Write one Imu topic per sensor of `rec` (m/s^2) as a new rosbag2 directory at `path`.

    Stamps are time_origin_ns + the recording's time (recorded in the metadata, so that
    read_bag(..., time_origin_ns=csv_time_origin_ns(path)) gives the recording's time back
    exactly); each topic is offered with replay_node's QoS; ros_distro is jazzy.
    """
    stamps = stamps_ns(rec.time_s) + int(time_origin_ns)
    if stamps.size and stamps[0] < 0:
        raise BagError(f"{path}: recording starts at {rec.time_s[0]!r} s; stamps must be >= 0")
    streams = {s: (stamps, rec.accel_ms2(s)) for s in rec.sensors}
    write_imu_streams(streams, path, storage, time_origin_ns)


def write_imu_streams(
    streams: dict[str, tuple], path: str | Path, storage: str = "mcap", time_origin_ns: int = 0
) -> None:
    """sensor -> (stamps_ns (n,), accel_ms2 (n, 3)), each sensor on its own clock, as a new
    rosbag2 directory: one Imu topic per sensor, messages in stamp order as a recorder of
    several drivers writes them (stamp = log time). A complete bag or none."""
    path = Path(path)
    if storage not in STORAGES:
        raise BagError(f"{path}: storage must be one of {STORAGES}, got {storage!r}")
    if path.exists():
        raise BagError(f"{path}: exists already, not overwriting")
    if any(np.asarray(st).size and np.min(st) < 0 for st, _ in streams.values()):
        raise BagError(f"{path}: stamps must be >= 0")
    with atomic_output(path, directory=True) as tmp:
        _write_streams_to(streams, tmp, storage, time_origin_ns)
        _rename_storage(tmp, path)


def _write_streams_to(streams: dict[str, tuple], path: Path, storage: str, time_origin_ns):
    # rosbags: half a second of imports, paid only where a bag is written
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    sensors = list(streams)
    stamps = [np.asarray(streams[s][0], dtype=np.int64) for s in sensors]
    store = get_typestore(Stores.ROS2_JAZZY)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    writer = Writer(path, version=_ROSBAG2_VERSION, storage_plugin=plugin)
    if storage == "mcap":  # zstd chunks: the sample shrinks ~5x and every mcap reader takes it
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    if time_origin_ns:
        writer.set_custom_data(TIME_ORIGIN_KEY, str(int(time_origin_ns)))
    serializers = [_imu_serializer(store, frame_id(s)) for s in sensors]
    values = [np.asarray(streams[s][1], dtype=np.float64) for s in sensors]
    offered = [rosbags_qos(REPLAY_QOS)]
    # time order across topics; sensor order breaks ties (shared stamps: portal, left, right)
    which = np.concatenate([np.full(st.size, k) for k, st in enumerate(stamps)])
    row = np.concatenate([np.arange(st.size) for st in stamps])
    order = np.lexsort((which, np.concatenate(stamps)))
    with writer:
        conns = [
            writer.add_connection(
                imu_topic(s), IMU_MSGTYPE, typestore=store, offered_qos_profiles=offered
            )
            for s in sensors
        ]
        for k, i in zip(which[order].tolist(), row[order].tolist(), strict=True):
            stamp = int(stamps[k][i])
            writer.write(conns[k], stamp, serializers[k](stamp, values[k][i]))
    stamp_distro(path)


def _rename_storage(tmp: Path, final: Path) -> None:
    """rosbags names the storage file after its folder: give it the final folder's name."""
    for storage_file in tmp.iterdir():
        if storage_file.name.startswith(tmp.name + "."):
            target = tmp / (final.name + storage_file.name[len(tmp.name) :])
            storage_file.rename(target)
    meta = tmp / "metadata.yaml"
    meta.write_text(meta.read_text().replace(tmp.name + ".", final.name + "."))


def _imu_serializer(store, frame: str):
    """(stamp_ns, accel_ms2) -> CDR bytes of an Imu with only linear acceleration filled in."""
    types = store.types
    Imu, Header, Time = (
        types[IMU_MSGTYPE],
        types["std_msgs/msg/Header"],
        types["builtin_interfaces/msg/Time"],
    )
    Quaternion, Vector3 = types["geometry_msgs/msg/Quaternion"], types["geometry_msgs/msg/Vector3"]
    absent = np.zeros(9)
    absent[0] = -1.0  # REP 145: covariance[0] = -1 marks a field the sensor does not provide
    unknown = np.zeros(9)  # linear acceleration covariance unknown

    def serialize(stamp_ns: int, accel_ms2: np.ndarray) -> bytes:
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        msg = Imu(
            header=Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame),
            orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=absent,
            angular_velocity=Vector3(x=0.0, y=0.0, z=0.0),
            angular_velocity_covariance=absent,
            linear_acceleration=Vector3(x=accel_ms2[0], y=accel_ms2[1], z=accel_ms2[2]),
            linear_acceleration_covariance=unknown,
        )
        return bytes(store.serialize_cdr(msg, IMU_MSGTYPE))

    return serialize


# ---------------------------------------------------------------- reading


def read_bag(
    path: str | Path,
    topics: dict[str, str] | None = None,
    lenient: bool = False,
    time_origin_ns: int = 0,
) -> Recording:
    """Every Imu topic of a rosbag2 (dir, .mcap, .db3) or ROS 1 bag as a sensor, in m/s^2, or
    the topics of `topics` (sensor -> topic) under those sensor names; on one time grid;
    time = stamp - time_origin_ns (in integer ns, so csv2bag's origin comes off exactly).

    Checked like every source (core.sources.assemble): glitches bridged and counted, the
    clock fitted, a plausible rate, no gap; lenient keeps the longest gap-free stretch and
    counts the rest instead of refusing."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    if not is_bag_path(path):
        raise BagError(f"{path}: not a bag (a rosbag2 directory, .mcap, .db3 or ROS 1 .bag)")
    if path.is_dir() and not (path / "metadata.yaml").exists():
        raise BagError(f"{path}: not a rosbag2 directory (no metadata.yaml)")
    where: list[str] = []  # the topic being read, for the message
    try:
        streams = _read_imu_streams(path, where)
    except BagError:
        raise
    except PermissionError as exc:
        raise BagError(f"{exc.filename or path}: permission denied") from None
    except Exception as exc:  # rosbags, sqlite3, zstd, struct: damaged files fail in many ways
        topic = f", topic {where[-1]}" if where else ""
        raise BagError(
            f"{path}{topic}: corrupt or truncated bag ({type(exc).__name__}: {exc})"
        ) from None
    samples = {
        sensor: SensorSamples(*streams[topic], "m/s^2", f"{path}: topic {topic}")
        for sensor, topic in _sensor_topics(path, streams, topics).items()
    }
    return assemble(samples, str(path), lenient, time_origin_ns=time_origin_ns, error=BagError)


def _read_imu_streams(path: Path, where: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """topic -> (header stamps in ns, (n, 3) linear accelerations), in the bag's order."""
    # rosbags: half a second of imports, paid only where a bag is read
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    ros1 = path.suffix.lower() == ".bag"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
    with AnyReader([path], default_typestore=store) as reader:
        conns = [c for c in reader.connections if c.msgtype == IMU_MSGTYPE]
        if not conns:
            topics = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
            raise BagError(f"{path}: no {IMU_MSGTYPE} topic; has {topics or 'no topics'}")
        rows: dict[str, list[tuple[int, int, float, float, float]]] = {}
        for conn, log_ns, raw in reader.messages(connections=conns):
            where[:] = [conn.topic]
            fields = None if ros1 else _imu_fields_cdr_le(raw)
            if fields is None:
                msg = reader.deserialize(raw, conn.msgtype)
                stamp, a = msg.header.stamp, msg.linear_acceleration
                fields = (stamp.sec * 1_000_000_000 + stamp.nanosec, a.x, a.y, a.z)
            rows.setdefault(conn.topic, []).append((fields[0], log_ns, *fields[1:]))
        expected: dict[str, int] = {}
        for conn in conns:
            expected[conn.topic] = expected.get(conn.topic, 0) + conn.msgcount
    streams = {}
    for topic in sorted({c.topic for c in conns}):
        got = rows.get(topic, [])
        if len(got) < expected[topic]:
            raise BagError(
                f"{path}: truncated: topic {topic} has {len(got)} of {expected[topic]} messages"
            )
        if not got:
            raise BagError(f"{path}: topic {topic} has no messages")
        table = np.array(got, dtype=np.float64)
        stamps = np.array([r[0] for r in got], dtype=np.int64)
        if not stamps.any():  # drivers that leave header stamps at zero: use the log time
            stamps = np.array([r[1] for r in got], dtype=np.int64)
        streams[topic] = (stamps, table[:, 2:5])
    return streams


_imu_fields_cdr_le = stamp_accel  # the one Imu CDR reader (core.imu_cdr)


def _sensor_topics(path: Path, streams, topics: dict[str, str] | None) -> dict[str, str]:
    """sensor -> topic: the map given (every topic in it must be in the bag), else every Imu
    topic under its conventional or flattened name."""
    if topics:
        twice = sorted({t for t in topics.values() if list(topics.values()).count(t) > 1})
        if twice:
            raise BagError(f"{path}: topic map gives topic(s) {twice} to more than one sensor")
        missing = {s: t for s, t in topics.items() if t not in streams}
        if missing:
            raise BagError(
                f"{path}: topic map names {missing}, not Imu topics of the bag; it has "
                f"{sorted(streams)}"
            )
        return dict(topics)
    out: dict[str, str] = {}
    for topic in sorted(streams):
        sensor = sensor_from_topic(topic)
        if sensor in out:
            raise BagError(f"{path}: topic {topic}: a second topic for sensor {sensor!r}")
        out[sensor] = topic
    return out


def parse_sensor_map(text: str, what: str) -> dict[str, str]:
    """'portal=/imu_front/data,left=/door_l/imu' -> {sensor: value}; errors name `what`."""
    out: dict[str, str] = {}
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        sensor, sep, value = (x.strip() for x in item.partition("="))
        if not sep or not sensor or not value:
            raise RecordingError(f"{what}: {item!r} is not sensor=value (e.g. left=/door_l/imu)")
        if sensor in out:
            raise RecordingError(f"{what}: sensor {sensor!r} given twice")
        out[sensor] = value
    return out
