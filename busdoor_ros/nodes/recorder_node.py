"""recorder_node: the Imu streams to rosbag2 mcap splits on board (core.recorder.BagRecorder).

Messages are taken serialized (raw=True) and written as they came, log time = header stamp, so
nothing is decoded and re-encoded. destroy_node() closes the open split: a clean shutdown
(SIGINT/SIGTERM through the graph runner) loses nothing.
"""

from __future__ import annotations

import shutil
import threading

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu

from busdoor_ros.core.errors import BusdoorError, ParameterError
from busdoor_ros.core.outputs import check_inside_roots
from busdoor_ros.core.recorder import BagRecorder, header_stamp_ns
from busdoor_ros.core.recording import SENSORS
from busdoor_ros.nodes.common import (
    ANALYSIS_QOS,
    declare_parameters,
    imu_topic,
    qos_dict,
    run,
    with_namespace,
)
from busdoor_ros.nodes.diagnostics import Diagnostics

IMU_MSGTYPE = "sensor_msgs/msg/Imu"


PARAMETERS = {  # name: (default, description, read_only, range); set up once: all read-only
    "directory": ("~/busdoor_bags", "where the splits go", True, None),
    "allowed_roots": (Parameter.Type.STRING_ARRAY, "directory must lie inside one of these "
                      "(resolved); unset = anywhere", True, None),
    "prefix": ("busdoor", "split names: <prefix>_<index>_<UTC start>", True, None),
    "topics": ([imu_topic(s) for s in SENSORS], "sensor_msgs/Imu topics (relative: this "
               "namespace's)", True, None),
    "split_duration_s": (60.0, "data seconds per split, 0 = no limit", True, (0.0, 86400.0)),
    "split_size_mb": (0.0, "message MB per split, 0 = no limit", True, (0.0, 1e5)),
    "chunk_s": (1.0, "a chunk is written and synced once its oldest message is this old (data "
                "or wall time): what a crash can lose", True, (0.05, 60.0)),
    "max_splits": (0, "closed splits kept (oldest deleted), 0 = all", True, (0, 10**6)),
    "max_total_mb": (0.0, "disk MB kept (oldest deleted), 0 = no limit", True, (0.0, 1e7)),
    "reliable": (False, "reliable subscription (for a reliable replay); best effort takes live "
                 "drivers and replay alike", True, None),
    "diagnostics_period_s": (1.0, "period of /diagnostics", True, (0.05, 60.0)),
}


class RecorderNode(Node):
    def __init__(self, node_name: str = "recorder_node", **kwargs) -> None:
        super().__init__(node_name, **with_namespace(kwargs))
        p = declare_parameters(self, PARAMETERS)
        roots = list(p["allowed_roots"] or [])
        try:
            check_inside_roots(p["directory"], roots, "directory")
            self.recorder = BagRecorder(
                p["directory"],
                prefix=p["prefix"],
                split_duration_s=p["split_duration_s"] or None,
                split_size_mb=p["split_size_mb"] or None,
                chunk_s=p["chunk_s"],
                max_splits=p["max_splits"] or None,
                max_total_mb=p["max_total_mb"] or None,
            )
        except (BusdoorError, OSError) as exc:  # a directory it cannot use: refused as a parameter
            raise ParameterError(f"{self.get_name()}: {exc}") from None
        for crash in self.recorder.stats.crashes:
            self.get_logger().warning(_crash_line(crash))
        qos = ANALYSIS_QOS
        if p["reliable"]:
            qos = QoSProfile(depth=ANALYSIS_QOS.depth, reliability=ReliabilityPolicy.RELIABLE)
        self.lock = threading.Lock()  # callbacks may run on a multi-threaded executor
        self.errors = 0
        self.last_error = ""
        self._lost_reported = 0
        group = MutuallyExclusiveCallbackGroup()
        for topic in p["topics"]:
            resolved = self.resolve_topic_name(topic)  # the bag names topics absolutely
            self.create_subscription(
                Imu, resolved, self._writer_for(resolved), qos, raw=True, callback_group=group
            )
        # the chunk bound when the stream stops (a silent sensor): its wall-clock half
        self.create_timer(p["chunk_s"] / 4, self._flush_due, callback_group=group)
        # '<ns>/<node name>: bags' every diagnostics_period_s
        self.diagnostics = Diagnostics(self, p["diagnostics_period_s"], self._update_diagnostics)

    def _writer_for(self, topic: str):
        def write(data: bytes) -> None:
            try:
                if topic not in self.recorder.offered_qos:  # rosbag2 keeps what was offered
                    self.recorder.offered_qos[topic] = [
                        qos_dict(info.qos_profile)
                        for info in self.get_publishers_info_by_topic(topic)
                    ]
                with self.lock:
                    self.recorder.write(topic, IMU_MSGTYPE, header_stamp_ns(data), data)
            except Exception as exc:  # a full disk must not take the graph down
                self.errors += 1
                self.last_error = repr(exc)
                self.get_logger().error(f"recording {topic}: {exc!r}", throttle_duration_sec=5.0)

        return write

    def _flush_due(self) -> None:
        try:
            with self.lock:
                self.recorder.flush_due()
        except Exception as exc:  # as a write's: reported, never taken down
            self.errors += 1
            self.last_error = repr(exc)

    def _update_diagnostics(self) -> None:
        stats = self.recorder.stats
        free_mb = shutil.disk_usage(self.recorder.directory).free / 1e6
        if self.errors:
            level, message = "ERROR", self.last_error
        elif stats.lost_messages > self._lost_reported:
            level, message = "ERROR", f"disk full: {stats.lost_messages} messages lost so far"
        elif stats.unsalvaged_splits:
            level = "WARN"
            message = f"{stats.unsalvaged_splits} crashed split(s) not salvaged: disk full"
        else:
            level, message = "OK", f"recording {stats.current}"
        values = {
            "directory": self.recorder.directory,
            "current_split": stats.current,
            "messages": stats.messages,
            "splits_closed": stats.splits_closed,
            "splits_deleted": stats.splits_deleted,
            "salvaged_messages": stats.salvaged_messages,
            "lost_messages": stats.lost_messages,
            "disk_full_events": stats.disk_full_events,
            "unsalvaged_splits": stats.unsalvaged_splits,
            "crashed_splits": len(stats.crashes),  # found open at this start
            "crash_lost_messages": stats.crash_lost_messages,
            "crash_lost_s": round(stats.crash_lost_s, 3),
            "errors": self.errors,
            "disk_free_mb": round(free_mb, 1),
        }
        self._lost_reported = stats.lost_messages
        self.diagnostics.set("bags", level, message, "recorder", values)

    def close(self) -> None:
        """Close the open split (idempotent)."""
        with self.lock:
            self.recorder.close()

    def destroy_node(self) -> None:
        with self.lock:
            self.recorder.release()  # closes the open split, frees the directory lock
        super().destroy_node()


def _crash_line(crash) -> str:
    """One log line per split a crash left open: what it kept and what it cost."""
    if crash.lost_messages is None:
        cost = "lost: unknown (no progress record)"
    else:
        cost = f"lost {crash.lost_messages} messages, {crash.lost_span_s:.3f} s of data"
    return (f"split {crash.split} was left open by a crash: salvaged "
            f"{crash.salvaged_messages} messages, {cost}")


def main(args=None) -> None:
    run(RecorderNode, args)
