"""replay_node: a CSV or bag recording as sensor_msgs/Imu on /busdoor/<sensor>/imu.

One message per sample and sensor, m/s^2, at real time x rate_factor or (rate_factor 0) as fast
as subscribers take it. Nothing is lost at an in-process subscriber with the default QoS
(reliable, depth 10): DDS acknowledges a sample once it is in the reader's history, not once it
is taken, so acks give no back-pressure against a keep-last reader. Instead the node publishes
at most one row per timer callback, flat out or paced (a late timer catches up one row per
callback), and a subscriber on the same executor keeps pace (bench/bench_soak.py: an hour
flat out, nothing lost at any subscriber). Subscribers elsewhere need enough depth for their
own latency, or a paced replay.
"""

from __future__ import annotations

import functools
import time

import numpy as np
from rcl_interfaces.msg import (
    SetParametersResult,
)
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter

from busdoor_ros.core.bags import bundled_sample, parse_sensor_map, read_recording
from busdoor_ros.core.errors import BusdoorError, ParameterError
from busdoor_ros.core.outputs import check_inside_roots
from busdoor_ros.core.recording import stamps_ns
from busdoor_ros.nodes import common
from busdoor_ros.nodes.diagnostics import Diagnostics

STAMPS = ("keep", "now")
_WAIT_POLL_S = 0.01
_DISCOVERY_S = 0.5  # lets /diagnostics subscribers match before an error from __init__ goes out


PARAMETERS = {  # name: (default, description, read_only, range): nodes.common's table
    "recording": ("", "CSV or bag (rosbag2 dir, .mcap, .db3, ROS 1 .bag); ''=bundled sample",
                  True, None),
    "allowed_roots": (Parameter.Type.STRING_ARRAY, "recording must lie inside one of these "
                      "folders (resolved); unset = anywhere", True, None),
    "units": ("", "units of a CSV's values, 'g' or 'm/s^2'; '' = from its header (thesis "
              "layout: g). Bags are m/s^2.", True, None),
    "topics": ("", "bags from other drivers: sensor=topic pairs, e.g. 'portal=/imu_front/data,"
               "left=/door_l/imu,right=/door_r/imu'; '' = /busdoor/<sensor>/imu", True, None),
    "axes": ("", "sensor=axis pairs: the sensor axis along the door normal, with sign (e.g. "
             "'left=-x'), published as y; '' = y everywhere", True, None),
    "lenient": (False, "skip bad CSV rows (counted in the log) instead of failing", True, None),
    "rate_factor": (1.0, "replay speed x real time; 0 = as fast as subscribers take it", False,
                    (0.0, 1000.0)),
    "stamps": ("keep", "header stamps: 'keep' the recording's time, or shift it to 'now'",
               True, None),
    "loop": (False, "start over at the end (never done)", False, None),
    "start_s": (0.0, "start this many s after the recording's first sample", True, (0.0, 1e9)),
    "stop_s": (-1.0, "stop this many s after the first sample (exclusive); < 0 = at the end",
               True, None),
    "sensors": (Parameter.Type.STRING_ARRAY, "sensors to publish; empty = every sensor of the "
                "recording", True, None),
    "wait_for_subscribers_s": (5.0, "wait up to this long (wall time) for min_subscribers on "
                               "every topic", True, (0.0, 3600.0)),
    "min_subscribers": (1, "subscribers each topic needs before the replay starts", True,
                        (0, 1000)),
    **common.IMU_PARAMETERS,
}


