"""core.serial_lines: line parsing, fault classes, and device-to-host clock mapping."""

from __future__ import annotations

import numpy as np
import pytest

from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.recording import G_MS2, SENSORS
from busdoor_ros.core.serial_lines import (
    FIELD_COUNT,
    GARBLED,
    OUT_OF_RANGE,
    TIME_BACKWARD,
    TIME_JUMP,
    TORN,
    ClockMapper,
    Fault,
    LineParser,
    LineSplitter,
    Sample,
    Stamper,
    with_checksum,
)


def _kind(result) -> str:
    assert isinstance(result, Fault), result
    return result.kind


def test_t_us_line_in_g():
    sample = LineParser(("left",), "us", "g").parse(b"1500000,0.25,-1.5,0.999\r")
    assert sample.device_time_s == 1.5
    np.testing.assert_array_equal(sample.accel_ms2, [[0.25 * G_MS2, -1.5 * G_MS2, 0.999 * G_MS2]])


def test_recording_csv_layout_three_sensors_in_ms2():
    parser = LineParser(SENSORS, "s", "m/s^2", range_max=160.0)
    values = np.arange(9) - 4.0
    line = "0.00390625," + ",".join(map(str, values))
    sample = parser.parse(line.encode())
    assert sample.device_time_s == 0.00390625
    np.testing.assert_array_equal(sample.accel_ms2, values.reshape(3, 3))
    assert parser.parse(b"time [s],portal_x [g],portal_y [g]") is None  # header row
    assert parser.parse(b"# logger v1.2") is None
    assert parser.parse(b"   ") is None


def test_no_time_field_and_other_separators():
    parser = LineParser(("a", "b"), "none", "g")
    sample = parser.parse(b"0.1;0.2;0.3\t0.4 0.5  0.6")
    assert sample.device_time_s is None
    np.testing.assert_array_equal(
        sample.accel_ms2, np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]]) * G_MS2
    )


@pytest.mark.parametrize(
    ("line", "kind"),
    [
        (b"1000,0.1,0.0.5,0.6", TORN),  # end of one line glued to the start of the next
        (b"1000,0.10.5,0.6", TORN),
        (b"1000,0.1,0.2-0.3,1", TORN),
        (b"1000,0.1,x,1", GARBLED),
        (b"\xff\xfe\x00", GARBLED),
        (b"1000,0.1,0.2,0.3*7F", GARBLED),  # checksum mismatch
        (b"1000,0.1,0.2,0.3*ZZ", GARBLED),
        (b"1000,0.1,0.2", FIELD_COUNT),
        (b"1000,0.1,0.2,0.3,0.4", FIELD_COUNT),
        (b"1000,0.1,16.5,0.3", OUT_OF_RANGE),
        (b"1000,0.1,nan,0.3", OUT_OF_RANGE),
        (b"1000,inf,0.1,0.3", OUT_OF_RANGE),
        (b"1000,1_0,0.1,0.3", GARBLED),  # Python's float() reads 10
        (b"1000,-0.,0.1,0.3", GARBLED),
        (b"1000,0.1,1.,0.3", GARBLED),
        (b"1_000,0.1,0.2,0.3", GARBLED),
        (b"1000,0x1p3,0.1,0.3", GARBLED),
    ],
)
def test_fault_classes(line, kind):
    assert _kind(LineParser(("left",), "us", "g", range_max=16.0).parse(line)) == kind


def test_checksum_catches_a_tear_at_a_field_boundary():
    """Without a checksum a tear exactly between fields can look like a good line."""
    a, b = "1000,0.1,0.2,0.3", "2000,0.7,0.8,0.9"
    torn = a[: a.index(",0.2")] + b[b.index(",0.8") :]  # '1000,0.1,0.8,0.9'
    assert isinstance(LineParser().parse(torn.encode()), Sample)  # the documented limit
    glued = with_checksum(a)[: a.index(",0.2")] + with_checksum(b)[b.index(",0.8") :]
    assert _kind(LineParser().parse(glued.encode())) == GARBLED
    assert isinstance(LineParser().parse(with_checksum(a).encode()), Sample)


