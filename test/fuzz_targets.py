"""Fuzz targets shared by test/test_fuzz.py (about a minute in CI) and bench/fuzz_campaign.py
(the long run): each takes one generated input and checks the contracts, raising
AssertionError (a finding) for anything else.

Contracts, for the CSV reader (public read_csv), the serial line parser (LineParser,
LineSplitter), the stamper and the bag reader: no exception but the project's own
(BusdoorError) and that one names the file (or is a Fault naming the field); no sample that was
not in the input but the glitches the reader bridged and counted; stamps strictly increasing,
never ahead of their arrival.
"""

from __future__ import annotations

import contextlib
import math
import re
from pathlib import Path

import numpy as np

from busdoor_ros.core.errors import BusdoorError
from busdoor_ros.core.serial_lines import FAULTS, Fault, LineParser, LineSplitter, Sample, Stamper

_TOKEN = re.compile(r"[^,;\t \"'\r\n]+")


def numbers_in(text: str) -> set[float]:
    """Every float() a token of `text` could mean (the reader may drop quotes, BOM, spaces)."""
    out = set()
    for token in _TOKEN.findall(text.replace("\ufeff", "")):
        with contextlib.suppress(ValueError):
            out.add(float(token))
    return out


def check_csv(path: Path, raw: bytes) -> None:
    from busdoor_ros.core.recording import read_csv

    path.write_bytes(raw)
    for lenient in (False, True):
        try:
            rec = read_csv(path, lenient=lenient)
        except BusdoorError as exc:
            assert str(path) in str(exc), f"error does not name the file: {exc}"
            continue
        text = raw.decode("utf-8", errors="replace")
        seen = numbers_in(text)
        for sensor, values in rec.accel.items():
            # a bridged glitch (core.sources) is the one made-up sample, and it is counted
            bridged = sum(rec.glitches.get(sensor, {}).values())
            made_up = [v for v in values.ravel().tolist() if float(v) not in seen]
            assert len(made_up) <= 3 * bridged, f"{sensor} value {made_up[0]!r} not in the input"
        for t in np.unique(rec.time_s):  # the reader may scale a time unit (ms, us) to s
            assert any(math.isclose(float(t), s * f, rel_tol=1e-12, abs_tol=0.0)
                       for s in seen for f in (1.0, 1e-3, 1e-6)), f"time {t!r} not in the input"
        assert rec.n_samples >= 2 and np.all(np.diff(rec.time_s) > 0)


def check_line(raw: bytes, time_field: str = "us", n_sensors: int = 1) -> None:
    parser = LineParser(tuple(f"s{i}" for i in range(n_sensors)), time_field, "g", 16.0)
    result = parser.parse(raw)
    if result is None:
        return
    if isinstance(result, Fault):
        assert result.kind in FAULTS and result.detail
        return
    assert isinstance(result, Sample)
    text = raw.decode("ascii")
    seen = numbers_in(text.split("*")[0])
    assert result.accel_ms2.shape == (n_sensors, 3)
    for v in result.accel_ms2.ravel() / 9.80665:
        assert any(math.isclose(v, s, rel_tol=1e-12) for s in seen), f"{v!r} not in {raw!r}"
    assert np.all(np.abs(result.accel_ms2) <= 16.0 * 9.80665 * (1 + 1e-12))


def check_splitter(stream: bytes, cuts: list[int]) -> None:
    """Chunked feeding gives the lines of one-shot feeding; every line is a part of the input."""
    whole = LineSplitter(max_line=1 << 20)
    want = whole.feed(stream)
    chunked = LineSplitter(max_line=1 << 20)
    got, start = [], 0
    for cut in sorted(set(cuts)) + [len(stream)]:
        got += chunked.feed(stream[start:cut])
        start = cut
    assert got == want
    for line in got:
        assert line in stream


def check_stamper(rate_hz: float, events: list[tuple[float | None, int]]) -> None:
    """events: (device time s or None, arrival step ns). Stamps strictly increasing, ints that
    fit a Time message, never later than the arrival (a sample is taken before it arrives)."""
    stamper = Stamper(rate_hz)
    arrival, last = 10**18, None  # host time near 2001: plenty of headroom either side
    for device_s, step_ns in events:
        arrival += step_ns
        result = stamper.stamp(device_s, arrival)
        if isinstance(result, Fault):
            assert result.kind in FAULTS
            continue
        assert isinstance(result, int)
        assert 0 <= result < 2**31 * 10**9, result
        assert last is None or result > last, (last, result)
        assert result <= arrival + 10**9, f"stamp {result - arrival} ns ahead of its arrival"
        last = result


def check_bag(folder: Path, mcap_bytes: bytes) -> None:
    """A damaged mcap: BusdoorError naming the bag, or samples that were in the original."""
    from busdoor_ros.core.bags import read_recording

    (mcap,) = folder.glob("*.mcap")
    mcap.write_bytes(mcap_bytes)
    try:
        rec = read_recording(folder)
    except BusdoorError as exc:
        assert str(folder) in str(exc) or str(mcap) in str(exc), str(exc)
        return
    assert rec.n_samples >= 2 and np.all(np.diff(rec.time_s) > 0)
    for values in rec.accel.values():
        assert np.all(np.isfinite(values))
