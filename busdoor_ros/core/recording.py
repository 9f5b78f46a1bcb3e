"""The Recording type and the thesis' CSV layout (time, then portal, left, right x/y/z in g)."""

from __future__ import annotations

import bisect
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from busdoor_ros.core.align import fit_clock
from busdoor_ros.core.errors import RecordingError
from busdoor_ros.core.outputs import atomic_output

G_MS2 = 9.80665  # standard gravity, m/s^2 per g
SENSORS = ("portal", "left", "right")  # thesis order: bus portal, left and right door frame
AXES = ("x", "y", "z")
UNITS = ("g", "m/s^2")
_UNIT_ALIASES = {"g": "g", "m/s^2": "m/s^2", "m/s2": "m/s^2", "ms2": "m/s^2", "m/s**2": "m/s^2"}


def parse_units(units: str, where: str = "units") -> str:
    """Canonical unit name ('g' or 'm/s^2') or a RecordingError naming `where`."""
    canonical = _UNIT_ALIASES.get(units.strip().lower())
    if canonical is None:
        raise RecordingError(f"{where}: unknown acceleration unit {units!r}; use 'g' or 'm/s^2'")
    return canonical


@dataclass
class Recording:
    """Synchronous tri-axial accelerations of named sensors.

    time_s: (n,) strictly increasing sample times in s.
    accel: sensor name -> (n, 3) array of x, y, z accelerations in `units`.
    units: 'g' or 'm/s^2' (kept as read, so that writing back is exact).
    source: where the data came from (file path, 'sim(seed=...)', ...).
    skipped_rows: reason -> count of input rows a lenient reader dropped.
    """

    time_s: np.ndarray
    accel: dict[str, np.ndarray]
    units: str = "g"
    source: str = ""
    skipped_rows: dict[str, int] = field(default_factory=dict)
    # sensor -> how its stream met the common time grid (core.align.StreamReport as a dict)
    alignment: dict[str, dict] = field(default_factory=dict)
    # sensor -> reason -> isolated bad samples bridged like dropped ones (core.sources)
    glitches: dict[str, dict[str, int]] = field(default_factory=dict)
    excluded: dict[str, str] = field(default_factory=dict)  # sensor -> why it was left out
    axes: dict[str, str] = field(default_factory=dict)  # sensor -> door normal given (with_axes)
    ignored_files: dict[str, str] = field(default_factory=dict)  # a sensor folder's other files

    def __post_init__(self) -> None:
        self.time_s = np.asarray(self.time_s, dtype=np.float64)
        self.units = parse_units(self.units)
        n = self.time_s.shape[0]
        for name, values in self.accel.items():
            values = np.asarray(values, dtype=np.float64)
            if values.shape != (n, 3):
                raise RecordingError(
                    f"{self.source or 'recording'}: sensor {name!r} has shape {values.shape}, "
                    f"expected ({n}, 3) for x, y, z"
                )
            self.accel[name] = values

    @property
    def sensors(self) -> tuple[str, ...]:
        return tuple(self.accel)

    @property
    def n_samples(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0]) if self.n_samples > 1 else 0.0

    @property
    def fs_hz(self) -> float:
        """Sample rate from a line through the stamps (core.align.fit_clock): robust to
        jitter, gaps and a coarse stamp clock, which the median step is not."""
        if self.n_samples < 2:
            raise RecordingError(f"{self.source or 'recording'}: fewer than 2 samples, no rate")
        key = (self.n_samples, float(self.time_s[0]), float(self.time_s[-1]))
        cached = self.__dict__.get("_fs_cache")
        if cached is None or cached[0] != key:
            cached = (key, fit_clock(stamps_ns(self.time_s)).rate_hz)
            self.__dict__["_fs_cache"] = cached
        return cached[1]

    def _like(self, time_s, accel, units=None) -> Recording:
        """A Recording with this one's source and reading report (skips, grid, glitches)."""
        rec = Recording(time_s, accel, units or self.units, self.source, dict(self.skipped_rows))
        rec.alignment, rec.glitches, rec.excluded = self.alignment, self.glitches, self.excluded
        rec.axes, rec.ignored_files = self.axes, self.ignored_files
        return rec

    def take(self, index) -> Recording:
        """The samples at `index` (a slice or mask), with this one's reading report."""
        return self._like(self.time_s[index], {n: v[index] for n, v in self.accel.items()})

    def accel_ms2(self, sensor: str) -> np.ndarray:
        """(n, 3) accelerations of `sensor` in m/s^2."""
        values = self._sensor(sensor)
        return values * G_MS2 if self.units == "g" else values

    def axis_ms2(self, sensor: str, axis: str = "y") -> np.ndarray:
        """One axis of one sensor in m/s^2."""
        return self.accel_ms2(sensor)[:, _axis_index(axis)]

    def in_units(self, units: str) -> Recording:
        """The same recording expressed in `units` (exact inverse of the forward conversion)."""
        units = parse_units(units)
        if units == self.units:
            return self
        convert = g_to_ms2 if units == "m/s^2" else ms2_to_g
        accel = {name: convert(values) for name, values in self.accel.items()}
        return self._like(self.time_s, accel, units)

    def select(self, t0_s: float | None = None, t1_s: float | None = None) -> Recording:
        """Samples with t0_s <= t < t1_s (None = open end)."""
        keep = np.ones(self.n_samples, dtype=bool)
        if t0_s is not None:
            keep &= self.time_s >= t0_s
        if t1_s is not None:
            keep &= self.time_s < t1_s
        return self.take(keep)

    def with_axes(self, axes: dict[str, str]) -> Recording:
        """The door normal of each sensor in `axes` ('-x', 'z', ...) made its y axis, the old
        y taking that axis' place; for sensors mounted another way round (or another driver's
        frame)."""
        accel = dict(self.accel)
        for sensor, spec in axes.items():
            values = self._sensor(sensor)
            sign = -1.0 if spec.strip().startswith("-") else 1.0
            axis = spec.strip().lstrip("+-")
            i = _axis_index(axis)
            out = values.copy()
            out[:, 1] = sign * values[:, i]
            if i != 1:
                out[:, i] = values[:, 1]
            accel[sensor] = out
        rec = self._like(self.time_s, accel)
        rec.axes = {**self.axes, **axes}
        return rec

    def _sensor(self, sensor: str) -> np.ndarray:
        try:
            return self.accel[sensor]
        except KeyError:
            raise RecordingError(
                f"{self.source or 'recording'}: no sensor {sensor!r}; has {list(self.accel)}"
            ) from None


