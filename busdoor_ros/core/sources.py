"""One reading pipeline for every source: per-sensor samples -> one set of checks -> Recording.

A CSV with one time column, a CSV whose sensors stamp their own time, a bag (one topic per
sensor) and one file per sensor (a vendor export such as Xsens DOT's) all become
`SensorSamples`, each sensor with its own stamps; `assemble` then runs the same checks on
every one of them, in this order:

1. glitches (an isolated NaN / inf, a value beyond MAX_ACCEL_MS2, a one-sample spike, an
   all-zero first row) are bridged like a dropped sample: the cubic of core.align over the
   sensor's own stamps gives the value, counted per sensor and reason; a run too long to
   bridge is dropped (a gap); a sensor mostly bad (> MAX_BAD_SHARE) is excluded, its share
   named;
2. the clock: the rate from a line through the stamps (core.align.fit_clock); stamps of a
   coarse logger clock (1 ms at 256 Hz) are replaced by the line's, jitter is judged against
   the clock's resolution and reported, never a refusal (arrival-stamped bags are accepted,
   so the CSV bag2csv writes from them is too);
3. the streams onto one grid (core.align.align_streams, exact where stamps are shared);
4. gaps on the grid: short ones (<= SHORT_GAP_S) stay, counted; a longer one refuses the
   recording unless lenient, which keeps the longest stretch without a gap.

CSV syntax (a ragged row, a non-number, time not increasing) is the CSV reader's business and
stays strict (lenient: skipped and counted).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from busdoor_ros.core.align import FILL_STEPS, align_streams, clean, fit_clock, interpolate
from busdoor_ros.core.errors import RecordingError
from busdoor_ros.core.quality import spike_mask
from busdoor_ros.core.recording import (
    G_MS2,
    SENSORS,
    Recording,
    parse_units,
    read_csv,
    read_sensor_csv,
    stamps_ns,
    time_s_from_ns,
)

MAX_ACCEL_MS2 = 1e5  # ~10,000 g: beyond any accelerometer's range, a corrupt value
MAX_BAD_SHARE = 0.2  # a sensor with more glitched samples than this is excluded, not bridged
RATE_RANGE_HZ = (0.5, 50_000.0)  # accelerometer rates; outside: stamps in the wrong unit
SHORT_GAP_S = 0.1  # gaps up to this long stay (counted): a window marks their slots missing


@dataclass
class SensorSamples:
    """One sensor's samples as its source gave them.

    stamps_ns: (n,) int64 on the sensor's own clock, increasing; accel: (n, 3) x, y, z in
    `units`, NaN where a value was not finite; where: file (and topic) for messages."""

    stamps_ns: np.ndarray
    accel: np.ndarray
    units: str
    where: str
    time_s: np.ndarray | None = None  # the source's own float times, kept where they pass


def assemble(
    samples: dict[str, SensorSamples],
    source: str,
    lenient: bool = False,
    skipped: dict[str, int] | None = None,
    time_origin_ns: int = 0,
    error: type[RecordingError] = RecordingError,
    own_clocks: bool = False,
) -> Recording:
    """sensor -> SensorSamples -> a checked Recording (module doc), in the sensors' units
    (every sensor must share them). skipped: rows the source's reader dropped, kept; error:
    the exception family of the source (BagError for bags); own_clocks: every sensor stamps
    its own time (one file per sensor, '<sensor>_time' columns), said in the alignment report
    even where the stamps happen to agree."""
    samples = dict(samples)
    units = {s.units for s in samples.values()}
    if len(units) > 1:
        raise error(f"{source}: sensors in different units {sorted(units)}")
    unit = units.pop()
    skipped = dict(skipped or {})
    glitches: dict[str, dict[str, int]] = {}
    excluded: dict[str, str] = {}
    streams, clocks, cleaned = {}, {}, {}
    for sensor, s in samples.items():
        stamps, accel, dup, late = clean(s.stamps_ns, s.accel)  # sorted, unique
        cleaned[sensor] = (np.asarray(s.stamps_ns).size, dup, late)
        s = SensorSamples(stamps, accel, s.units, s.where,
                          None if s.time_s is None or dup or late else s.time_s)  # fmt: skip
        samples[sensor] = s
        stamps, accel, counts, why = bridge_glitches(s, unit)
        if counts:
            glitches[sensor] = counts
        if why:
            excluded[sensor] = why
            continue
        if stamps.size < 2:
            raise error(f"{s.where}: sensor {sensor}: {stamps.size} sample(s), need 2")
        clock = fit_clock(stamps)
        _check_rate_range(s, sensor, clock.rate_hz, error)
        if clock.quantised:  # a regular clock read by a coarse one: the line's stamps
            stamps = clock.uniform_ns()
        clocks[sensor] = clock
        streams[sensor] = (stamps, accel)
    if not streams:
        raise error(f"{source}: every sensor excluded: {excluded}")
    aligned = align_streams(streams, reference="portal")
    if aligned.time_ns.size < 2:
        raise error(f"{source}: the sensors overlap in {aligned.time_ns.size} grid time(s); need 2")
    for sensor, (received, dup, late) in cleaned.items():
        if sensor in aligned.reports:
            rep = aligned.reports[sensor]
            rep.received, rep.duplicates, rep.out_of_order = received, dup, late
        if dup:
            skipped[f"duplicated stamp ({sensor})"] = dup
    skipped.update(aligned.skipped)
    known = [s for s in SENSORS if s in aligned.values]
    order = known + [s for s in aligned.values if s not in known]
    time_s = _own_times(samples[order[0]], aligned.time_ns, time_origin_ns)
    rec = Recording(time_s, {s: aligned.values[s] for s in order}, unit, source, skipped)
    rec.alignment = {s: asdict(aligned.reports[s]) for s in order}
    for s in order:
        c = clocks[s]
        rec.alignment[s].update(
            rate_hz=c.rate_hz, clock_resolution_s=c.resolution_ns / 1e9,
            jitter_rel=c.jitter_rel, stamps_from_clock_fit=c.quantised,
            own_clock=own_clocks or rec.alignment[s]["interpolated"],
        )  # fmt: skip
    rec.glitches, rec.excluded = glitches, excluded
    return check_gaps(rec, lenient, error)


def _own_times(s: SensorSamples, grid_ns: np.ndarray, time_origin_ns: int) -> np.ndarray:
    """The grid in s: the source's own floats where the grid is its stamps (a CSV's time
    column comes back as written), else from the integer ns."""
    if s.time_s is not None and time_origin_ns == 0:
        stamps = np.asarray(s.stamps_ns, dtype=np.int64)
        i = np.clip(np.searchsorted(stamps, grid_ns), 0, stamps.size - 1)
        if np.array_equal(stamps[i], grid_ns):
            return np.asarray(s.time_s, dtype=np.float64)[i]
    return time_s_from_ns(grid_ns - int(time_origin_ns))


def bridge_glitches(s: SensorSamples, units: str):
    """(stamps, accel, {reason: count}, exclusion reason or '') of one sensor (module doc)."""
    accel = np.array(s.accel, dtype=np.float64)
    n = accel.shape[0]
    scale = G_MS2 if units == "g" else 1.0
    bad = np.zeros(n, dtype=bool)
    counts: dict[str, int] = {}

    def mark(mask: np.ndarray, reason: str) -> None:
        new = mask & ~bad
        if new.any():
            counts[reason] = counts.get(reason, 0) + int(np.count_nonzero(new))
            bad[new] = True

    with np.errstate(over="ignore", invalid="ignore"):
        mark(~np.isfinite(accel).all(axis=1), "NaN or inf")
        mark((np.abs(accel) * scale > MAX_ACCEL_MS2).any(axis=1), "absurd value")
    if n > 1 and np.all(accel[0] == 0.0) and not np.all(accel[1] == 0.0):
        mark(np.arange(n) == 0, "all-zero first row")  # loggers that write before sampling
    ok = ~bad
    if ok.sum() > 2:
        spikes = np.zeros(n, dtype=bool)
        for j in range(3):
            spikes[ok] |= spike_mask(accel[ok, j])
        mark(spikes, "one-sample spike")
    if not bad.any():
        return s.stamps_ns, accel, counts, ""
    share = float(bad.mean())
    if share > MAX_BAD_SHARE:
        return s.stamps_ns, accel, counts, (
            f"{100 * share:.1f} % of its samples bad ({_describe(counts)}), more than "
            f"{100 * MAX_BAD_SHARE:g} %"
        )
    stamps = np.asarray(s.stamps_ns, dtype=np.int64)
    good = np.flatnonzero(~bad)  # the spikes too are knots no more
    steps = np.diff(stamps[good])
    step = float(np.median(steps)) if steps.size else 0.0
    values, bridged = interpolate(stamps[good], accel[good], stamps[bad], FILL_STEPS * step)
    idx = np.flatnonzero(bad)
    accel[idx[bridged]] = values[bridged]
    if not bridged.all():  # at an edge or in a run: a gap, not an invention
        counts["of them dropped, not bridged (at an edge or in a run)"] = int(
            np.count_nonzero(~bridged))
        keep = np.ones(n, dtype=bool)
        keep[idx[~bridged]] = False
        return stamps[keep], accel[keep], counts, ""
    return stamps, accel, counts, ""


def _describe(counts: dict[str, int]) -> str:
    return ", ".join(f"{count} {reason}" for reason, count in counts.items())


def glitch_notes(rec: Recording) -> list[str]:
    """One line per sensor with glitches or excluded, for the CLI's stderr."""
    notes = [f"{sensor}: bad samples bridged like dropped ones: {_describe(c)}"
             for sensor, c in rec.glitches.items()]  # fmt: skip
    notes += [f"{sensor}: excluded: {why}" for sensor, why in rec.excluded.items()]
    notes += [f"ignored {name}: {why}" for name, why in rec.ignored_files.items()]
    return notes