def test_parameters_checked():
    with pytest.raises(ParameterError, match="time_field"):
        LineParser(time_field="ns")
    with pytest.raises(ParameterError, match="range_max"):
        LineParser(range_max=0.0)
    with pytest.raises(ParameterError, match="sensors"):
        LineParser(sensors=())


def test_splitter_resyncs_and_counts_partials():
    splitter = LineSplitter(max_line=64)
    assert splitter.feed(b"23,0.4\n1,2") == []  # mid-line start dropped
    assert splitter.feed(b",3\r\n4,5,6\n7,8") == [b"1,2,3", b"4,5,6"]
    assert splitter.partial == 1
    splitter.reset()  # port gone with '7,8' unterminated
    assert splitter.partial == 2
    assert splitter.feed(b"9\n10,11\n") == [b"10,11"]
    splitter.feed(b"x" * 100)  # runaway without newline
    assert splitter.partial == 4


def _host_arrivals(n, rate_hz, drift, seed, batch_s=0.008):
    """Host arrival (ns) of samples of a device clock running (1 + drift) slow against the host:
    true host time + exponential latency, delivered in USB-like batches."""
    rng = np.random.default_rng(seed)
    true_s = 50.0 + np.arange(n) / rate_hz * (1 + drift)
    arrival_s = true_s + rng.exponential(0.0007, n)
    arrival_s = np.ceil(arrival_s / batch_s) * batch_s
    return true_s, np.round(arrival_s * 1e9).astype(np.int64)


@pytest.mark.parametrize("mode", ["device", "arrival"])
@pytest.mark.parametrize("drift", [0.0, 300e-6, -2e-3])
def test_stamps_monotonic_rate_within_0p1_percent_and_drift_estimated(mode, drift):
    rate_hz, n = 1000.0, 40000
    true_s, arrival_ns = _host_arrivals(n, rate_hz, drift, seed=7)
    stamper = Stamper(rate_hz)
    stamps = np.array(
        [
            stamper.stamp(k / rate_hz if mode == "device" else None, int(a))
            for k, a in enumerate(arrival_ns)
        ]
    )
    assert np.all(np.diff(stamps) > 0)
    true_rate = rate_hz / (1 + drift)
    assert (n - 1) / ((stamps[-1] - stamps[0]) * 1e-9) == pytest.approx(true_rate, rel=1e-3)
    last = slice(-5000, None)  # after convergence: rate and offset right
    rate_end = (5000 - 1) / ((stamps[-1] - stamps[-5000]) * 1e-9)
    assert rate_end == pytest.approx(true_rate, rel=1e-4)
    assert stamper.mapper.drift == pytest.approx(drift, abs=2e-5)
    # Offset: the lower envelope of the arrivals, i.e. the link's smallest latency, not its mean.
    min_latency_s = np.min(arrival_ns * 1e-9 - true_s)
    assert np.max(np.abs(stamps[last] * 1e-9 - true_s[last])) < min_latency_s + 3e-4


def test_device_clock_wrap_and_reboot():
    rate_hz = 100.0
    stamper = Stamper(rate_hz)
    wrap_s = 2**32 * 1e-6
    t0_ns = 10**12
    stamps = []
    for k in range(300):  # 32-bit microsecond counter wrapping at sample 150
        device_s = ((k - 150) / rate_hz) % wrap_s
        stamps.append(stamper.stamp(device_s, t0_ns + k * 10_000_000))
    assert stamper.wraps == 1
    steps = np.diff(stamps)
    assert np.all(np.abs(steps - 10_000_000) < 1_000)  # no jump across the wrap
    # Device rebooted: time restarts at 0 and goes on. The first confirm_lines - 1 lines are
    # faults (they could be a glitch), then the new time line is believed.
    after = [stamper.stamp(j / rate_hz, t0_ns + (300 + j) * 10_000_000) for j in range(10)]
    lost = stamper.confirm_lines - 1
    assert [_kind(r) for r in after[:lost]] == [TIME_BACKWARD] * lost
    assert stamper.reboots == 1
    good = after[lost:]
    assert all(isinstance(r, int) for r in good)
    assert good[0] > stamps[-1]
    assert np.all(np.abs(np.diff(good) - 10_000_000) < 1_000)
    assert _kind(stamper.stamp(9 / rate_hz, t0_ns + 310 * 10_000_000)) == TIME_BACKWARD  # duplicate