def _axis_index(axis: str) -> int:
    try:
        return AXES.index(axis)
    except ValueError:
        raise RecordingError(f"axis must be one of {AXES}, got {axis!r}") from None


def g_to_ms2(values_g: np.ndarray) -> np.ndarray:
    return np.asarray(values_g, dtype=np.float64) * G_MS2


def ms2_to_g(values_ms2: np.ndarray) -> np.ndarray:
    """m/s^2 -> g, the exact inverse of g_to_ms2 on the values it produces.

    For v = g_to_ms2(x), of the floats y with g_to_ms2(y) == v the one with the shortest decimal
    is taken, so a value read from a CSV with a few decimals comes back as the value read.
    """
    v = np.asarray(values_ms2, dtype=np.float64)
    y = v / G_MS2
    down, up = np.nextafter(y, -np.inf), np.nextafter(y, np.inf)
    ambiguous = (y * G_MS2 != v) | (down * G_MS2 == v) | (up * G_MS2 == v)
    out = y.copy()
    for i in np.flatnonzero(ambiguous):
        hits = [c for c in (y.flat[i], down.flat[i], up.flat[i]) if c * G_MS2 == v.flat[i]]
        if hits:
            out.flat[i] = min(hits, key=lambda c: len(repr(float(c))))
    return out


def stamps_ns(time_s: np.ndarray) -> np.ndarray:
    """Seconds -> integer nanoseconds; exact for times with at most 9 decimals."""
    return np.round(np.asarray(time_s, dtype=np.float64) * 1e9).astype(np.int64)


def time_s_from_ns(ns: np.ndarray) -> np.ndarray:
    """Inverse of stamps_ns: one correctly rounded division gives back the CSV's own float."""
    return np.asarray(ns, dtype=np.int64) / 1e9