def _check_rate_range(s: SensorSamples, sensor: str, rate_hz: float, error) -> None:
    if not RATE_RANGE_HZ[0] <= rate_hz <= RATE_RANGE_HZ[1]:
        raise error(
            f"{s.where}: sensor {sensor}: stamps {1e9 / rate_hz:.6g} ns apart (rate "
            f"{rate_hz:.6g} Hz), outside {RATE_RANGE_HZ[0]:g}-{RATE_RANGE_HZ[1]:g} Hz: stamps "
            "in the wrong unit (microseconds written as nanoseconds?)"
        )


def check_gaps(rec: Recording, lenient: bool = False, error=RecordingError) -> Recording:
    """Dropped samples on the grid (sample numbers of the clock fit that no stamp has):
    short gaps counted and kept; a longer one refused, or (lenient) the longest stretch
    without one kept, the rest counted."""
    clock = fit_clock(stamps_ns(rec.time_s))
    jumps = np.diff(clock.index)
    steps = np.diff(rec.time_s)
    gaps = np.flatnonzero(jumps > 1)
    short = steps[gaps] <= SHORT_GAP_S
    if short.any():  # a few dropped samples in a row: kept, counted, missing in every window
        missing = int(np.sum(jumps[gaps][short] - 1))
        rec.skipped_rows[f"samples missing in {int(short.sum())} short gap(s) (kept)"] = missing
        gaps = gaps[~short]
    if gaps.size == 0:
        return rec
    if not lenient:
        i = int(gaps[0])
        raise error(
            f"{rec.source}: {gaps.size} gap(s) in the data; the first, {steps[i]:.6g} s, after "
            f"sample {i + 1} at t = {float(rec.time_s[i])!r} s (rate {clock.rate_hz:.6g} Hz); "
            "split the recording there, or --lenient keeps the longest stretch without a gap"
        )
    edges = np.concatenate(([0], gaps + 1, [rec.n_samples]))
    k = int(np.argmax(np.diff(edges)))
    lo, hi = int(edges[k]), int(edges[k + 1])
    out = rec.take(slice(lo, hi))
    out.skipped_rows[f"outside the longest stretch without a gap ({gaps.size} gap(s))"] = (
        rec.n_samples - (hi - lo)
    )
    return out