def _stream_with(glitch_s, rate_hz=256.0, n=2000, at=1000):
    """Device time k / rate (arrival 1 ms later) with line `at` carrying glitch_s instead."""
    stamper = Stamper(rate_hz)
    out = []
    for k in range(n):
        device_s = k / rate_hz if k != at else glitch_s
        out.append(stamper.stamp(device_s, 10**12 + round((k / rate_hz + 1e-3) * 1e9)))
    return stamper, out


@pytest.mark.parametrize(
    ("glitch_s", "kind"),
    [(1e30, OUT_OF_RANGE), (1000 / 256 + 1000.0, TIME_JUMP), (1000 / 256 + 3.0, TIME_JUMP),
     (1000 / 256 - 5.0, TIME_BACKWARD), (999 / 256, TIME_BACKWARD), (float("nan"), OUT_OF_RANGE)],
)  # fmt: skip
def test_one_glitched_time_costs_one_line_and_the_stream_goes_on(glitch_s, kind):
    rate_hz = 256.0
    stamper, out = _stream_with(glitch_s, rate_hz)
    assert _kind(out[1000]) == kind
    good = np.array([r for k, r in enumerate(out) if k != 1000])
    assert all(isinstance(r, int) for k, r in enumerate(out) if k != 1000)
    assert stamper.reboots == stamper.clock_steps == 0
    true_ns = 10**12 + np.round((np.delete(np.arange(2000), 1000) / rate_hz + 1e-3) * 1e9)
    # every good sample keeps its own time: within 0.1 ms of when it was taken (+ latency)
    assert np.max(np.abs(good - true_ns)) < 1e5


def test_device_clock_step_forward_confirmed_by_the_following_lines():
    rate_hz = 256.0
    stamper = Stamper(rate_hz)
    out = []
    for k in range(600):
        device_s = k / rate_hz + (1000.0 if k >= 300 else 0.0)  # device clock set forward
        out.append(stamper.stamp(device_s, 10**12 + round(k / rate_hz * 1e9)))
    lost = stamper.confirm_lines - 1
    assert [_kind(r) for r in out[300 : 300 + lost]] == [TIME_JUMP] * lost
    assert stamper.clock_steps == 1
    good = np.array(out[300 + lost :])
    arrival = 10**12 + np.round(np.arange(300 + lost, 600) / rate_hz * 1e9)
    assert np.max(np.abs(good - arrival)) < 1e6  # host time, not 1000 s in the future


def test_port_gap_with_device_time_going_on_is_no_fault():
    stamper = Stamper(100.0)
    out = [stamper.stamp(k / 100, 10**12 + k * 10_000_000) for k in range(100)]
    out += [stamper.stamp(k / 100, 10**12 + k * 10_000_000) for k in range(1100, 1200)]  # 10 s gap
    assert all(isinstance(r, int) for r in out)
    assert out[100] - out[99] == pytest.approx(10.01e9, abs=1e6)


def test_arrival_mode_gap_leaves_a_gap_in_time():
    stamper = Stamper(100.0, gap_s=0.5)
    base = 10**12
    before = [stamper.stamp(None, base + k * 10_000_000) for k in range(50)]
    after = stamper.stamp(None, base + 49 * 10_000_000 + 2_000_000_000)  # 2 s with nothing
    assert (after - before[-1]) == pytest.approx(2e9, abs=1e7)


def test_mapper_jumps_only_on_large_errors():
    mapper = ClockMapper(step_s=0.1)
    ns = [mapper.stamp_ns(k * 0.01, 10**12 + k * 10_000_000) for k in range(200)]
    # host clock stepped 5 s forward (NTP): stamps follow after one block, never backward
    ns += [mapper.stamp_ns(k * 0.01, 10**12 + 5 * 10**9 + k * 10_000_000) for k in range(200, 400)]
    assert np.all(np.diff(ns) > 0)
    assert ns[-1] - (10**12 + 5 * 10**9 + 399 * 10_000_000) == pytest.approx(0, abs=1e6)
