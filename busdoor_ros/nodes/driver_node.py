"""driver_node: a live accelerometer on a serial port -> sensor_msgs/Imu, faults on /diagnostics.

A reader thread owns the port (plain os/termios/select, no pyserial) so the executor never
blocks on it; parsing and stamping are core.serial_lines. The thread never ends on an error:
a vanished port is closed and reopened every reconnect_s until it comes back.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import termios
import threading
import time

from rcl_interfaces.msg import (
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from busdoor_ros.core.errors import BusdoorError, ParameterError
from busdoor_ros.core.serial_lines import (
    FAULTS,
    PARTIAL,
    Fault,
    LineParser,
    LineSplitter,
    Sample,
    Stamper,
)
from busdoor_ros.nodes.common import (
    IMU_PARAMETERS,
    SENSOR_QOS,
    ImuPublishers,
    declare_parameters,
    quiet_on_shutdown,
    run,
    with_namespace,
)
from busdoor_ros.nodes.diagnostics import Diagnostics

BAUDS = {
    9600: termios.B9600, 19200: termios.B19200, 38400: termios.B38400, 57600: termios.B57600,
    115200: termios.B115200, 230400: termios.B230400, 460800: termios.B460800,
    921600: termios.B921600,
}  # fmt: skip


def open_port(path: str, baud: int) -> int:
    """Open a serial port (or pty) non-blocking, raw 8N1 at `baud`; returns the fd."""
    fd = os.open(path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        attrs = termios.tcgetattr(fd)
        iflag, oflag, cflag, lflag, _, _, cc = attrs
        iflag &= ~(termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP
                   | termios.INLCR | termios.IGNCR | termios.ICRNL | termios.IXON)  # fmt: skip
        oflag &= ~termios.OPOST
        lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
        cflag = (cflag & ~(termios.CSIZE | termios.PARENB | termios.CSTOPB)) | termios.CS8
        cflag |= termios.CREAD | termios.CLOCAL
        cc[termios.VMIN], cc[termios.VTIME] = 0, 0
        speed = BAUDS[baud]
        termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, speed, speed, cc])
    except termios.error:
        pass  # not a tty (a FIFO or a file in tests): read it as a byte stream
    except BaseException:
        os.close(fd)
        raise
    return fd


PARAMETERS = {  # name: (default, description, read_only, range): nodes.common's table
    "port": ("/dev/ttyUSB0", "serial device path (the udev symlink)", True, None),
    "baud": (115200, f"baud rate, one of {sorted(BAUDS)}", True, None),
    "sensors": (["left"], "sensor names of the x,y,z groups on a line, in order", True, None),
    "time_field": ("us", "first field is device time in 'us', 'ms', 's'; or 'none'", True, None),
    "units": ("g", "units of the values on the line: 'g' or 'm/s^2'", True, None),
    "range_max": (16.0, "sensor full scale in `units`; beyond it = fault", True, (1e-6, 1e6)),
    "rate_hz": (256.0, "nominal sample rate (stamps when lines carry no time)", True,
                (0.1, 1e5)),
    "silence_s": (1.0, "no byte for this long = silence (WARN)", False, (0.01, 3600.0)),
    "reconnect_s": (0.5, "retry period while the port is gone", False, (0.01, 60.0)),
    "diagnostics_period_s": (1.0, "period of /diagnostics", True, (0.05, 60.0)),
    **IMU_PARAMETERS,
}
MEANING = ("units", "range_max")  # change what a sample means: read-only unless allowed
ALLOW_RECONFIGURE = (False, "let units and range_max change at run time (default: read-only)",
                     True, None)  # fmt: skip


class DriverNode(Node):
    """Reads one serial port carrying one or more sensors; publishes /busdoor/<sensor>/imu."""

    def __init__(self, node_name: str = "driver_node", **kwargs) -> None:
        super().__init__(node_name, **with_namespace(kwargs))
        p = self._declare_parameters()
        self.port, self.baud = p["port"], p["baud"]
        try:  # core validates: the parser the line format, the stamper the rate
            self.parser = LineParser(
                tuple(p["sensors"]), p["time_field"], p["units"], p["range_max"]
            )
            self.stamper = Stamper(p["rate_hz"])
        except BusdoorError as exc:
            raise ParameterError(f"{self.get_name()}: {exc}") from None
        self.silence_s, self.reconnect_s = p["silence_s"], p["reconnect_s"]
        self.splitter = LineSplitter()
        self.sensors = self.parser.sensors
        self.imu = ImuPublishers(self, self.sensors, SENSOR_QOS, p["frame_prefix"],
                                 p["accel_stddev_ms2"])
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.lock = threading.Lock()
        self.counts = {k: 0 for k in (*FAULTS, "lines", "samples", "ignored", "disconnects",
                                      "reconnects", "silences", "errors")}  # fmt: skip
        self.connected = False
        self.silent = False
        self.last_error = ""
        self.last_rx = time.monotonic()
        self._window = [None, None, 0]  # first stamp, last stamp, count since the last diagnostics
        self._window_start = time.monotonic()
        self.rate_hz = p["rate_hz"]
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._reader, name=f"{node_name}-serial", daemon=True
        )
        # '<ns>/<node name>: <sensor>' per sensor of the port, every diagnostics_period_s
        self.diagnostics = Diagnostics(self, p["diagnostics_period_s"], self._update_diagnostics)
        self._thread.start()

    # ------------------------------------------------------------ parameters

    def _declare_parameters(self) -> dict:
        # What a sample means (units, full scale) is fixed at start unless the operator opts in:
        # on a shared DDS network any host could otherwise rescale or drop every sample.
        reconfigure = declare_parameters(self, {"allow_reconfigure": ALLOW_RECONFIGURE})
        meaning_ro = not reconfigure["allow_reconfigure"]
        table = {
            name: (default, text, meaning_ro if name in MEANING else ro, rng)
            for name, (default, text, ro, rng) in PARAMETERS.items()
        }
        values = declare_parameters(self, table)
        if values["baud"] not in BAUDS:
            raise ParameterError(
                f"{self.get_name()}: baud {values['baud']} not one of {sorted(BAUDS)}")
        return values

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        updates = {p.name: p.value for p in params}
        parser = self.parser
        if "units" in updates or "range_max" in updates:
            try:  # LineParser checks what a sample means, as at the start
                parser = LineParser(parser.sensors, parser.time_field,
                                    updates.get("units", parser.units),
                                    float(updates.get("range_max", parser.range_max)))
            except BusdoorError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        with self.lock:
            self.parser = parser
            self.silence_s = float(updates.get("silence_s", self.silence_s))
            self.reconnect_s = float(updates.get("reconnect_s", self.reconnect_s))
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------ reader thread

    def _reader(self) -> None:
        fd = None
        while not self._stop.is_set():
            try:
                if fd is None:
                    fd = self._connect()
                    if fd is None:
                        self._stop.wait(self.reconnect_s)
                        continue
                if not self._read_once(fd):
                    fd = self._disconnect(fd, "port closed")
            except OSError as exc:
                fd = self._disconnect(fd, os.strerror(exc.errno) if exc.errno else str(exc))
            except Exception as exc:  # a bug must not end the thread: count, log, carry on
                self.counts["errors"] += 1
                self.last_error = repr(exc)
                self.get_logger().error(f"serial reader: {exc!r}", throttle_duration_sec=5.0)
                self._stop.wait(0.1)
        if fd is not None:
            os.close(fd)

    def _connect(self) -> int | None:
        try:
            fd = open_port(self.port, self.baud)
        except OSError as exc:
            self.last_error = f"{self.port}: {os.strerror(exc.errno) if exc.errno else exc}"
            self.get_logger().warning(f"{self.last_error}; waiting for the port",
                                      throttle_duration_sec=30.0)  # fmt: skip
            return None
        self._inode = os.fstat(fd).st_ino
        if self.counts["disconnects"]:
            self.counts["reconnects"] += 1
            self.get_logger().info(f"{self.port}: reconnected")
        else:
            self.get_logger().info(f"{self.port}: connected")
        self.connected, self.silent = True, False
        self.last_rx = self._window_start = time.monotonic()
        self._window = [None, None, 0]
        return fd

    def _disconnect(self, fd: int | None, why: str) -> None:
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)
        if self.connected:
            self.counts["disconnects"] += 1
            self.get_logger().warning(f"{self.port}: lost ({why}); retrying")
        self.connected = False
        self.last_error = f"{self.port}: {why}"
        before = self.splitter.partial
        self.splitter.reset()
        self.counts[PARTIAL] += self.splitter.partial - before
        return None

    def _read_once(self, fd: int) -> bool:
        """Wait up to 0.1 s for bytes and handle them; False when the port is gone."""
        ready, _, _ = select.select([fd], [], [], 0.1)
        now = time.monotonic()
        if not ready:
            if now - self.last_rx > self.silence_s:
                if not self.silent:
                    self.silent = True
                    self.counts["silences"] += 1
                    self.get_logger().warning(f"{self.port}: silent for {self.silence_s} s")
                if self._path_replaced():
                    return False
            return True
        try:
            data = os.read(fd, 65536)
        except BlockingIOError:
            return True
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EINTR):
                return True
            raise
        if not data:
            return False  # hang-up: the device went away
        self.last_rx, self.silent = now, False
        arrival_ns = self.get_clock().now().nanoseconds
        before = self.splitter.partial
        lines = self.splitter.feed(data)
        self.counts[PARTIAL] += self.splitter.partial - before
        for line in lines:
            self._handle(line, arrival_ns)
        return True

    def _path_replaced(self) -> bool:
        """The port path now names another device (symlink re-created) or nothing."""
        try:
            return os.stat(self.port).st_ino != self._inode
        except OSError:
            return True

    def _handle(self, line: bytes, arrival_ns: int) -> None:
        self.counts["lines"] += 1
        with self.lock:
            result = self.parser.parse(line)
        if isinstance(result, Sample):
            stamp = self.stamper.stamp(result.device_time_s, arrival_ns)
            if isinstance(stamp, int):
                self._publish(stamp, result)
                return
            result = stamp  # a Fault: device time not increasing
        elif result is None:
            self.counts["ignored"] += 1
        if self.parser.time_field == "none":
            self.stamper.skip(arrival_ns)
        if isinstance(result, Fault):
            self.counts[result.kind] += 1
            self.get_logger().debug(f"{self.port}: {result.kind}: {result.detail}")

    @quiet_on_shutdown
    def _publish(self, stamp_ns: int, sample: Sample) -> None:
        self.imu.publish(stamp_ns, sample.accel_ms2.tolist())
        self.counts["samples"] += 1
        window = self._window
        if window[0] is None:
            window[0] = stamp_ns
        window[1], window[2] = stamp_ns, window[2] + 1

    # ------------------------------------------------------------ diagnostics

    def _update_diagnostics(self) -> None:
        first, last, n = self._window
        now = time.monotonic()
        elapsed_s, self._window_start = now - self._window_start, now
        self._window = [None, None, 0]
        rate_hz = (n - 1) / ((last - first) * 1e-9) if n > 1 and last > first else 0.0
        flow_hz = n / elapsed_s if elapsed_s > 0 else 0.0  # samples per host second
        age_s = now - self.last_rx
        level, message = self._health(rate_hz, flow_hz, age_s)
        values = {
            "port": self.port,
            "connected": self.connected,
            "rate_hz": round(rate_hz, 3),
            "samples_per_s": round(flow_hz, 3),
            "expected_rate_hz": self.rate_hz,
            "last_rx_age_s": round(age_s, 3),
            "clock_drift_ppm": round(self.stamper.mapper.drift * 1e6, 1),
            "device_reboots": self.stamper.reboots,
            "device_clock_steps": self.stamper.clock_steps,
            **self.counts,
        }
        for sensor, frame in self.imu.frames.items():  # one per sensor
            self.diagnostics.set(sensor, level, message, frame, values)

    def _health(self, rate_hz: float, flow_hz: float, age_s: float) -> tuple[str, str]:
        """Level and message: ERROR unless samples flow at >= half the expected rate, WARN
        unless both the flow (per host second) and the stamp rate are within 10 % of it."""
        expected = self.rate_hz
        if not self.connected:
            return "ERROR", f"disconnected: {self.last_error}"
        if self.silent:
            return "WARN", f"{self.port}: silent for {age_s:.1f} s"
        text = f"{flow_hz:.1f} samples/s, stamps at {rate_hz:.1f} Hz, expected {expected:g} Hz"
        if flow_hz < 0.5 * expected:
            return "ERROR", f"{self.port}: not streaming: {text}"
        if abs(flow_hz / expected - 1) > 0.1 or abs(rate_hz / expected - 1) > 0.1:
            return "WARN", f"{self.port}: off rate: {text}"
        return "OK", f"{self.port}: streaming {rate_hz:.1f} Hz"

    def destroy_node(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        super().destroy_node()


def main(args=None) -> None:
    run(DriverNode, args)