class ReplayNode(Node):
    """Publishes a recording; `done` turns true when every row has been published (or on error).

    exit_when_done: shut the context down when finished (what `ros2 run` wants; graphs don't).
    """

    def __init__(self, node_name: str = "replay_node", *, exit_when_done: bool = False,
                 **kwargs) -> None:
        super().__init__(node_name, **common.with_namespace(kwargs))
        self._exit_when_done = exit_when_done
        self.done = False
        self.error: str | None = None
        self.counts: dict[str, int] = {}
        self._timer = None
        self.imu: common.ImuPublishers | None = None  # once the recording is loaded
        self._declare()
        # 1 Hz wall clock: '<ns>/replay_node: <sensor>' per sensor ('replay' before loading)
        self.diagnostics = Diagnostics(self, update=self._update_diagnostics)
        try:
            self._check(self._parameters_now())
            self._load()
        except BusdoorError as exc:
            self._finish(error=str(exc))
            return
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._wait_started_s = time.monotonic()
        self._timer = self.create_timer(
            _WAIT_POLL_S, self._wait_for_subscribers, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )

    # ---------------------------------------------------------------- parameters

    def _declare(self) -> None:
        common.declare_parameters(self, PARAMETERS)

    def _parameters_now(self) -> dict:
        values = common.parameter_values(self, PARAMETERS)
        values["sensors"] = list(values["sensors"] or [])  # unset: every sensor
        values["allowed_roots"] = list(values["allowed_roots"] or [])  # unset: anywhere
        return values

    @staticmethod
    def _check(p: dict) -> None:
        if p.get("stamps", "keep") not in STAMPS:
            raise ParameterError(f"parameter stamps: {p['stamps']!r} is not one of {STAMPS}")
        stop_s, start_s = p.get("stop_s", -1.0), p.get("start_s", 0.0)
        if stop_s >= 0 and stop_s <= start_s:
            raise ParameterError(f"parameter stop_s: {stop_s} must be > start_s ({start_s}) or < 0")

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        try:
            self._check({p.name: p.value for p in params})
        except ParameterError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        for p in params:
            if p.name == "rate_factor" and self._rows_started:
                self._restart_timer(float(p.value))
        return SetParametersResult(successful=True)

    # ---------------------------------------------------------------- setup

    def _load(self) -> None:
        p = self._parameters_now()
        if p["recording"]:
            check_inside_roots(p["recording"], p["allowed_roots"], "recording")
        path = p["recording"] or str(bundled_sample("bag"))
        topics = parse_sensor_map(p["topics"], "parameter topics") or None
        axes = parse_sensor_map(p["axes"], "parameter axes") or None
        rec = read_recording(path, p["units"] or None, p["lenient"], topics, axes)
        for reason, count in rec.skipped_rows.items():
            self.get_logger().warning(f"{path}: skipped {count} row(s): {reason}")
        t0 = rec.time_s[0]
        rec = rec.select(t0 + p["start_s"], t0 + p["stop_s"] if p["stop_s"] >= 0 else None)
        if rec.n_samples == 0:
            raise ParameterError(
                f"{path}: no samples between start_s={p['start_s']} and stop_s={p['stop_s']}"
            )
        sensors = p["sensors"] or list(rec.sensors)
        missing = [s for s in sensors if s not in rec.sensors]
        if missing:
            raise ParameterError(f"parameter sensors: {path} has no {missing}; has {rec.sensors}")
        self.path = path
        self.sensors = tuple(sensors)
        # per row, an (x, y, z) per sensor as python floats: cheap to publish
        self._rows = list(zip(*(rec.accel_ms2(s).tolist() for s in sensors), strict=True))
        self._stamps_ns = stamps_ns(rec.time_s)
        steps = np.diff(self._stamps_ns)
        self._step_ns = int(np.median(steps)) if steps.size else 1  # loop gap, timer period
        self._pass_ns = int(self._stamps_ns[-1] - self._stamps_ns[0]) + self._step_ns
        self._stamps_mode = p["stamps"]
        self.imu = common.ImuPublishers(self, sensors, common.REPLAY_QOS, p["frame_prefix"],
                                        p["accel_stddev_ms2"])
        self.counts = {pub.topic_name: 0 for pub in self.imu.pubs.values()}  # resolved names
        self._rows_started = False
        self.get_logger().info(
            f"replaying {path}: {rec.n_samples} samples x {len(sensors)} sensors "
            f"({', '.join(sensors)}) at {rec.fs_hz:g} Hz"
        )

    # ---------------------------------------------------------------- running

    @common.quiet_on_shutdown
    def _wait_for_subscribers(self) -> None:
        need = self.get_parameter("min_subscribers").value
        ready = all(pub.get_subscription_count() >= need for pub in self.imu.pubs.values())
        waited_s = time.monotonic() - self._wait_started_s
        if not ready and waited_s < self.get_parameter("wait_for_subscribers_s").value:
            return
        if not ready:
            self.get_logger().warning(
                f"starting after {waited_s:.1f} s without {need} subscriber(s) on every topic"
            )
        self._drop_timer()
        self._row = 0
        self._pass = 0
        now_ns = self.get_clock().now().nanoseconds
        self._shift_ns = now_ns - int(self._stamps_ns[0]) if self._stamps_mode == "now" else 0
        self._rows_started = True
        self._restart_timer(self.get_parameter("rate_factor").value)

    def _restart_timer(self, rate_factor: float) -> None:
        """Flat out: a zero-period steady timer, one row per turn. Paced: the node clock
        (so use_sim_time is honoured), re-anchored at the current row."""
        self._drop_timer()
        self._rate = rate_factor
        if rate_factor == 0:
            steady = Clock(clock_type=ClockType.STEADY_TIME)
            self._timer = self.create_timer(0.0, self._tick_flat_out, clock=steady)
            return
        self._anchor_clock_ns = self.get_clock().now().nanoseconds
        self._anchor_row = self._row
        self._timer = self.create_timer(self._step_ns / 1e9 / rate_factor, self._tick_paced)

    def _drop_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self.destroy_timer(self._timer)
            self._timer = None

    def _tick_flat_out(self) -> None:
        self._publish_row()

    def _tick_paced(self) -> None:
        """One row if it is due; a late timer catches up one row per executor turn."""
        elapsed_ns = (self.get_clock().now().nanoseconds - self._anchor_clock_ns) * self._rate
        if self._stamps_ns[self._row] > self._stamps_ns[self._anchor_row] + elapsed_ns:
            return
        self._publish_row()
        if self._row == 0 and not self.done:  # a loop began: pace the new pass from here
            self._anchor_clock_ns = self.get_clock().now().nanoseconds
            self._anchor_row = 0

    @common.quiet_on_shutdown
    def _publish_row(self) -> None:
        if not self.context.ok():  # SIGINT/SIGTERM shut the context down: stop quietly
            return
        i = self._row
        stamp_ns = int(self._stamps_ns[i]) + self._shift_ns + self._pass * self._pass_ns
        self.imu.publish(stamp_ns, self._rows[i])
        for topic in self.counts:
            self.counts[topic] += 1
        self._row += 1
        if self._row < len(self._stamps_ns):
            return
        if self.get_parameter("loop").value:
            self._row = 0
            self._pass += 1 if self._stamps_mode == "now" else 0  # 'keep' repeats the stamps
            return
        self._finish()

    def _finish(self, error: str | None = None) -> None:
        self._drop_timer()
        self.error = error
        if error:
            self.get_logger().error(error)
        else:
            counts = ", ".join(f"{t}: {n}" for t, n in self.counts.items())
            self.get_logger().info(f"replay of {self.path} done; published {counts}")
        self.done = True
        # The farewell runs inside spin: a failure in __init__ comes before spin, and before
        # discovery has matched /diagnostics subscribers, hence the short delay there.
        delay_s = _DISCOVERY_S if not hasattr(self, "_rows_started") else 0.0
        self._timer = self.create_timer(
            delay_s, self._farewell, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )

    def _farewell(self) -> None:
        self._drop_timer()
        self.diagnostics.publish()  # the final status at once (the process may end now)
        if self._exit_when_done:
            for pub in (self.imu.pubs if self.imu else {}).values():
                pub.wait_for_all_acked(Duration(seconds=5.0))  # remote readers get the tail
            self.context.try_shutdown()

    def _update_diagnostics(self) -> None:
        pubs = self.imu.pubs if self.imu else {}
        if self.error or not pubs:
            self.diagnostics.set("replay", "ERROR" if self.error else "OK",
                                 self.error or "loading", "busdoor")
            return
        rows = len(self._stamps_ns)
        for sensor, pub in pubs.items():
            sent = self.counts[pub.topic_name]
            if self.done:
                message = f"replay of {self.path} done"
            elif not self._rows_started:
                message = f"waiting for subscribers on {pub.topic_name}"
            else:
                message = f"replaying {self.path}: row {self._row} of {rows}"
            self.diagnostics.set(sensor, "OK", message, self.imu.frames[sensor],
                                 {"topic": pub.topic_name, "published": sent, "rows": rows,
                                  "loop": self.get_parameter("loop").value})


def main(args=None) -> None:
    common.run(functools.partial(ReplayNode, exit_when_done=True), args)