# ---------------------------------------------------------------- CSV

THESIS_COLUMNS = ("time",) + tuple(f"{s}_{a}" for s in SENSORS for a in AXES)
_HEADER_CELL = re.compile(r"^\s*([A-Za-z][\w]*?)\s*(?:\[([^\]]+)\])?\s*$")
_TIME_NAMES = {"time", "t", "time_s", "timestamp"}
_TIME_UNITS_S = {"s": 1.0, "sec": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9}
_LATEST_PLAUSIBLE_S = 32503680000.0  # 3000-01-01 in epoch seconds: later stamps are not seconds


@dataclass
class _Layout:
    time_col: int | None  # None: every sensor has its own clock (clocks)
    columns: dict[str, list[int]]  # sensor -> column indices of x, y, z
    units: str | None  # from the header, if it says
    names: list[str]  # every column's display name, for messages
    time_scale_s: float = 1.0  # seconds per unit of the time column (header 'time [ms]': 1e-3)
    clocks: dict[str, tuple[int, float]] = field(default_factory=dict)  # '<sensor>_time' cols


def read_csv(
    path: str | Path,
    units: str | None = None,
    *,
    lenient: bool = False,
    check_units: bool = True,
) -> Recording:
    """Read a recording in the thesis' CSV layout or with a header naming its columns.

    Without a header the file must have the thesis' 10 columns (time, portal/left/right x,y,z).
    A header names `time` and `<sensor>_<axis>` columns in any order, optionally with a unit
    (`left_y [g]`, `time [ms]`), or `<sensor>_time` columns when every sensor stamps its own
    time. `units` must agree with the header's; where neither says, 'g' (the thesis' unit) is
    assumed only for the headerless thesis layout, otherwise it is an error. Time is in s
    unless the header says s, ms, us or ns. A UTF-8 BOM, double-quoted cells and one trailing
    delimiter per line are accepted.

    The file's syntax is strict: a ragged or non-numeric row, a time that is not finite or not
    strictly increasing raises a RecordingError naming it; lenient=True skips such rows (the
    fewest that leave time strictly increasing) and counts them in `skipped_rows`. A value
    that is NaN or inf is a glitch of the sample, not of the file: bridged and counted by
    core.sources.assemble, which every source goes through (clock fit, gaps, alignment).

    The numbers go through numpy's C parser; when it refuses the file, the row-by-row parser
    runs instead, to name the first bad row (or, lenient, to skip and count every bad row).
    """
    from busdoor_ros.core.sources import SensorSamples, assemble  # cycle: sources reads Recording

    path = Path(path)
    lines = _read_lines(path)
    delimiter = _sniff_delimiter(lines)
    first = next((i for i, line in enumerate(lines) if line.strip()), None)
    if first is None:
        raise RecordingError(f"{path}: empty file, no rows")
    cells = _split(lines[first], delimiter)
    has_header = not _is_number(cells[0])
    layout = _header_layout(path, cells) if has_header else _thesis_layout(path, len(cells))
    units = _resolve_units(path, units, layout.units, has_header)
    data_start = first + 1 if has_header else first
    time_cols = [layout.time_col] if layout.time_col is not None else []
    time_cols += [col for col, _ in layout.clocks.values()]
    table = _fast_table(lines, data_start, delimiter, len(layout.names), time_cols)
    skipped: dict[str, int] = {}
    if table is None:
        table, skipped = _parse_rows(path, lines, data_start, delimiter, layout, lenient,
                                     time_cols)  # fmt: skip
    if table.shape[0] == 0:
        raise RecordingError(f"{path}: no data rows after the header")
    if layout.clocks:
        samples = {
            s: SensorSamples(stamps_ns(table[:, layout.clocks[s][0]] * layout.clocks[s][1]),
                             table[:, cols], units, str(path))
            for s, cols in layout.columns.items()
        }  # fmt: skip
    else:
        time_s = table[:, layout.time_col] * layout.time_scale_s
        _check_time_scale(path, time_s, layout)
        time_s, table, dropped = _check_time(path, time_s, table, data_start, lenient)
        for reason, count in dropped.items():
            skipped[reason] = skipped.get(reason, 0) + count
        if time_s.size < 2:
            raise RecordingError(f"{path}: only {time_s.size} data row, need at least 2")
        stamps = stamps_ns(time_s)
        samples = {s: SensorSamples(stamps, table[:, cols], units, str(path), time_s)
                   for s, cols in layout.columns.items()}  # fmt: skip
    rec = assemble(samples, str(path), lenient, skipped, own_clocks=bool(layout.clocks))
    if check_units:
        _check_unit_plausibility(path, rec, layout)
    return rec


