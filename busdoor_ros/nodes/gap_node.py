"""gap_node: the sim-to-real gap on a rolling window, live.

Subscribes /busdoor/<sensor>/imu (portal and the door leaves), keeps the last window_s of
samples of every sensor, put on one time grid (core.align: each sensor may have its own clock,
rate and stamps), and every update_period_s runs
the same diagnosis as `busdoor gap diagnose` (busdoor_ros.core.gap) in a worker process (its
RK4 loops are pure Python and would hold the GIL from the executor's callbacks), waited on by a
thread, so the subscriptions never stall. The worker runs `nice` (10) nicer than the node: it
takes a core while it diagnoses and must never delay the driver, analyzer or recorder. Publishes

  /busdoor/gap/diagnosis  busdoor_interfaces/GapDiagnosis  stamped: verdict, effect, every
                          candidate's gap, gaps before / after, floor, unexplained share, band
and, deprecated (kept for one release):
  /busdoor/gap/value      std_msgs/Float64          held-out gap of the baseline (0 = perfect)
  /busdoor/gap/after      std_msgs/Float64          ... with the best-ranked effect added
  /busdoor/gap/effect     std_msgs/String           the chosen effect name ('none' if none)
  /busdoor/gap/band       geometry_msgs/Vector3Stamped  x, y = the band (Hz) holding most of
                                                     the gap, z = its share
  gap/verdict             std_msgs/String           adequate / explained / partly_explained /
                                                     unexplained
  gap/effects             std_msgs/String           the chosen combination, best first,
                                                     comma-separated ('' when none)
  gap/floor               std_msgs/Float64          the noise floor of the held-out gap
  gap/unexplained_share   std_msgs/Float64          part of the gap above the floor left
  /diagnostics            diagnostic_msgs/DiagnosticArray  '<ns>/gap_node: gap' at 1 Hz: OK
                                                     (adequate), WARN (any other verdict),
                                                     ERROR (diagnosis failed); key/values:
                                                     verdict, effect, effects, alternatives
                                                     (as good within the noise, ';'-separated),
                                                     gaps, floor, where entries
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections import deque
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from busdoor_interfaces.msg import GapDiagnosis
from geometry_msgs.msg import Vector3Stamped
from rcl_interfaces.msg import (
    SetParametersResult,
)
from rclpy.node import Node
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64, String

from busdoor_ros.core.align import align_streams
from busdoor_ros.core.errors import BusdoorError, ParameterError
from busdoor_ros.core.gap import Settings, diagnose
from busdoor_ros.core.priority import MAX_NICE, lower_priority, niceness
from busdoor_ros.core.recording import Recording, time_s_from_ns
from busdoor_ros.nodes import common, estimates
from busdoor_ros.nodes.diagnostics import Diagnostics, gap_status

HARDWARE_ID = "busdoor_gap"
TASK = "gap"


PARAMETERS = {  # name: (default, description, read_only, range): nodes.common's table
    "sensors": (["portal", "left", "right"], "portal first, then the door leaves (topics "
                "<sensor>/imu)", True, None),
    "window_s": (60.0, "length of the rolling window in s", False, (15.0, 3600.0)),
    "min_window_s": (30.0, "first diagnosis once this many s of data are in the window", False,
                     (15.0, 3600.0)),
    "update_period_s": (10.0, "wall time between diagnoses in s", False, (0.1, 3600.0)),
    "n_blocks": (6, "interleaved train / held-out blocks per window (even number)", False,
                 (2, 40, 2)),
    "nice": (10, "the diagnosis worker process runs this much nicer than the node (0 = the "
             "same priority; niceness at most 19): the driver, analyzer and recorder come "
             "first", True, (0, 19)),
    "margin_rel": (Settings.margin_rel, "relative held-out improvement an effect must reach to "
                   "be named", False, (0.0, 0.99)),
}


class GapNode(Node):
    """Rolling-window gap diagnosis; `last` holds the latest Diagnosis, `runs` counts them."""

    def __init__(self, node_name: str = "gap_node", **kwargs) -> None:
        super().__init__(node_name, **common.with_namespace(kwargs))
        common.declare_parameters(self, PARAMETERS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._check(self._params())
        self.sensors = tuple(self.get_parameter("sensors").value)
        self._buffers: dict[str, deque] = {s: deque() for s in self.sensors}
        self.received = dict.fromkeys(self.sensors, 0)  # Imu messages taken, per sensor
        self._lock = threading.Lock()
        self._worker: threading.Thread | None = None
        self._pool: ProcessPoolExecutor | None = None  # started with the first diagnosis
        self._pending = None  # (Diagnosis | None, error | None) handed from the worker
        self._last_run = -np.inf
        self.last_msg_s = -np.inf  # monotonic time of the latest Imu
        self.published_run_s = -np.inf  # monotonic start of the run published last
        self._running_since = -np.inf
        self.last = None
        self.runs = 0
        self.error: str | None = None
        self.worker_nice: int | None = None  # the worker's niceness, once it runs
        for s in self.sensors:
            self.create_subscription(Imu, common.imu_topic(s),
                                     lambda msg, s=s: self._on_imu(s, msg), common.ANALYSIS_QOS)
        self._pub_diagnosis = self.create_publisher(
            GapDiagnosis, common.topic("gap", "diagnosis"), 10
        )
        # value .. band: deprecated, dropped in the next release (docs/gap.md)
        self._pub_value = self.create_publisher(Float64, common.topic("gap", "value"), 10)
        self._pub_after = self.create_publisher(Float64, common.topic("gap", "after"), 10)
        self._pub_effect = self.create_publisher(String, common.topic("gap", "effect"), 10)
        self._pub_band = self.create_publisher(Vector3Stamped, common.topic("gap", "band"), 10)
        self._pub_verdict = self.create_publisher(String, common.topic("gap", "verdict"), 10)
        self._pub_effects = self.create_publisher(String, common.topic("gap", "effects"), 10)
        self._pub_floor = self.create_publisher(Float64, common.topic("gap", "floor"), 10)
        self._pub_share = self.create_publisher(
            Float64, common.topic("gap", "unexplained_share"), 10
        )
        self.diagnostics = Diagnostics(self)  # 1 Hz wall clock: '<ns>/gap_node: gap'
        self.diagnostics.set(TASK, "OK", "no diagnosis yet: waiting for min_window_s of data",
                             HARDWARE_ID)
        self.create_timer(0.2, self._tick)
        self.get_logger().info(
            f"diagnosing {', '.join(self.sensors)} every {self._params()['update_period_s']:g} s "
            f"over {self._params()['window_s']:g} s windows")

    # -- parameters
    def _params(self) -> dict:
        names = ("window_s", "min_window_s", "update_period_s", "n_blocks", "margin_rel")
        return {n: self.get_parameter(n).value for n in names}

    @staticmethod
    def _check(p: dict) -> str | None:
        if p["min_window_s"] > p["window_s"]:
            return f"min_window_s ({p['min_window_s']}) must not exceed window_s ({p['window_s']})"
        try:  # the rest is core's check (Settings.__post_init__)
            Settings(n_blocks=int(p["n_blocks"]), margin_rel=float(p["margin_rel"]))
        except ParameterError as exc:
            return str(exc)
        return None

    def _on_set_parameters(self, params) -> SetParametersResult:
        p = self._params()
        p.update({q.name: q.value for q in params})
        reason = self._check(p)
        return SetParametersResult(successful=reason is None, reason=reason or "")

    # -- data
    def _on_imu(self, sensor: str, msg: Imu) -> None:
        self.last_msg_s = time.monotonic()
        self.received[sensor] += 1
        buf = self._buffers[sensor]
        buf.append((common.ns_from_time(msg.header.stamp), common.imu_accel(msg)))
        keep_ns = int(self.get_parameter("window_s").value * 1.2e9)
        while buf and buf[-1][0] - buf[0][0] > keep_ns:
            buf.popleft()

    def window(self) -> Recording | None:
        """The last window_s of every sensor on one time grid (core.align: each sensor on its
        own clock), or None when not enough."""
        min_ns = self.get_parameter("min_window_s").value * 1e9
        if any(not b or b[-1][0] - b[0][0] < min_ns for b in self._buffers.values()):
            return None
        streams = {}
        for s in self.sensors:
            rows = list(self._buffers[s])
            stamps = np.fromiter((r[0] for r in rows), dtype=np.int64, count=len(rows))
            streams[s] = (stamps, np.array([r[1] for r in rows], dtype=np.float64))
        aligned = align_streams(streams, reference=self.sensors[0])
        ns = aligned.time_ns
        if ns.size < 2:
            return None
        keep = ns >= ns[-1] - int(self.get_parameter("window_s").value * 1e9)
        t = time_s_from_ns(ns[keep])
        if t[-1] - t[0] < self.get_parameter("min_window_s").value:
            return None
        accel = {s: aligned.values[s][keep] for s in self.sensors}
        rec = Recording(t - t[0], accel, "m/s^2", "gap_node window", aligned.skipped)
        rec.alignment = {s: vars(r) for s, r in aligned.reports.items()}
        return rec

    # -- diagnosis
    def _tick(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, None
        if pending is not None:
            self._publish(*pending)
        busy = self._worker is not None and self._worker.is_alive()
        now = time.monotonic()
        if busy or now - self._last_run < self.get_parameter("update_period_s").value:
            return
        rec = self.window()
        if rec is None:
            return
        self._last_run = self._running_since = now
        p = self._params()
        settings = Settings(n_blocks=int(p["n_blocks"]), margin_rel=float(p["margin_rel"]))
        self._worker = threading.Thread(target=self._run, args=(rec, settings), daemon=True)
        self._worker.start()

    def _run(self, rec: Recording, settings: Settings) -> None:
        try:
            if self._pool is None:  # spawn, not fork: this process runs DDS threads
                self._start_worker()
            result = (self._pool.submit(diagnose, rec, settings=settings).result(), None)
        except BusdoorError as exc:
            result = (None, str(exc))
        except Exception as exc:  # noqa: BLE001 - a node reports, never dies on bad data
            result = (None, f"{type(exc).__name__}: {exc}")
        with self._lock:
            self._pending = result

    def _start_worker(self) -> None:
        increment = int(self.get_parameter("nice").value)
        # the worker's numpy on one OpenBLAS thread (inherited at spawn): its default threads
        # spin beside the live nodes on a 2-core computer for no gain in a diagnosis' time
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        self._pool = ProcessPoolExecutor(1, multiprocessing.get_context("spawn"),
                                         initializer=lower_priority, initargs=(increment,))
        self.worker_nice = self._pool.submit(niceness).result()
        wanted = min(MAX_NICE, niceness() + increment)
        if self.worker_nice < wanted:  # said once, loudly: the live nodes may be delayed
            self.get_logger().warning(
                f"nice: the diagnosis worker runs at niceness {self.worker_nice}, not {wanted}: "
                "setpriority was refused (a seccomp filter such as systemd's "
                "SystemCallFilter=~@resources?)")

    def destroy_node(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        super().destroy_node()

    @common.quiet_on_shutdown
    def _publish(self, diag, error: str | None) -> None:
        self.published_run_s = self._running_since
        if error is not None:
            self.error = error
            self.get_logger().error(f"gap diagnosis failed: {error}")
            self.diagnostics.set(TASK, "ERROR", error, HARDWARE_ID)
        else:
            self.last, self.error = diag, None
            self.runs += 1
            self._pub_diagnosis.publish(estimates.gap_diagnosis(
                self.get_clock().now().to_msg(), common.frame_id("portal"), diag
            ))
            self._pub_value.publish(Float64(data=float(diag.gap_before)))
            self._pub_after.publish(Float64(data=float(diag.gap_after)))
            self._pub_effect.publish(String(data=diag.effect))
            self._pub_verdict.publish(String(data=diag.verdict))
            self._pub_effects.publish(String(data=",".join(diag.effects)))
            self._pub_floor.publish(Float64(data=float(diag.gap_floor)))
            self._pub_share.publish(Float64(data=float(diag.unexplained_share)))
            bands = [w for w in diag.where if w["kind"] == "band"]
            if bands:
                band = Vector3Stamped()
                band.header.stamp = self.get_clock().now().to_msg()
                band.header.frame_id = common.frame_id("portal")
                band.vector.x, band.vector.y = (float(v) for v in bands[0]["range"])
                band.vector.z = float(bands[0]["share"])
                self._pub_band.publish(band)
            level, message, values = gap_status(diag, self.received, self.worker_nice)
            self.diagnostics.set(TASK, level, message, HARDWARE_ID, values)


def main(args=None) -> None:
    common.run(GapNode, args)
