"""analyzer_node: door accelerometers in, eigenfrequency / damping / excitation out, every hop.

Subscribes /busdoor/<sensor>/imu (sensor_msgs/Imu, m/s^2) and feeds busdoor_ros.core.modal's
Analyzer, the same object `busdoor analyze` uses. Per door sensor it publishes, stamped with the
window's end in data time:
  /busdoor/<door>/estimate    busdoor_interfaces/ModalEstimate  f0, zeta, delay, excitation with
                              their 95 % intervals, quality and reason (NaN where none)
  /busdoor/<door>/spectra     busdoor_interfaces/Spectrum  freq [Hz], PSD, |transmissibility|
and, deprecated (kept for one release):
  /busdoor/<door>/f0          geometry_msgs/Vector3Stamped  x = f0 [Hz], y/z = 95 % interval
  /busdoor/<door>/zeta        geometry_msgs/Vector3Stamped  x = damping ratio [-], y/z = 95 %
  /busdoor/<door>/excitation  geometry_msgs/Vector3Stamped  x = excitation [Hz], y/z = -3 dB band
  /busdoor/<door>/spectrum    std_msgs/Float64MultiArray    rows: freq [Hz], door PSD
                              [(m/s^2)^2/Hz], |transmissibility| portal -> door [-] (NaN if none)
and /diagnostics (diagnostic_msgs/DiagnosticArray): OK, WARN (f0 outside the baseline band or
no resonance), ERROR (sensor fault), STALE (no data for stale_timeout_s). No number is
published when there is no usable signal; the diagnostics say why.
"""

from __future__ import annotations

import collections
import time

import numpy as np
from busdoor_interfaces.msg import ModalEstimate, Spectrum
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped
from rclpy.node import Node
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from busdoor_ros.core import thesis
from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.modal import (
    Analyzer,
    AnalyzerConfig,
    WindowResult,
    diagnostic_level,
)
from busdoor_ros.core.modal.window import FAULT
from busdoor_ros.nodes import common, estimates
from busdoor_ros.nodes.diagnostics import Diagnostics

BATCH_SAMPLES = 64  # messages per sensor handed to the core at once (results do not depend on it)

# name -> (default, description, read_only, range (lo, hi) or None)
PARAMETERS = {
    "sensors": (["portal", "left", "right"], "sensors to subscribe (/busdoor/<s>/imu)", True, None),
    "reference_sensor": ("portal", "sensor used as input (''=output-only)", True, None),
    "axis": ("y", "analysed axis: x, y or z", True, None),
    "window_s": (60.0, "analysis window length [s]", True, (1.0, 3600.0)),
    "hop_s": (1.0, "time between estimates [s] (data time)", True, (0.05, 600.0)),
    "min_window_s": (20.0, "data needed before the first estimate [s]", True, (1.0, 3600.0)),
    "fs_hz": (0.0, "sample rate [Hz]; 0 = derive from the stamps", True, (0.0, 100000.0)),
    "highpass_hz": (
        0.3,
        "high-pass corner against gravity and drift [Hz]; 0=off",
        True,
        (0.0, 1000.0),
    ),
    "highpass_order": (4, "high-pass Butterworth order", True, (1, 12)),
    "bandpass_hz": ([0.0, 0.0], "optional band-pass (low, high) [Hz]; 0,0 = off", True, None),
    "bandpass_order": (4, "band-pass Butterworth order (per corner)", True, (1, 12)),
    "decimate": (1, "decimation factor after an anti-alias low-pass; 1 = none", True, (1, 64)),
    "search_band_hz": ([0.0, 0.0], "band searched for the eigenfrequency [Hz] ([0, 0]: the "
                       "dominant resonance in 1 Hz - 0.4 fs)", True, None),
    "excitation_band_hz": ([0.5, 5.0], "band of the excitation peak [Hz]", True, None),
    "input_model": ("continuous", "portal between samples: continuous | foh", True, None),
    "clip_level_ms2": (
        0.0,
        "sensor full scale, |a| there is clipped; 0 = unknown, flat tops only [m/s^2]",
        True,
        (0.0, 10000.0),
    ),
    "max_gap_fraction": (
        0.02,
        "missing share of a window that makes it unusable",
        True,
        (0.0, 1.0),
    ),
    "baseline_f0_hz": (
        round(thesis.LEAF_F0_HZ, 2),  # 10.44
        "healthy eigenfrequency [Hz]; 0 = no drift check",
        False,
        (0.0, 1000.0),
    ),
    "f0_warn_band_rel": (0.05, "WARN when |f0 - baseline| > this x baseline", False, (0.0, 1.0)),
    "delay_warn_s": (
        0.002,
        "WARN when a door sensor lags or leads the portal by more than this [s]",
        False,
        (0.0, 1.0),
    ),
    "frame_prefix": (common.FRAME_PREFIX, "estimates' frame_id = <frame_prefix><door> (REP 145)",
                     True, None),
    "stale_timeout_s": (
        3.0,
        "STALE after this long without messages [s] (wall time)",
        False,
        (0.1, 3600.0),
    ),
}


