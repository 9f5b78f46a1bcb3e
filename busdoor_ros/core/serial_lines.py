"""Accelerometer samples from a line-oriented serial stream: parsing, fault classes, clock mapping.

One sample per line, fields separated by commas (or ';', tab, spaces):

    [time,] x,y,z [, x,y,z ...] [*HH]

time in us, ms or s (a microcontroller's `t_us,ax,ay,az`, or the recordings' CSV layout
`time, portal x,y,z, left x,y,z, right x,y,z`), or absent; one x,y,z group per sensor; an
optional NMEA-style checksum `*HH` (XOR of the bytes before '*') is verified when present.
Pure Python/numpy: the driver node is a thin shell around LineSplitter, LineParser and ClockMapper.
"""

from __future__ import annotations

import math
import re
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from busdoor_ros.core.errors import ParameterError, RecordingError
from busdoor_ros.core.recording import G_MS2, parse_units

TIME_FIELDS = {"us": 1e-6, "ms": 1e-3, "s": 1.0, "none": None}

# Fault classes, each counted separately by the driver.
TORN = "torn"  # two lines glued together (a middle part lost): fields like '0.10.5' or '1.2-0.3'
GARBLED = "garbled"  # bytes that are not text or not numbers, or a checksum mismatch
PARTIAL = "partial"  # an unterminated fragment: before the first newline after connecting,
#                      left in the buffer when the port vanished, or a runaway over max_line
FIELD_COUNT = "field_count"  # numbers, but not the expected count
OUT_OF_RANGE = "out_of_range"  # |value| beyond the sensor's range, or NaN/inf
TIME_BACKWARD = "time_backward"  # device time not increasing (duplicate, out of order, glitch)
TIME_JUMP = "time_jump"  # device time ahead of the stream and of the arrival times (a glitch)
FAULTS = (TORN, GARBLED, PARTIAL, FIELD_COUNT, OUT_OF_RANGE, TIME_BACKWARD, TIME_JUMP)

# A number as a data logger prints it; not Python's float() grammar, which also takes '1_0'
# (= 10), '-0.', '1.', ' 1', '0x..' is refused there anyway. nan/inf are numbers here and
# become OUT_OF_RANGE faults.
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d+)?|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:nan|inf|infinity)",
                     re.IGNORECASE)  # fmt: skip
_SPLIT = re.compile(r"\s*[,;\t]\s*|\s+")
_GLUED = re.compile(r"^[+-]?\d*\.\d*\.|\d[+-]\d|^[+-]?\d*\.?\d+[eE][+-]?\d+\.")


@dataclass(frozen=True)
class Sample:
    """One line: device time in s (None if the line has none) and (n_sensors, 3) accel in m/s^2."""

    device_time_s: float | None
    accel_ms2: np.ndarray


@dataclass(frozen=True)
class Fault:
    kind: str  # one of FAULTS
    detail: str  # what was wrong, for the log


class LineSplitter:
    """Bytes in, complete lines out; tracks fragments that never became a line.

    After (re)connecting the stream may start mid-line, so everything up to the first newline
    is discarded (a PARTIAL fault when it was not empty). Runaway input without a newline longer
    than max_line bytes is dropped as PARTIAL too.
    """

    def __init__(self, max_line: int = 512) -> None:
        self.max_line = max_line
        self._buffer = b""
        self._synced = False
        self.partial = 0

    def reset(self) -> None:
        """Port closed: an unterminated rest is a partial line; resynchronise on the next one."""
        if self._buffer.strip():
            self.partial += 1
        self._buffer = b""
        self._synced = False

    def feed(self, data: bytes) -> list[bytes]:
        self._buffer += data
        *lines, self._buffer = self._buffer.split(b"\n")
        if not self._synced and lines:
            first = lines.pop(0)
            self._synced = True
            if first.strip():
                self.partial += 1
        if len(self._buffer) > self.max_line:
            self.partial += 1
            self._buffer = b""
            self._synced = False
        return [line.rstrip(b"\r") for line in lines]