def _read_lines(path: Path) -> list[str]:
    """The file's lines (UTF-8, BOM dropped); a byte that is not UTF-8 is named by row."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        row = raw.count(b"\n", 0, exc.start) + 1
        col = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        raise RecordingError(
            f"{path}: row {row}: byte 0x{raw[exc.start]:02x} at character {col} is not UTF-8 "
            "text (a binary file, or another encoding: save the CSV as UTF-8)"
        ) from None
    return text.splitlines()


def _fast_table(lines: list[str], start: int, delimiter: str | None, n_cols: int, time_cols):
    """The data rows as an (n, n_cols) float array through numpy's C parser, or None when the
    file needs the row-by-row parser (a ragged or non-numeric row, a non-finite time, blank
    lines)."""
    body = lines[start:]
    if not any(line.strip() for line in body):
        return None  # no rows: numpy would warn; the row parser says so in the file's words
    if delimiter is not None and body and body[0].endswith(delimiter):  # trailing delimiters
        body = [line[:-1] if line.endswith(delimiter) else line for line in body]
    try:
        table = np.loadtxt(
            body, delimiter=delimiter, dtype=np.float64, ndmin=2, comments=None,
            quotechar='"' if delimiter else None,
        )
    except ValueError:
        return None
    if table.shape[1] != n_cols or not np.isfinite(table[:, time_cols]).all():
        return None
    return table


def _check_time_scale(path: Path, time_s: np.ndarray, layout: _Layout) -> None:
    """Stamps after the year 3000 are not seconds: name the unit they look like."""
    latest = float(np.max(np.abs(time_s)))
    if latest <= _LATEST_PLAUSIBLE_S:
        return
    guess = next((u for u, f in (("ms", 1e3), ("us", 1e6), ("ns", 1e9))
                  if latest / f <= _LATEST_PLAUSIBLE_S), None)
    name = layout.names[layout.time_col]
    hint = f"epoch {guess}: name the column 'time [{guess}]'" if guess else "no time unit"
    raise RecordingError(
        f"{path}: column {layout.time_col + 1} ({name}): time {latest:.6g} s is after the year "
        f"3000; the stamps look like {hint}"
        + (" (times in the header's unit are converted to s)" if guess else "")
    )


def write_csv(rec: Recording, path: str | Path, units: str | None = None) -> None:
    """Write `rec` with a header naming columns and units; floats in shortest round-trip form."""
    out = rec.in_units(units) if units else rec
    unit = out.units
    header = ["time [s]"] + [f"{s}_{a} [{unit}]" for s in out.sensors for a in AXES]
    columns = [out.time_s] + [out.accel[s][:, i] for s in out.sensors for i in range(3)]
    rows = zip(*(c.tolist() for c in columns), strict=True)
    with atomic_output(path) as tmp, tmp.open("w") as handle:  # temp + rename: never half a CSV
        handle.write(",".join(header) + "\n")
        handle.writelines(",".join(map(repr, row)) + "\n" for row in rows)


def _sniff_delimiter(lines: list[str]) -> str | None:
    sample = next((line for line in lines if line.strip()), "")
    for delimiter in (",", ";", "\t"):
        if delimiter in sample:
            return delimiter
    return None  # whitespace


def _split(line: str, delimiter: str | None) -> list[str]:
    """Cells of a line, whitespace and one pair of double quotes stripped; one trailing
    delimiter (an empty last cell) is dropped."""
    if not delimiter:
        return [_unquote(c) for c in line.split()]
    cells = [_unquote(c) for c in line.split(delimiter)]
    if len(cells) > 1 and cells[-1] == "" and line.rstrip().endswith(delimiter):
        cells.pop()
    return cells


def _unquote(cell: str) -> str:
    cell = cell.strip()
    if len(cell) >= 2 and cell[0] == cell[-1] == '"':
        return cell[1:-1].strip()
    return cell


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _thesis_layout(path: Path, n_columns: int) -> _Layout:
    if n_columns != len(THESIS_COLUMNS):
        kind = "missing" if n_columns < len(THESIS_COLUMNS) else "extra"
        raise RecordingError(
            f"{path}: row 1: {kind} columns: found {n_columns}, the thesis layout has "
            f"{len(THESIS_COLUMNS)} ({', '.join(THESIS_COLUMNS)}); "
            "add a header row naming the columns for another layout or a subset of sensors"
        )
    columns = {s: [1 + 3 * i + j for j in range(3)] for i, s in enumerate(SENSORS)}
    return _Layout(0, columns, None, list(THESIS_COLUMNS))


def _header_layout(path: Path, cells: list[str]) -> _Layout:
    time_col, units, names, time_scale = None, set(), [], 1.0
    found: dict[str, dict[str, int]] = {}
    clocks: dict[str, tuple[int, float]] = {}
    for col, cell in enumerate(cells):
        match = _HEADER_CELL.match(cell)
        where = f"{path}: row 1, column {col + 1} ({cell!r})"
        if not match:
            raise RecordingError(f"{where}: header cell is not 'name' or 'name [unit]'")
        name, unit = match.group(1).lower(), match.group(2)
        names.append(name)
        if name in _TIME_NAMES:
            if time_col is not None:
                raise RecordingError(f"{where}: a second time column")
            time_col, time_scale = col, _time_scale(where, unit)
            continue
        sensor, _, axis = name.rpartition("_")
        if sensor and axis == "time":  # this sensor's own clock (a logger stamping each)
            if sensor in clocks:
                raise RecordingError(f"{where}: column {name!r} appears twice")
            clocks[sensor] = (col, _time_scale(where, unit))
            continue
        if not sensor or axis not in AXES:
            raise RecordingError(f"{where}: expected 'time', '<sensor>_time' or '<sensor>_<x|y|z>'")
        if axis in found.setdefault(sensor, {}):
            raise RecordingError(f"{where}: column {name!r} appears twice")
        found[sensor][axis] = col
        if unit:
            units.add(parse_units(unit, where))
    if time_col is None and not clocks:
        raise RecordingError(f"{path}: row 1: header has no time column (name it 'time')")
    unclocked = sorted(set(found) - set(clocks)) if clocks else []
    if unclocked:
        raise RecordingError(
            f"{path}: row 1: sensors stamp their own time ('<sensor>_time'), but "
            f"{', '.join(unclocked)} has no such column"
        )
    if not found:
        raise RecordingError(f"{path}: row 1: header names no '<sensor>_<axis>' column")
    for sensor, axes in found.items():
        missing = [f"{sensor}_{a}" for a in AXES if a not in axes]
        if missing:
            raise RecordingError(f"{path}: row 1: missing column(s) {', '.join(missing)}")
    if len(units) > 1:
        raise RecordingError(f"{path}: row 1: header mixes units {sorted(units)}")
    columns = {s: [axes[a] for a in AXES] for s, axes in found.items()}
    return _Layout(
        None if clocks else time_col, columns, units.pop() if units else None, names, time_scale,
        clocks,
    )


def _time_scale(where: str, unit: str | None) -> float:
    if unit is None:
        return 1.0
    scale = _TIME_UNITS_S.get(unit.strip().lower())
    if scale is None:
        raise RecordingError(f"{where}: unknown time unit {unit.strip()!r}; use s, ms, us or ns")
    return scale


def _resolve_units(path: Path, option: str | None, header: str | None, has_header: bool) -> str:
    option = parse_units(option, "units option") if option else None
    if option and header and option != header:
        raise RecordingError(f"{path}: header says units {header!r} but {option!r} was asked for")
    chosen = option or header
    if chosen is None:
        if has_header:
            raise RecordingError(
                f"{path}: row 1: the header gives no unit; say 'g' or 'm/s^2' "
                "(option --units, or 'left_y [g]' in the header)"
            )
        chosen = "g"  # the thesis layout is defined in g (DESIGN.md, app. A)
    return chosen


def _parse_rows(path, lines, start, delimiter, layout, lenient, time_cols):
    n_cols = len(layout.names)
    rows, skipped = [], {}

    def skip(reason: str, message: str) -> None:
        if not lenient:
            raise RecordingError(message)
        skipped[reason] = skipped.get(reason, 0) + 1

    for line_no in range(start, len(lines)):
        line = lines[line_no]
        if not line.strip():
            continue
        where = f"{path}: row {line_no + 1}"
        cells = _split(line, delimiter)
        if len(cells) != n_cols:
            kind = "missing" if len(cells) < n_cols else "extra"
            message = f"{where}: {kind} columns: {len(cells)} cells, expected {n_cols}"
            skip(f"{kind} columns", message)
            continue
        try:
            values = [float(c) for c in cells]
        except ValueError:
            col = next(i for i, c in enumerate(cells) if not _is_number(c))
            skip(
                "non-numeric",
                f"{where}, column {col + 1} ({layout.names[col]}): not a number: {cells[col]!r}",
            )
            continue
        bad = [i for i in time_cols if not math.isfinite(values[i])]  # a sample's: a glitch
        if bad:
            col = bad[0]
            skip(
                "time NaN or inf",
                f"{where}, column {col + 1} ({layout.names[col]}): {cells[col]} is not finite",
            )
            continue
        rows.append(values)
    table = np.array(rows, dtype=np.float64).reshape(-1, n_cols)
    return table, skipped


def _check_time(path, time_s, table, start, lenient):
    """Time strictly increasing; lenient mode drops the fewest rows that make it so (a glitched
    stamp costs its own row, not every row after it), counted by what was wrong with them."""
    dropped: dict[str, int] = {}
    steps = np.diff(time_s)
    if np.all(steps > 0):
        return time_s, table, dropped
    if not lenient:
        i = int(np.flatnonzero(steps <= 0)[0]) + 1
        what = "duplicated stamp" if steps[i - 1] == 0 else "time not strictly increasing"
        raise RecordingError(
            f"{path}: data row {i + 1} (line {start + i + 1}), column time: {what}: "
            f"{float(time_s[i])!r} after {float(time_s[i - 1])!r}"
        )
    keep = _longest_increasing(time_s)
    kept = np.flatnonzero(keep)
    for i in np.flatnonzero(~keep):  # judged against the kept rows around it
        j = int(np.searchsorted(kept, i))
        before = time_s[kept[j - 1]] if j > 0 else -np.inf
        after = time_s[kept[j]] if j < kept.size else np.inf
        if time_s[i] in (before, after):
            reason = "duplicated stamp"
        elif time_s[i] > after:
            reason = "time jumping forward (glitch)"
        elif time_s[i] < before:
            reason = "time going backward"
        else:
            reason = "out of order"
        dropped[reason] = dropped.get(reason, 0) + 1
    kept_t = time_s[keep]
    return kept_t, table[keep], dropped


def _longest_increasing(values: np.ndarray) -> np.ndarray:
    """Mask of one longest strictly increasing subsequence (patience sorting, O(n log n))."""
    tails: list[float] = []  # smallest tail value of an increasing run of each length
    tail_index: list[int] = []
    parent = np.full(values.size, -1, dtype=np.int64)
    for i, v in enumerate(values.tolist()):
        k = bisect.bisect_left(tails, v)
        if k == len(tails):
            tails.append(v)
            tail_index.append(i)
        else:
            tails[k], tail_index[k] = v, i
        parent[i] = tail_index[k - 1] if k else -1
    keep = np.zeros(values.size, dtype=bool)
    i = tail_index[-1] if tail_index else -1
    while i >= 0:
        keep[i] = True
        i = int(parent[i])
    return keep


def _check_unit_plausibility(path: Path, rec: Recording, layout: _Layout) -> None:
    """Gravity on an axis gives the unit away: |mean| near 9.8 in 'g', or near 1 in 'm/s^2'."""
    suspicious = (8.8, 10.8) if rec.units == "g" else (0.9, 1.1)
    other = "m/s^2" if rec.units == "g" else "g"
    for sensor in rec.sensors:
        means = np.abs(rec.accel[sensor].mean(axis=0))
        if sensor not in layout.columns:
            continue
        for i, axis in enumerate(AXES):
            if suspicious[0] <= means[i] <= suspicious[1] and (rec.units == "g" or means.max() < 2):
                col = layout.columns[sensor][i]
                raise RecordingError(
                    f"{path}: column {col + 1} ({sensor}_{axis}): |mean| = {means[i]:.3g} with "
                    f"units {rec.units!r} looks like gravity in {other!r}; give the right units "
                    "(or disable the check)"
                )


# ---------------------------------------------------------------- one file per sensor

VENDOR_SCAN_LINES = 30  # a vendor export's preamble is shorter than this
_XSENS_TIME, _XSENS_ACC = "SampleTimeFine", ("Acc_X", "Acc_Y", "Acc_Z")
_XSENS_WRAP_US = 2**32  # SampleTimeFine is a 32-bit microsecond counter


def read_sensor_csv(path: str | Path, sensor: str, units: str | None = None,
                    lenient: bool = False):
    """One sensor's file -> (core.sources.SensorSamples, skipped rows by reason).

    A vendor export with a preamble (Xsens DOT / Movella: `SampleTimeFine` in us, `Acc_*` in
    m/s^2, other columns ignored), or a CSV this module reads that holds that sensor (or just
    one sensor, under any name)."""
    from busdoor_ros.core.sources import SensorSamples  # cycle: sources reads Recording

    path = Path(path)
    lines = _read_lines(path)
    header = next((i for i, line in enumerate(lines[:VENDOR_SCAN_LINES])
                   if _XSENS_TIME in line.split(",")), None)  # fmt: skip
    if header is None:
        rec = read_csv(path, units, lenient=lenient)
        if sensor in rec.accel:
            name = sensor
        elif len(rec.sensors) == 1:
            name = rec.sensors[0]
        else:
            raise RecordingError(
                f"{path}: --sensor {sensor}: the file holds sensors {list(rec.sensors)}; name "
                f"one of them, or give the whole file as the recording"
            )
        return SensorSamples(stamps_ns(rec.time_s), rec.accel[name], rec.units, str(path),
                             rec.time_s), dict(rec.skipped_rows)  # fmt: skip
    if units is not None and parse_units(units, "units option") != "m/s^2":
        raise RecordingError(f"{path}: an Xsens export's Acc_* are m/s^2, not {units!r}")
    names = [c.strip() for c in lines[header].split(",")]
    missing = [c for c in (_XSENS_TIME, *_XSENS_ACC) if c not in names]
    if missing:
        raise RecordingError(f"{path}: row {header + 1}: no column(s) {', '.join(missing)}")
    cols = [names.index(c) for c in (_XSENS_TIME, *_XSENS_ACC)]
    layout = _Layout(0, {sensor: [1, 2, 3]}, "m/s^2", [names[c] for c in cols])
    body = [",".join(_pick(line, cols)) for line in lines[header + 1:]]
    table = _fast_table(body, 0, ",", 4, [0])
    skipped: dict[str, int] = {}
    if table is None:
        table, skipped = _parse_rows(path, [""] * (header + 1) + body, header + 1, ",", layout,
                                     lenient, [0])  # fmt: skip
    if table.shape[0] < 2:
        raise RecordingError(f"{path}: {table.shape[0]} data row(s), need at least 2")
    us = table[:, 0].astype(np.int64)
    us += _XSENS_WRAP_US * np.cumsum(np.diff(us, prepend=us[0]) < -_XSENS_WRAP_US // 2)
    time_s = (us - us[0]) * 1e-6
    time_s, table, dropped = _check_time(path, time_s, table, header + 1, lenient)
    for reason, count in dropped.items():
        skipped[reason] = skipped.get(reason, 0) + count
    stamps = (us[0] + np.round(time_s * 1e6).astype(np.int64)) * 1000
    return SensorSamples(stamps, table[:, 1:4], "m/s^2", str(path)), skipped


def _pick(line: str, cols: list[int]) -> list[str]:
    cells = line.split(",")
    return [cells[c] if c < len(cells) else "" for c in cols] if line.strip() else []
