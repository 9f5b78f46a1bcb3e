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
    stamp = stamper.stamp(0.0, t0_ns + 300 * 10_000_000)  # device rebooted: time restarts at 0
    assert stamper.reboots == 1
    assert stamp > stamps[-1]
    assert _kind(stamper.stamp(0.0, t0_ns + 301 * 10_000_000)) == TIME_BACKWARD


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