HISTORY_LEN = 120  # results kept in memory: 2 min at the default hop


class AnalyzerNode(Node):
    def __init__(self, node_name: str = "analyzer_node", **kwargs) -> None:
        super().__init__(node_name, **common.with_namespace(kwargs))
        # every parameter but the drift-check ones is read-only: checked once, by AnalyzerConfig
        common.declare_parameters(self, PARAMETERS)
        self.cfg = self._config()
        self.analyzer = Analyzer(self.cfg)
        # the latest results for in-process readers (demo, tests); each holds its spectra
        # (~20 kB), so a service running for weeks keeps only the last HISTORY_LEN (10,000
        # would grow by 200 MB over the first 3 hours at hop 1 s)
        self.history: collections.deque[WindowResult] = collections.deque(maxlen=HISTORY_LEN)
        self.updates = 0  # results since the start
        self.bad_messages = 0
        self._pending = {s: [] for s in self.cfg.sensors}
        self.last_rx_s = {s: None for s in self.cfg.sensors}  # monotonic s of the latest Imu
        self._stale_reported: set[str] = set()
        self._pub = {}
        for door in self.cfg.doors:
            self._pub[door] = {
                "f0": self.create_publisher(Vector3Stamped, common.topic(door, "f0"), 10),
                "zeta": self.create_publisher(Vector3Stamped, common.topic(door, "zeta"), 10),
                "excitation": self.create_publisher(
                    Vector3Stamped, common.topic(door, "excitation"), 10
                ),
                "spectrum": self.create_publisher(
                    Float64MultiArray, common.topic(door, "spectrum"), 10
                ),  # f0 .. spectrum: deprecated, dropped in the next release (docs/analyzer.md)
                "estimate": self.create_publisher(
                    ModalEstimate, common.topic(door, "estimate"), 10
                ),
                "spectra": self.create_publisher(Spectrum, common.topic(door, "spectra"), 10),
            }
        self.diagnostics = Diagnostics(self)  # 1 Hz wall clock: '<ns>/analyzer_node: <sensor>'
        for sensor in self.cfg.sensors:
            self._set_status(sensor, "STALE", f"no data on {common.imu_topic(sensor)} yet", {})
        for sensor in self.cfg.sensors:
            # raw=True: the stamp and acceleration are read straight from the CDR bytes, which
            # costs ~1 us instead of ~50 us for a full Imu message with its covariance arrays.
            self.create_subscription(
                Imu,
                common.imu_topic(sensor),
                lambda buf, s=sensor: self._on_imu(s, buf),
                common.ANALYSIS_QOS,
                raw=True,
            )
        self.create_timer(1.0, self._check_stale)
        self.get_logger().info(
            f"analyzing {', '.join(self.cfg.doors)} (reference {self.cfg.reference or 'none'}), "
            f"window {self.cfg.window_s:g} s, hop {self.cfg.hop_s:g} s"
        )

    # ---------------------------------------------------------------- parameters

    def _config(self) -> AnalyzerConfig:
        """The parameters as core's AnalyzerConfig, which checks them (ParameterError)."""
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        band = tuple(float(v) for v in p["bandpass_hz"])
        try:
            return AnalyzerConfig(
                sensors=tuple(p["sensors"]),
                reference=p["reference_sensor"],
                axis=p["axis"],
                window_s=p["window_s"],
                hop_s=p["hop_s"],
                min_window_s=min(p["min_window_s"], p["window_s"]),
                fs_hz=p["fs_hz"],
                highpass_hz=p["highpass_hz"],
                highpass_order=p["highpass_order"],
                bandpass_hz=None if band == (0.0, 0.0) else band,
                bandpass_order=p["bandpass_order"],
                decimate=p["decimate"],
                search_band_hz=tuple(p["search_band_hz"]),
                excitation_band_hz=tuple(p["excitation_band_hz"]),
                input_model=p["input_model"],
                clip_level_ms2=p["clip_level_ms2"],
                max_gap_fraction=p["max_gap_fraction"],
            )
        except ParameterError as exc:
            raise ParameterError(f"analyzer_node: {exc}") from None

    # ---------------------------------------------------------------- input

    def _on_imu(self, sensor: str, msg: bytes | Imu) -> None:
        """One Imu, serialized (the subscription's raw bytes) or as a message."""
        try:
            stamp, ax, ay, az = common.imu_stamp_accel(msg)
            pending = self._pending[sensor]
            pending.append((stamp, ax, ay, az))
            self.last_rx_s[sensor] = time.monotonic()
            due = self.analyzer.next_update_ns
            if len(pending) >= BATCH_SAMPLES or (due is not None and stamp >= due) or due is None:
                self._flush_and_poll()
        except Exception as exc:  # a bad message must never take the graph down
            self.bad_messages += 1
            self.get_logger().error(f"{sensor}: message dropped: {exc}", throttle_duration_sec=5.0)

    def _flush_and_poll(self) -> None:
        for sensor, pending in self._pending.items():
            if pending:
                rows = np.array(pending, dtype=np.float64)
                stamps = np.array([row[0] for row in pending], dtype=np.int64)
                pending.clear()
                self.analyzer.push(sensor, stamps, rows[:, 1:])
        for result in self.analyzer.poll():
            self.history.append(result)
            self.updates += 1
            self._publish(result)

    # ---------------------------------------------------------------- output

    @common.quiet_on_shutdown
    def _publish(self, result: WindowResult) -> None:
        stamp = common.time_from_ns(int(round(result.t_end_s * 1e9)))
        baseline = self.get_parameter("baseline_f0_hz").value
        band_rel = self.get_parameter("f0_warn_band_rel").value
        delay_warn = self.get_parameter("delay_warn_s").value
        for door, est in result.estimates.items():
            pubs, frame = self._pub[door], self._frame(door)
            if est.has_estimate:
                pubs["f0"].publish(_vector(stamp, frame, est.f0_hz, est.f0_hz_ci95))
                pubs["zeta"].publish(_vector(stamp, frame, est.zeta, est.zeta_ci95))
            if est.excitation_hz is not None:
                pubs["excitation"].publish(
                    _vector(stamp, frame, est.excitation_hz, est.excitation_hz_ci95)
                )
            if est.spectrum is not None:
                pubs["spectrum"].publish(_spectrum(est.spectrum))
                pubs["spectra"].publish(estimates.spectrum(stamp, frame, door, est.spectrum))
            pubs["estimate"].publish(estimates.modal_estimate(stamp, frame, est))
            level, text = diagnostic_level(est, baseline, band_rel, delay_warn)
            values = {k: v for k, v in est.as_dict().items() if k != "sensor"}
            values.update(vars(result.counters[door]))
            self._set_status(door, level, text, values)
        ref = self.cfg.reference
        if ref:
            quality, reason = result.inputs.get(ref, ("", ""))
            level = "ERROR" if quality == FAULT else "OK"
            self._set_status(ref, level, reason or "input OK", vars(result.counters[ref]))

    def _check_stale(self) -> None:
        now = time.monotonic()
        timeout = self.get_parameter("stale_timeout_s").value
        for sensor, last in self.last_rx_s.items():
            topic = common.imu_topic(sensor)
            if last is None or now - last > timeout:
                since = "never" if last is None else f"for {now - last:.1f} s"
                self._set_status(sensor, "STALE", f"no data on {topic} ({since})", {})
            elif self.diagnostics.statuses[sensor].level == DiagnosticStatus.STALE:
                self._set_status(sensor, "OK", f"receiving {topic}; no window yet", {})

    def _set_status(self, sensor: str, level: str, message: str, values: dict) -> None:
        self.diagnostics.set(sensor, level, message, self._frame(sensor), values)

    def _frame(self, sensor: str) -> str:
        return common.frame_id(sensor, self.get_parameter("frame_prefix").value)


def _vector(stamp, frame: str, value: float, ci) -> Vector3Stamped:
    msg = Vector3Stamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame
    msg.vector.x = float(value)
    msg.vector.y, msg.vector.z = (float(ci[0]), float(ci[1])) if ci else (np.nan, np.nan)
    return msg


def _spectrum(spec) -> Float64MultiArray:
    n = spec.freq_hz.size
    trans = spec.transmissibility
    gain = np.abs(trans) if trans is not None else np.full(n, np.nan)
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label="freq_hz,psd_m2s4_per_hz,transmissibility", size=3, stride=3 * n),
        MultiArrayDimension(label="bin", size=n, stride=n),
    ]
    msg.data = np.concatenate([spec.freq_hz, spec.psd, gain]).tolist()
    return msg


def main(args=None) -> None:
    common.run(AnalyzerNode, args)