# ---------------------------------------------------------------- one file per sensor


def read_recording(
    path: str | Path | None = None,
    units: str | None = None,
    lenient: bool = False,
    topics: dict[str, str] | None = None,
    axes: dict[str, str] | None = None,
    sensor_files: dict[str, str] | None = None,
) -> Recording:
    """Read a CSV, a bag, or one file per sensor (sensor_files: sensor -> file, each with its
    own clock); every command that takes a recording uses this.

    units and lenient are the CSV reader's (units of the file's values). A bag's Imu values are
    m/s^2 by definition, so asking for other units there is an error rather than a silent
    reinterpretation. topics: sensor -> Imu topic of a bag from another driver. axes: sensor ->
    its axis along the door normal, with sign ('-x'), made the y axis.
    """
    from busdoor_ros.core import bags  # cycle: bags assembles its topics with this module

    if path is not None and Path(path).is_dir() and not bags.is_bag_dir(path):
        files, ignored = folder_sensor_files(path, sensor_files)
        rec = read_sensor_files(files, units, lenient)
        rec.ignored_files = ignored
    elif sensor_files:
        if path is not None:
            raise RecordingError(
                f"{path}: give either a recording or --sensor files, not both (a folder of "
                "per-sensor files takes --sensor for the files not named after their sensor)"
            )
        rec = read_sensor_files(sensor_files, units, lenient)
    elif path is None:
        raise RecordingError("no recording given (a CSV, a bag, or --sensor NAME=FILE)")
    elif not bags.is_bag_path(path):
        if topics:
            raise RecordingError(f"{path}: a topic map only applies to bags, not to a CSV")
        rec = read_csv(path, units, lenient=lenient)
    else:
        if units is not None and parse_units(units, "units option") != "m/s^2":
            raise RecordingError(
                f"{path}: a bag's sensor_msgs/Imu accelerations are m/s^2 by definition; "
                f"units {units!r} only applies to CSV input"
            )
        rec = bags.read_bag(path, topics, lenient)
    return rec.with_axes(axes) if axes else rec