@dataclass
class LineParser:
    """Turns one line into a Sample or a Fault.

    sensors: names of the x,y,z groups on the line, in order.
    time_field: 'us', 'ms', 's' or 'none' (first field is the device time, or there is none).
    units: 'g' or 'm/s^2' of the values on the line.
    range_max: the sensor's full scale in `units`; |value| above it is OUT_OF_RANGE.
    """

    sensors: tuple[str, ...] = ("left",)
    time_field: str = "us"
    units: str = "g"
    range_max: float = 16.0

    def __post_init__(self) -> None:
        if not self.sensors:
            raise ParameterError("sensors: at least one sensor name is needed")
        if self.time_field not in TIME_FIELDS:
            raise ParameterError(f"time_field: {self.time_field!r}, use one of {list(TIME_FIELDS)}")
        try:
            self.units = parse_units(self.units, "units")
        except RecordingError as exc:  # a parameter here, not a file's header
            raise ParameterError(str(exc)) from None
        if not (self.range_max > 0 and math.isfinite(self.range_max)):
            raise ParameterError(f"range_max: must be a positive number, got {self.range_max!r}")
        self._scale = G_MS2 if self.units == "g" else 1.0
        self._time_scale = TIME_FIELDS[self.time_field]
        self.n_fields = (self._time_scale is not None) + 3 * len(self.sensors)

    def parse(self, raw: bytes) -> Sample | Fault | None:
        """A Sample, a Fault, or None for a blank, comment ('#') or header line (all names)."""
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            return Fault(GARBLED, f"non-ASCII bytes in {raw[:40]!r}")
        if not line or line.startswith("#"):
            return None
        if "*" in line:
            line, fault = _check_sum(line)
            if fault:
                return fault
        cells = [c for c in _SPLIT.split(line) if c]
        if not cells:  # separators only (',', ' ; ')
            return Fault(FIELD_COUNT, f"0 fields, expected {self.n_fields} in {line[:60]!r}")
        if cells[0][0].isalpha() and not any(map(_is_float, cells)):
            return None  # a header row such as 'time [s],portal_x [g],...'
        if all(map(_is_float, cells)):
            values = [float(c) for c in cells]
        else:
            bad = next(c for c in cells if not _is_float(c))
            kind = TORN if _GLUED.search(bad) else GARBLED
            return Fault(kind, f"field {bad!r} is not a number in {line[:60]!r}")
        if len(values) != self.n_fields:
            return Fault(FIELD_COUNT, f"{len(values)} fields, expected {self.n_fields}")
        bad = [v for v in values if not math.isfinite(v)]
        if bad:
            return Fault(OUT_OF_RANGE, f"non-finite value {bad[0]!r}")
        if self._time_scale is None:
            time_s, accel = None, values
        else:
            time_s, accel = values[0] * self._time_scale, values[1:]
        if max(abs(v) for v in accel) > self.range_max:
            worst = max(accel, key=abs)
            return Fault(OUT_OF_RANGE, f"{worst!r} {self.units} beyond range +-{self.range_max}")
        array = np.array(accel, dtype=np.float64).reshape(len(self.sensors), 3) * self._scale
        return Sample(time_s, array)


def _is_float(cell: str) -> bool:
    return _NUMBER.fullmatch(cell) is not None


def _check_sum(line: str) -> tuple[str, Fault | None]:
    body, _, tail = line.rpartition("*")
    try:
        expected = int(tail, 16)
    except ValueError:
        return body, Fault(GARBLED, f"checksum {tail!r} is not hex")
    actual = 0
    for byte in body.encode("ascii"):
        actual ^= byte
    if actual != expected or len(tail) != 2:
        return body, Fault(GARBLED, f"checksum {tail} != computed {actual:02X}")
    return body, None


def with_checksum(line: str) -> str:
    """`line*HH` as a device (or a test) writes it."""
    total = 0
    for byte in line.encode("ascii"):
        total ^= byte
    return f"{line}*{total:02X}"


# ---------------------------------------------------------------- clocks


