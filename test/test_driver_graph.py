"""driver_node against a real pseudo-terminal fed by a writer thread at 256 Hz and 1 kHz.

The writer plays the data logger: `t_us,ax,ay,az` lines in g on a pty reached through a
symlink (as udev gives /dev/busdoor-left), and injects every fault. Contracts checked: each
published sample is one the writer wrote as a good line, in order, bit for bit (value in g
times G_MS2), none is lost while the port is up, every injected fault is counted on
/diagnostics, the node reconnects after the port vanishes and keeps running, and the stamps are
monotonic with the written rate within 0.1 %.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
import tty

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Imu

from busdoor_ros.core.recording import G_MS2
from busdoor_ros.nodes.common import (
    ANALYSIS_QOS,
    NAMESPACE,
    frame_id,
    imu_accel,
    imu_topic,
    ns_from_time,
)
from busdoor_ros.nodes.driver_node import DriverNode

STALL_S = 0.05  # a line this late: the fake device itself did not keep its rate


class PtyLogger(threading.Thread):
    """A fake data logger writing paced lines to a pty behind a symlink, following a script.

    script: list of (line index, event); events: 'torn', 'garbage', 'count', 'range',
    'backward', 'silence' (nothing sent for 1.2 s), 'close' (pty closed, re-created 0.6 s later),
    'unlink' (symlink removed, old pty left open and mute, new one linked 0.6 s later).
    """

    def __init__(self, link: str, rate_hz: float, n_lines: int, script: dict, seed: int = 0):
        super().__init__(daemon=True)
        self.link, self.rate_hz, self.n_lines, self.script = link, rate_hz, n_lines, script
        self.rng = np.random.default_rng(seed)
        self.good: list[list[tuple]] = []  # per pty session: (t_us, (ax, ay, az) in m/s^2)
        self.faults = {"torn": 0, "garbled": 0, "field_count": 0, "out_of_range": 0,
                       "time_backward": 0, "time_jump": 0}  # fmt: skip
        self.ready = threading.Event()  # the driver connected: start writing
        self.done = threading.Event()
        self.stalls: list[float] = []  # monotonic times the writer itself fell behind
        self._open_pty()

    def _open_pty(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo back into a master nobody reads
        if os.path.lexists(self.link):
            os.unlink(self.link)
        os.symlink(os.ttyname(self.slave), self.link)
        self.good.append([])

    def _line(self, k: int) -> tuple[str, tuple]:
        t_us = round(k * 1e6 / self.rate_hz)
        values = tuple(float(f"{v:.6f}") for v in self.rng.normal(0.0, 0.3, 3))
        return f"{t_us},{values[0]:.6f},{values[1]:.6f},{values[2]:.6f}", values

    def _write(self, text: str) -> None:
        os.write(self.master, text.encode())

    def run(self) -> None:
        self.ready.wait(10.0)
        period = 1.0 / self.rate_hz
        start = time.monotonic()
        k = 0
        while k < self.n_lines:
            now = time.monotonic()
            due = start + k * period
            if due > now:
                time.sleep(due - now)
            elif now - due > STALL_S:  # a starved writer: the device did not stream at rate
                self.stalls.append(now)
            line, values = self._line(k)
            event = self.script.get(k)
            if event is None:
                self._write(line + "\n")
                self.good[-1].append((k, tuple(v * G_MS2 for v in values)))
            else:
                k += round(self._inject(event, line, k) * self.rate_hz)  # device clock runs on
            k += 1
        time.sleep(0.3)
        self.done.set()

    def _inject(self, event: str, line: str, k: int) -> float:
        """Write a faulty line (or break the port); returns the pause it took, in s.

        The logger's clock runs on through a pause: the lines of that time are never sent.
        """
        if event == "torn":  # lose the end of this line and the start of the next one
            head = line[: line.rindex(".") + 3]  # mid-number: '...,-0.12'
            nxt, _ = self._line(k + 1000000)
            self._write(head + nxt[nxt.index(",") + 1 :] + "\n")
            self.faults["torn"] += 1
        elif event == "garbage":
            self._write("\x07#~@!?>" + line[:8] + "\n")  # no leading '#': this is not a comment
            self.faults["garbled"] += 1
        elif event == "count":
            self._write(line[: line.rindex(",")] + "\n")
            self.faults["field_count"] += 1
        elif event == "range":
            self._write(line.split(",")[0] + ",0.1,99.5,0.2\n")
            self.faults["out_of_range"] += 1
        elif event == "backward":
            self._write(f"{round((k - 10) * 1e6 / self.rate_hz)},0.5,0.5,0.5\n")
            self.faults["time_backward"] += 1
        elif event == "jump":  # one glitched device time, 1000 s ahead
            self._write(f"{round(k * 1e6 / self.rate_hz) + 10**9}" + line[line.index(","):] + "\n")
            self.faults["time_jump"] += 1
        elif event == "huge":  # one glitched device time of 1e30 us
            self._write("1e30" + line[line.index(","):] + "\n")
            self.faults["out_of_range"] += 1
        elif event == "silence":
            time.sleep(1.2)
            return 1.2
        elif event in ("close", "unlink"):
            time.sleep(0.2)  # let the driver drain what was written
            if event == "close":
                os.close(self.master)
                os.close(self.slave)
            else:
                os.unlink(self.link)
                self._mute = (self.master, self.slave)  # vanished path, device still open
            time.sleep(0.6)
            self._open_pty()
            return 0.8
        return 0.0

    def close(self) -> None:
        for fd in (self.master, self.slave, *getattr(self, "_mute", ())):
            with contextlib.suppress(OSError):
                os.close(fd)


class Listener(Node):
    def __init__(self, sensor: str, **kwargs) -> None:
        super().__init__("listener", namespace=NAMESPACE, **kwargs)
        self.samples: list[tuple[int, tuple, str]] = []
        self.diagnostics: list[dict] = []
        self.create_subscription(Imu, imu_topic(sensor), self._on_imu, ANALYSIS_QOS)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)

    def _on_imu(self, msg: Imu) -> None:
        self.samples.append(
            (ns_from_time(msg.header.stamp), tuple(imu_accel(msg)), msg.header.frame_id)
        )

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            self.diagnostics.append({"level": status.level, "message": status.message,
                                     "received_s": time.monotonic(), **values})


def _run(ros_graph, tmp_path, rate_hz: float, n_lines: int, script: dict, expected_hz=None):
    link = str(tmp_path / "busdoor-left")
    logger = PtyLogger(link, rate_hz, n_lines, script)
    params = [
        Parameter("port", value=link),
        Parameter("sensors", value=["left"]),
        Parameter("rate_hz", value=expected_hz or rate_hz),
        Parameter("silence_s", value=0.4),
        Parameter("reconnect_s", value=0.05),
        Parameter("diagnostics_period_s", value=0.2),
    ]
    listener = ros_graph.add(Listener("left", context=ros_graph.context))
    driver = ros_graph.add(DriverNode(context=ros_graph.context, parameter_overrides=params))
    try:
        assert ros_graph.spin_until(lambda: driver.connected, 5.0)
        ros_graph.spin_for(0.3)  # discovery
        os.write(logger.master, b"partial-line-before-start\n")  # what a port shows mid-stream
        logger.start()
        logger.ready.set()
        assert ros_graph.spin_until(logger.done.is_set, 30.0)
        # On a loaded machine delivery may lag the writer: wait for what the driver published.
        ros_graph.spin_until(lambda: len(listener.samples) >= driver.counts["samples"], 5.0)
        ros_graph.spin_until(lambda: len(listener.samples) >= driver.counts["samples"], 5.0)
        ros_graph.spin_for(0.5)
        assert driver._thread.is_alive()
        return logger, driver, listener
    finally:
        logger.close()


def _check_samples(logger: PtyLogger, listener: Listener, rate_hz: float) -> None:
    written = [s for session in logger.good for s in session]
    index = {values: i for i, (_, values) in enumerate(written)}
    assert len(index) == len(written)  # random values: each good line identifiable
    published = [index.get(values) for _, values, _ in listener.samples]
    # Never a garbage sample: every published one was written as a good line, bit for bit.
    assert None not in published
    assert published == sorted(set(published))  # in order, no duplicates
    assert {f for _, _, f in listener.samples} == {frame_id("left")}
    # Nothing lost while the port was up: per session only the resync line after (re)connect.
    start = 0
    for session in logger.good:
        got = [i for i in published if start <= i < start + len(session)]
        assert got, "a session published nothing"
        assert got == list(range(got[0], start + len(session)))  # contiguous to the end
        assert got[0] - start <= 1  # at most the first line after connecting
        start += len(session)
    stamps = np.array([s for s, _, _ in listener.samples], dtype=np.int64)
    assert np.all(np.diff(stamps) > 0)
    # Rate: stamps against the written line numbers (device time) within each session.
    ks = np.array([written[i][0] for i in published])
    first = ks.searchsorted([session[0][0] for session in logger.good if session])
    for a, b in zip(first, list(first[1:]) + [len(ks)], strict=True):
        seg_k, seg_t = ks[a:b], stamps[a:b] * 1e-9
        rate = (seg_k[-1] - seg_k[0]) / (seg_t[-1] - seg_t[0])
        assert rate == pytest.approx(rate_hz, rel=1e-3)


def _check_faults(logger: PtyLogger, listener: Listener, events: set) -> dict:
    final = [d for d in listener.diagnostics if "torn" in d][-1]
    for kind, count in logger.faults.items():
        assert int(final[kind]) == count, kind
    assert int(final["partial"]) >= 1  # the fragment seen before the logger started
    if events & {"close", "unlink"}:
        assert int(final["disconnects"]) >= 1
        assert int(final["reconnects"]) >= 1
        assert any(d["level"] == b"\x02" or d["level"] == 2 for d in listener.diagnostics)
    if "silence" in events:
        assert int(final["silences"]) >= 1
        assert any("silent" in d["message"] for d in listener.diagnostics)
    assert final["connected"] == "True"
    return final


def test_driver_256hz_every_fault_and_pty_closed(ros_graph, tmp_path):
    script = {40: "torn", 60: "garbage", 80: "count", 100: "range", 120: "backward",
              200: "silence", 600: "close", 900: "torn"}  # fmt: skip
    logger, driver, listener = _run(ros_graph, tmp_path, 256.0, 1000, script)
    _check_samples(logger, listener, 256.0)
    final = _check_faults(logger, listener, set(script.values()))
    assert int(final["samples"]) == len(listener.samples)


def test_driver_1khz_symlink_replaced(ros_graph, tmp_path):
    script = {300: "torn", 500: "garbage", 700: "count", 900: "range", 1200: "unlink",
              2500: "backward"}  # fmt: skip
    logger, driver, listener = _run(ros_graph, tmp_path, 1000.0, 3000, script)
    _check_samples(logger, listener, 1000.0)
    _check_faults(logger, listener, set(script.values()))


def _level(diagnostic: dict) -> int:
    level = diagnostic["level"]
    return int.from_bytes(level, "little") if isinstance(level, bytes) else level


def test_driver_time_glitches_cost_one_line_each_and_health_stays_ok(ros_graph, tmp_path):
    script = {100: "jump", 300: "huge", 500: "backward", 700: "jump"}
    logger, driver, listener = _run(ros_graph, tmp_path, 256.0, 1200, script)
    _check_samples(logger, listener, 256.0)  # every other line published, rate right
    final = _check_faults(logger, listener, set(script.values()))
    assert int(final["device_reboots"]) == 0
    stamps = np.array([s for s, _, _ in listener.samples]) * 1e-9
    assert np.max(np.diff(stamps)) < 3 / 256  # no hole, no jump into the future
    # Once streaming, every report but the first and the last (partial periods) is OK, but
    # those whose period saw the fake device itself stall (a starved writer thread on a loaded
    # machine: the driver then rightly reports the low rate).
    streaming = [d for d in listener.diagnostics if "torn" in d and float(d["samples_per_s"]) > 0
                 and not any(0.0 <= d["received_s"] - t <= 1.0 for t in logger.stalls)]
    levels = [_level(d) for d in streaming]
    assert levels[1:-1] and set(levels[1:-1]) == {0}, [d["message"] for d in streaming]


def test_driver_says_error_when_samples_do_not_flow_at_the_expected_rate(ros_graph, tmp_path):
    # The logger writes 100 lines/s, the driver is told 256 Hz: less than half the rate.
    logger, driver, listener = _run(ros_graph, tmp_path, 100.0, 300, {}, expected_hz=256.0)
    streaming = [d for d in listener.diagnostics if "torn" in d and float(d["samples_per_s"]) > 0]
    assert streaming
    middle = streaming[1:-1] or streaming
    assert all(_level(d) == 2 for d in middle), [d["message"] for d in middle]
    assert all("expected 256" in d["message"] for d in middle)