def folder_sensor_files(
    folder: str | Path, mapped: dict[str, str] | None = None
) -> tuple[dict[str, str], dict[str, str]]:
    """(sensor -> file, ignored file -> why) of a folder holding one file per sensor: each file
    named after its sensor (portal.csv, left.csv, right.csv) or given by --sensor NAME=FILE, a
    relative FILE found inside the folder (so one map serves every folder of a fleet)."""
    folder = Path(folder)
    files = {s: str(folder / f) for s, f in (mapped or {}).items()}  # absolute f stays f
    given = {Path(f).resolve() for f in files.values()}
    ignored = {}
    for p in sorted(folder.iterdir()):
        if p.resolve() in given:
            continue
        if p.is_file() and p.stem in SENSORS and p.stem not in files:
            files[p.stem] = str(p)
        elif p.is_file() and p.stem in SENSORS:
            ignored[p.name] = f"sensor {p.stem} is read from {Path(files[p.stem]).name}"
        else:
            ignored[p.name] = "not named after a sensor (portal, left, right) nor given by --sensor"
    if not files:
        raise RecordingError(
            f"{folder}: no sensor files in the folder: name them portal.csv, left.csv, right.csv "
            "or map them with --sensor NAME=FILE"
        )
    return files, ignored


def read_sensor_files(files: dict[str, str], units: str | None, lenient: bool) -> Recording:
    """One file per sensor (a vendor export, or a CSV of one sensor), each on its own clock."""
    samples, skipped = {}, {}
    for sensor, path in files.items():
        s, dropped = read_sensor_csv(path, sensor, units, lenient)
        samples[sensor] = s
        for reason, count in dropped.items():
            key = f"{reason} ({sensor})"
            skipped[key] = skipped.get(key, 0) + count
    source = ",".join(f"{s}={p}" for s, p in files.items())
    return assemble(samples, source, lenient, skipped, own_clocks=True)