@dataclass
class ClockMapper:
    """Maps device time (s) to host time (ns), estimating and correcting the drift between them.

    Host arrival = device time mapped + a latency that is never negative but jitters (USB frames,
    batched reads, scheduling). The lower envelope of offset = arrival - device time is the
    clock relation: per block of block_s device seconds the minimum offset is kept, and a line
    fitted through the last n_blocks minima gives offset and drift. The published mapping is a
    line that follows that estimate by slewing: its slope stays within max_slew of the estimated
    rate, so stamps are continuous, strictly increasing and their rate right; only an error above
    step_s (start, device reboot) is corrected by a jump, and never backward past the last stamp.

    Without device time (arrival mode) the driver feeds k / nominal rate as device time; the
    fitted drift is then the device's true rate against its nominal one.
    """

    block_s: float = 1.0
    n_blocks: int = 60
    min_fit_span_s: float = 2.0
    max_drift: float = 0.02
    max_slew: float = 5e-4
    step_s: float = 0.1
    _blocks: deque = field(default_factory=deque, init=False, repr=False)
    _block_start: float | None = field(default=None, init=False, repr=False)
    _block_min: tuple[float, float] | None = field(default=None, init=False, repr=False)
    _line: tuple[float, float, float] | None = field(default=None, init=False, repr=False)
    _last_ns: int | None = field(default=None, init=False, repr=False)
    drift: float = field(default=0.0, init=False)  # host seconds per device second - 1

    def reset(self) -> None:
        """Device clock restarted: forget the relation (stamps still never go backward)."""
        self._blocks.clear()
        self._block_start = None
        self._block_min = None
        self._line = None
        self.drift = 0.0

    def stamp_ns(self, device_s: float, arrival_ns: int) -> int:
        offset_s = arrival_ns * 1e-9 - device_s
        self._observe(device_s, offset_s)
        if self._line is None:
            self._line = (device_s, offset_s, 0.0)  # anchor: first sample, nominal rate
        anchor_dev, anchor_off, slope = self._line
        mapped_ns = round((device_s + anchor_off + slope * (device_s - anchor_dev)) * 1e9)
        if self._last_ns is not None and mapped_ns <= self._last_ns:
            mapped_ns = self._last_ns + 1  # only after a reset or a jump; keeps stamps monotonic
        self._last_ns = mapped_ns
        return mapped_ns

    def predict_ns(self, device_s: float) -> int | None:
        """The stamp device_s would get now (no state change); None before the first sample."""
        if self._line is None:
            return None
        anchor_dev, anchor_off, slope = self._line
        return round((device_s + anchor_off + slope * (device_s - anchor_dev)) * 1e9)

    def _observe(self, device_s: float, offset_s: float) -> None:
        if self._block_start is None:
            self._block_start = device_s
        if device_s - self._block_start >= self.block_s:
            if self._block_min is not None:
                self._blocks.append(self._block_min)
                while len(self._blocks) > self.n_blocks:
                    self._blocks.popleft()
                self._update(device_s)
            self._block_start, self._block_min = device_s, None
        if self._block_min is None or offset_s < self._block_min[1]:
            self._block_min = (device_s, offset_s)

    def estimate(self) -> tuple[float, float] | None:
        """(offset at the newest block minimum in s, drift) from the block minima, if any."""
        if not self._blocks:
            return None
        dev = np.array([b[0] for b in self._blocks])
        off = np.array([b[1] for b in self._blocks])
        drift = 0.0
        if dev[-1] - dev[0] >= self.min_fit_span_s:
            drift = float(np.polyfit(dev - dev[-1], off, 1)[0])
            drift = min(max(drift, -self.max_drift), self.max_drift)
            # Intercept from the lower envelope, not the mean: shift the line to the lowest point.
            intercept = float(np.min(off - drift * (dev - dev[-1])))
        else:
            intercept = float(np.min(off))
        return intercept, drift

    def _update(self, device_s: float) -> None:
        if self._line is None:
            return
        anchor_dev, anchor_off, slope = self._line
        current = anchor_off + slope * (device_s - anchor_dev)
        newest_dev, newest_off = self._blocks[-1]
        if abs(newest_off - (anchor_off + slope * (newest_dev - anchor_dev))) > self.step_s:
            # Host clock stepped (or device restarted unnoticed): old minima no longer apply.
            self._blocks = deque([self._blocks[-1]])
        intercept, drift = self.estimate()
        target = intercept + drift * (device_s - newest_dev)  # estimated offset now
        error = target - current
        if abs(error) > self.step_s:
            self._line = (device_s, target, drift)
        else:
            # Slew: close the error over ~2 blocks with the slope bounded around the estimate.
            correction = min(max(error / (2 * self.block_s), -self.max_slew), self.max_slew)
            self._line = (device_s, current, drift + correction)
        self.drift = drift


