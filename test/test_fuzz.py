"""Property-based fuzzing (hypothesis) of every reader of outside bytes: CSV, serial lines,
stamper, bags. About a minute in CI; bench/fuzz_campaign.py runs the same targets for hours.
The contracts are in test/fuzz_targets.py."""

from __future__ import annotations

import os

import pytest
from conftest import REPO
from fuzz_targets import check_bag, check_csv, check_line, check_splitter, check_stamper
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

settings.register_profile(
    "ci", max_examples=int(os.environ.get("BUSDOOR_FUZZ_EXAMPLES", "150")), deadline=2000,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    derandomize=True,  # CI: the same examples every run; the campaign explores
)  # fmt: skip
settings.register_profile(  # bench/fuzz_campaign.py: random, many examples, no deadline flakes
    "campaign", max_examples=int(os.environ.get("BUSDOOR_FUZZ_EXAMPLES", "20000")),
    deadline=10000, derandomize=False, print_blob=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)  # fmt: skip
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

SAMPLE_LINES = (REPO / "bags" / "sample.csv").read_text().splitlines()[:40]
NASTY = ["", ",", ";", "\t", " ", '"', "\ufeff", "-", ".", "e", "E+", "nan", "inf", "1_0", "-0.",
         "1e308", "1e-320", "0x10", "\x00", "\xff", "é", "time [ms]", "time [banana]", "left_y",
         "portal_y [g]", "99999", "-1", "1" * 400]  # fmt: skip


@st.composite
def mutated_csv(draw) -> bytes:
    lines = list(SAMPLE_LINES[: draw(st.integers(1, len(SAMPLE_LINES)))])
    for _ in range(draw(st.integers(0, 6))):
        op = draw(st.sampled_from(["insert", "delete", "replace", "dup", "swap", "cut"]))
        i = draw(st.integers(0, len(lines) - 1)) if lines else 0
        if not lines:
            lines = [""]
        line = lines[i]
        j = draw(st.integers(0, len(line)))
        if op == "insert":
            lines[i] = line[:j] + draw(st.sampled_from(NASTY) | st.text(max_size=4)) + line[j:]
        elif op == "delete":
            lines[i] = line[:j] + line[j + draw(st.integers(1, 5)) :]
        elif op == "replace":
            cells = line.split(",")
            k = draw(st.integers(0, len(cells) - 1))
            cells[k] = draw(st.sampled_from(NASTY) | st.text(max_size=6))
            lines[i] = ",".join(cells)
        elif op == "dup":
            lines.insert(i, line)
        elif op == "swap" and len(lines) > 1:
            k = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[k] = lines[k], lines[i]
        elif op == "cut":
            lines = lines[: i + 1]
            lines[-1] = line[:j]
    return "\n".join(lines).encode("utf-8", errors="surrogatepass")


def _utf8(raw: bytes) -> bool:
    try:
        raw.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return True


@given(raw=mutated_csv() | st.binary(max_size=300))
def test_csv_reader_only_raises_its_own_error_and_invents_no_sample(tmp_path, raw):
    check_csv(tmp_path / "fuzz.csv", raw)


@pytest.mark.parametrize("raw", [b"\x80", "time [s],left_y [g]\n0,\xe9\n".encode("latin-1")])
def test_csv_reader_non_utf8_bytes_found_by_this_suite(tmp_path, raw):
    check_csv(tmp_path / "fuzz.csv", raw)  # a UnicodeDecodeError before the fix


LINE_PARTS = st.sampled_from(["1000", "0.25", "-1.5", "16.0", "16.5", ",", ";", " ", "\t", "*",
                              "*7F", "e", "-", ".", "1_0", "-0.", "nan", "inf", "#", "\r",
                              "\x00", "\xff", "1e400"])  # fmt: skip


@given(parts=st.lists(LINE_PARTS, max_size=16), noise=st.binary(max_size=8),
       time_field=st.sampled_from(["us", "ms", "s", "none"]), n=st.integers(1, 3))  # fmt: skip
def test_serial_line_parser_never_raises_and_invents_no_value(parts, noise, time_field, n):
    check_line("".join(parts).encode("latin-1") + noise, time_field, n)


@given(stream=st.binary(max_size=400), cuts=st.lists(st.integers(0, 400), max_size=10))
def test_line_splitter_is_chunking_invariant(stream, cuts):
    check_splitter(stream, [c for c in cuts if c <= len(stream)])


DEVICE_TIME = st.one_of(  # a glitched device time field (the parser gave a float)
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-10.0, 5000.0),
    st.sampled_from([0.0, 1e30, -1e30, 4294.967296, 1e10]),
)


@st.composite
def stamper_events(draw):
    """A mostly regular stream (device time = k / rate) with glitches, gaps and reboots."""
    rate_hz = draw(st.sampled_from([100.0, 256.0, 1000.0]))
    mode = draw(st.sampled_from(["device", "arrival"]))
    events, t = [], draw(st.floats(0.0, 4000.0))
    for _ in range(draw(st.integers(1, 200))):
        kind = draw(st.sampled_from(["ok"] * 8 + ["glitch", "gap", "reboot", "burst", "fast"]))
        step_ns = round(1e9 / rate_hz)
        if kind == "gap":
            pause = draw(st.floats(0.5, 20.0))
            t += pause
            step_ns += round(pause * 1e9)
        elif kind == "reboot":
            t = 0.0
        elif kind == "burst":
            step_ns = 0  # read in one go
        elif kind == "fast":  # device clock racing ahead of the host by up to 0.5 s a line
            t += draw(st.floats(0.0, 0.5))
        t += 1.0 / rate_hz
        device = t if kind != "glitch" else draw(DEVICE_TIME)
        events.append((None if mode == "arrival" else device, step_ns))
    return rate_hz, events


@given(stamper_events())
def test_stamper_stamps_increase_and_never_run_ahead_of_arrival(case):
    check_stamper(*case)


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory, bundled_sample):
    from busdoor_ros.core.bags import read_recording, write_bag

    rec = read_recording(bundled_sample.csv).select(None, 2.0)
    folder = tmp_path_factory.mktemp("fuzzbag") / "bag"
    write_bag(rec, folder)
    (mcap,) = folder.glob("*.mcap")
    return folder, mcap.read_bytes()


@given(data=st.data())
def test_damaged_bag_is_a_bag_error(small_bag, data):
    folder, original = small_bag
    raw = bytearray(original)
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["flip", "cut", "insert", "zero"]))
        i = data.draw(st.integers(0, len(raw) - 1))
        if op == "flip":
            raw[i] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "cut":
            del raw[i:]
        elif op == "insert":
            raw[i:i] = data.draw(st.binary(min_size=1, max_size=16))
        else:
            raw[i : i + 8] = bytes(8)
        if not raw:
            break
    try:
        check_bag(folder, bytes(raw))
    finally:
        (mcap,) = folder.glob("*.mcap")
        mcap.write_bytes(original)