class Stamper:
    """Host stamps (ns) for one stream: device time when lines carry it, else arrival time.

    Device time: unwrapped (a 32-bit microsecond counter wraps every 4294.967296 s), then
    checked against the stream so far. A line continues the stream when its device time is
    later than the last accepted one by at most jump_s, or by more but matched by the host
    arrival times within jump_s (the port was gone or silent and the device kept counting).
    Any other line (a glitched field: 1e30, +1000 s, one line 5 s back, a duplicate) is a fault,
    TIME_JUMP forward or TIME_BACKWARD otherwise, and costs that line only: the stream goes on
    from the last good line. A new time line is believed only when confirm_lines lines in a row
    agree with each other and not with the stream: then it is a device reboot (time went back)
    or a device clock step (forward), the mapper is reset and the stream goes on from there
    (the confirm_lines - 1 lines before were counted as faults). A line whose stamp would lie
    more than jump_s after its own arrival (a device clock racing ahead) does not continue the
    stream either. A device time beyond
    max_device_s (or not finite) is OUT_OF_RANGE: it cannot be mapped to ns.
    Arrival mode: line k has device time k / rate_hz, every line counting
    (faulty ones too, they took their slot); a pause in arrivals longer than gap_s (lines lost
    while the port was gone or silent) advances k by the elapsed periods.
    Either way ClockMapper turns device time into host time with the drift corrected.
    """

    def __init__(
        self,
        rate_hz: float,
        *,
        wrap_s: float | None = 2**32 * 1e-6,
        jump_s: float = 0.5,
        confirm_lines: int = 3,
        max_device_s: float = 1e10,
        gap_s: float = 0.5,
        mapper: ClockMapper | None = None,
    ) -> None:
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ParameterError(f"rate_hz: must be a positive number, got {rate_hz!r}")
        if not (jump_s > 0 and math.isfinite(jump_s)):
            raise ParameterError(f"jump_s: must be a positive number, got {jump_s!r}")
        if confirm_lines < 2:
            raise ParameterError(f"confirm_lines: must be >= 2, got {confirm_lines!r}")
        self.period_s = 1.0 / rate_hz
        self.wrap_s, self.jump_s, self.gap_s = wrap_s, jump_s, gap_s
        self.confirm_lines, self.max_device_s = confirm_lines, max_device_s
        self.mapper = mapper or ClockMapper()
        self.reboots = 0  # device time restarted (confirmed by confirm_lines lines)
        self.clock_steps = 0  # device time stepped forward (confirmed), no arrival gap
        self.wraps = 0
        self._wrap_offset_s = 0.0
        self._last_device_s: float | None = None
        self._last_device_arrival_ns = 0
        self._candidate: tuple[float, int, int] | None = None  # device s, arrival ns, lines
        self._k = -1
        self._last_arrival_ns: int | None = None

    def stamp(self, device_s: float | None, arrival_ns: int) -> int | Fault:
        if device_s is None:
            return self.mapper.stamp_ns(self._slot(arrival_ns) * self.period_s, arrival_ns)
        if not (math.isfinite(device_s) and abs(device_s) <= self.max_device_s):
            return Fault(OUT_OF_RANGE, f"device time {device_s!r} s beyond +-{self.max_device_s}")
        last = self._last_device_s
        if last is None:
            return self._accept(device_s, arrival_ns)
        unwrapped = device_s + self._wrap_offset_s
        if self._continues(last, self._last_device_arrival_ns, unwrapped, arrival_ns) and (
            self._not_ahead(unwrapped, arrival_ns)
        ):
            return self._accept(unwrapped, arrival_ns)
        if self.wrap_s and self._continues(
            last, self._last_device_arrival_ns, unwrapped + self.wrap_s, arrival_ns
        ):
            self._wrap_offset_s += self.wrap_s
            self.wraps += 1
            return self._accept(unwrapped + self.wrap_s, arrival_ns)
        # Not the stream: a glitch, or the first lines of a new time line (reboot, clock step).
        cand = self._candidate
        if cand is not None and self._continues(cand[0], cand[1], device_s, arrival_ns):
            lines = cand[2] + 1
            if lines >= self.confirm_lines:
                if device_s < last:
                    self.reboots += 1
                else:
                    self.clock_steps += 1
                self._wrap_offset_s = 0.0
                self.mapper.reset()
                return self._accept(device_s, arrival_ns)
            self._candidate = (device_s, arrival_ns, lines)
        else:
            self._candidate = (device_s, arrival_ns, 1)
        kind = TIME_BACKWARD if unwrapped <= last else TIME_JUMP
        return Fault(kind, f"device time {device_s!r} s after {last - self._wrap_offset_s!r} s")

    def _continues(self, last_s: float, last_ns: int, device_s: float, arrival_ns: int) -> bool:
        step_s = device_s - last_s
        if step_s <= 0:
            return False
        return step_s <= self.jump_s or abs(step_s - (arrival_ns - last_ns) * 1e-9) <= self.jump_s

    def _not_ahead(self, device_s: float, arrival_ns: int) -> bool:
        """A sample is taken before it arrives: a stamp more than jump_s after its arrival
        means the device clock races ahead of the host (found by the fuzz campaign)."""
        predicted = self.mapper.predict_ns(device_s)
        return predicted is None or predicted - arrival_ns <= self.jump_s * 1e9

    def _accept(self, device_s: float, arrival_ns: int) -> int:
        self._last_device_s, self._last_device_arrival_ns = device_s, arrival_ns
        self._candidate = None
        return self.mapper.stamp_ns(device_s, arrival_ns)

    def skip(self, arrival_ns: int) -> None:
        """A line that gave no sample still took its slot (arrival mode)."""
        self._slot(arrival_ns)

    def _slot(self, arrival_ns: int) -> int:
        if self._last_arrival_ns is None:
            self._k = 0
        else:
            elapsed_s = (arrival_ns - self._last_arrival_ns) * 1e-9
            self._k += max(1, round(elapsed_s / self.period_s)) if elapsed_s > self.gap_s else 1
        self._last_arrival_ns = arrival_ns
        return self._k
