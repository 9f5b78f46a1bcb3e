"""The streaming analyzer: samples in (any chunking), one estimate per door sensor per hop out.

The node feeds it message by message, the CLI feeds it a recording in chunks; estimates are
computed at data times that are multiples of hop_s from the samples stamped at or before that
time, so both give the same numbers for the same data.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace

import numpy as np

from busdoor_ros.core.align import GridResampler, fit_clock
from busdoor_ros.core.dsp import RingBuffer, StreamingDecimator, StreamingSOS
from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.modal.window import (
    AnalyzerConfig,
    ChannelWindow,
    DoorEstimate,
    estimate_door,
    prepare_channel,
)
from busdoor_ros.core.recording import AXES, Recording, stamps_ns

RATE_PROBE_SAMPLES = 32  # stamps used to derive the sample rate
LAG_S = 2.0  # estimate anyway once a sensor is this far behind the others


@dataclass
class StreamCounters:
    """Per-sensor input health since the start."""

    received: int = 0
    gaps: int = 0  # gap events (a step of 2 or more sample periods)
    missing: int = 0  # samples missing in those gaps
    out_of_order: int = 0  # stamps older than the newest seen (dropped)
    duplicates: int = 0  # stamps equal to the newest seen (dropped)
    nan: int = 0  # grid slots without a finite value (NaN input, a spike's neighbours)
    spikes: int = 0  # |a| beyond spike_level_ms2 (treated as missing)
    clipped: int = 0  # |a| at or above the configured full scale


@dataclass
class WindowResult:
    t_end_s: float
    estimates: dict[str, DoorEstimate]  # per door sensor
    counters: dict[str, StreamCounters] = field(default_factory=dict)  # per sensor
    inputs: dict[str, tuple[str, str]] = field(default_factory=dict)  # sensor -> (quality, reason)


class _Channel:
    def __init__(self) -> None:
        self.counters = StreamCounters()
        self.probe_ns: list[np.ndarray] = []
        self.probe_v: list[np.ndarray] = []
        self.last_raw_ns: int | None = None  # newest stamp received (the stream's own clock)
        self.last_ns: int | None = None  # newest grid time ingested
        self.last_value = 0.0
        self.resampler: GridResampler | None = None
        self.filters: list[StreamingSOS] = []
        self.decimator: StreamingDecimator | None = None
        self.values: RingBuffer | None = None  # filtered, raw, valid, clipped
        self.stamps: RingBuffer | None = None


class Analyzer:
    """Streaming per-sensor conditioning and the rolling modal estimates (see module doc)."""

    def __init__(self, cfg: AnalyzerConfig | None = None) -> None:
        self.cfg = cfg or AnalyzerConfig()
        self._axis = AXES.index(self.cfg.axis)
        self.channels = {s: _Channel() for s in self.cfg.sensors}
        self.dt_ns: int | None = None  # input sample period
        self.fs_hz = 0.0  # analysis rate (after decimation)
        self._hop_ns = int(round(self.cfg.hop_s * 1e9))
        self._next_ns: int | None = None
        self._last_done_ns: int | None = None
        self._origin_ns: int | None = None  # grid: origin + k dt_ns
        if self.cfg.fs_hz > 0:
            self._start(int(round(1e9 / self.cfg.fs_hz)))

    # ------------------------------------------------------------ input

    def push(self, sensor: str, stamps_ns, accel_ms2) -> None:
        """Samples of one sensor: stamps (n,) int ns; accel (n, 3) x/y/z or (n,) axis, m/s^2."""
        ch = self.channels.get(sensor)
        if ch is None:
            raise ParameterError(f"analyzer: unknown sensor {sensor!r}; has {list(self.channels)}")
        stamps = np.atleast_1d(np.asarray(stamps_ns, dtype=np.int64))
        accel = np.asarray(accel_ms2, dtype=np.float64)
        values = accel[:, self._axis] if accel.ndim == 2 else np.atleast_1d(accel)
        if values.shape != stamps.shape:
            raise ParameterError(f"analyzer: {sensor}: {stamps.size} stamps, {values.size} values")
        if stamps.size == 0:
            return
        ch.counters.received += stamps.size
        if self.dt_ns is None:
            ch.probe_ns.append(stamps)
            ch.probe_v.append(values)
            dt_ns = self._probe_rate()
            if dt_ns is not None:
                self._start(dt_ns)
            return
        self._ingest(ch, stamps, values)

    def _probe_rate(self) -> int | None:
        """The grid step once every sensor has sent RATE_PROBE_SAMPLES (or one has sent LAG_S
        worth, the others being silent): the fastest sensor's step from a line through its
        stamps (core.align.fit_clock: a 1 ms logger clock at 256 Hz is 256 Hz, not the median
        step's 250), the reference's among equally fast ones, so no stream is decimated by the
        grid. It depends on the data only, not on how they arrive."""
        steps = {}
        for name, ch in self.channels.items():
            probe = np.concatenate(ch.probe_ns) if ch.probe_ns else np.zeros(0, np.int64)
            probe = np.unique(probe)
            if probe.size >= RATE_PROBE_SAMPLES:
                steps[name] = fit_clock(probe[:RATE_PROBE_SAMPLES]).step_ns
                if probe.size * steps[name] >= LAG_S * 1e9:
                    break  # waited long enough for the silent ones
        else:
            if len(steps) < len(self.channels):
                return None
        fastest = min(steps.values())
        near = [n for n, step in steps.items() if step <= fastest * (1 + 1e-3)]
        return int(round(steps[self.cfg.reference if self.cfg.reference in near else near[0]]))

    def _start(self, dt_ns: int) -> None:
        cfg = self.cfg
        self.dt_ns = dt_ns
        fs_in = 1e9 / dt_ns
        self.fs_hz = fs_in / cfg.decimate
        n_window = int(round(cfg.window_s * self.fs_hz))
        capacity = n_window + int(np.ceil((LAG_S + 2 * cfg.hop_s) * self.fs_hz)) + 16
        for ch in self.channels.values():
            ch.filters = []
            if cfg.highpass_hz > 0:
                ch.filters.append(
                    StreamingSOS("highpass", cfg.highpass_hz, fs_in, cfg.highpass_order)
                )
            if cfg.bandpass_hz is not None:
                ch.filters.append(
                    StreamingSOS("bandpass", cfg.bandpass_hz, fs_in, cfg.bandpass_order)
                )
            ch.decimator = StreamingDecimator(cfg.decimate, fs_in)
            ch.values = RingBuffer(capacity, 4)
            ch.stamps = RingBuffer(capacity, 1, dtype=np.int64)
        # Every sensor's own stamps are resampled onto one grid (core.align), anchored at the
        # reference's first stamp (else the earliest): streams sharing it pass exactly.
        firsts = {n: int(np.min(ch.probe_ns[0])) for n, ch in self.channels.items() if ch.probe_ns}
        self._origin_ns = firsts.get(cfg.reference, min(firsts.values(), default=None))
        for ch in self.channels.values():
            probe_ns, probe_v = ch.probe_ns, ch.probe_v
            ch.probe_ns, ch.probe_v = [], []
            if probe_ns:
                self._ingest(ch, np.concatenate(probe_ns), np.concatenate(probe_v))

    def _ingest(self, ch: _Channel, stamps, values) -> None:
        c, dt = ch.counters, self.dt_ns
        prev = ch.last_raw_ns
        steps = np.diff(stamps, prepend=stamps[0] - dt if prev is None else prev)
        if np.any(steps <= 0):  # rare: drop duplicated and backward stamps one by one
            keep = np.ones(stamps.size, dtype=bool)
            latest = stamps[0] - 1 if prev is None else prev
            for i, t in enumerate(stamps):
                if t <= latest:
                    keep[i] = False
                    if t == latest:
                        c.duplicates += 1
                    else:
                        c.out_of_order += 1
                else:
                    latest = t
            stamps, values = stamps[keep], values[keep]
            if stamps.size == 0:
                return
        ch.last_raw_ns = int(stamps[-1])
        spike = np.abs(np.nan_to_num(values)) > self.cfg.spike_level_ms2
        if spike.any():  # not a measurement: missing like NaN, before it rings in the cubic
            c.spikes += int(np.count_nonzero(spike))
            values = np.where(spike, np.nan, values)
        if self._origin_ns is None:
            self._origin_ns = int(stamps[0])
        if ch.resampler is None:
            ch.resampler = GridResampler(self._origin_ns, dt)
        stamps, values = ch.resampler.push(stamps, values)
        if stamps.size:
            self._ingest_grid(ch, stamps, values)

    def _ingest_grid(self, ch: _Channel, stamps, values) -> None:
        """Samples on the common grid into the channel's filters and ring buffers."""
        c, dt = ch.counters, self.dt_ns
        prev = ch.last_ns
        steps = np.diff(stamps, prepend=stamps[0] - dt if prev is None else prev)
        finite = np.isfinite(values)
        if not finite.all():  # hold the last finite value; the slot is marked invalid
            c.nan += int(np.count_nonzero(~finite))
            idx = np.where(finite, np.arange(values.size), -1)
            idx = np.maximum.accumulate(idx)
            values = np.where(idx >= 0, values[np.maximum(idx, 0)], ch.last_value)
        k = np.maximum(1, np.rint(steps / dt)).astype(np.int64)
        k = np.minimum(k, ch.values.capacity + 1)
        if np.any(k > 1):  # gaps: slots before each late sample, filled with its value
            c.gaps += int(np.count_nonzero(k > 1))
            c.missing += int(np.sum(k - 1))
            rep = np.repeat(np.arange(stamps.size), k)
            pos = np.arange(rep.size) - np.repeat(np.cumsum(k) - k, k)
            kk = k[rep]
            real = pos == kk - 1
            stamps_e = stamps[rep] - (kk - 1 - pos) * dt
            values_e, valid_e = values[rep], real & finite[rep]
        else:
            stamps_e, values_e, valid_e = stamps, values, finite
        full_scale = self.cfg.clip_level_ms2
        clipped = valid_e & (np.abs(values_e) >= full_scale) if full_scale > 0 else valid_e & False
        c.clipped += int(np.count_nonzero(clipped))
        if prev is None:
            for flt in ch.filters:  # start without a transient from the sensor's offset
                flt.settle(values_e[0] if flt.kind == "highpass" else 0.0)
        filtered = values_e
        for flt in ch.filters:
            filtered = flt(filtered)
        filtered, stamps_d, raw_d, valid_d, clip_d = ch.decimator(
            filtered, stamps_e, values_e, valid_e, clipped
        )
        ch.values.extend(np.column_stack([filtered, raw_d, valid_d, clip_d]))
        ch.stamps.extend(stamps_d)
        ch.last_ns = int(stamps[-1])
        ch.last_value = float(values[-1])

    # ------------------------------------------------------------ output

    @property
    def next_update_ns(self) -> int | None:
        """Data time of the next estimate (None until the first poll after data)."""
        return self._next_ns

    def poll(self) -> list[WindowResult]:
        """Estimates for every hop boundary that all sensors (or all but laggards) have passed."""
        out = []
        lasts = [ch.last_ns for ch in self.channels.values() if ch.last_ns is not None]
        if self.dt_ns is None or not lasts:
            return out
        if self._next_ns is None:
            first = min(int(ch.stamps.latest()[0, 0]) for ch in self._started())
            self._next_ns = (first // self._hop_ns + 1) * self._hop_ns
        lag_ns = int(LAG_S * 1e9)
        while True:
            b = self._next_ns
            everyone = all(
                ch.last_ns is not None and ch.last_ns >= b for ch in self.channels.values()
            )
            if not (everyone or max(lasts) >= b + lag_ns):
                break
            out.append(self.estimate_at(b))
            self._next_ns += self._hop_ns
        return out

    def flush(self) -> WindowResult | None:
        """An estimate at the newest stamp (end of a recording), unless one was made there;
        the grid samples each stream's resampler still held back go in first."""
        for ch in self.channels.values():
            if ch.resampler is not None:
                stamps, values = ch.resampler.flush()
                if stamps.size:
                    self._ingest_grid(ch, stamps, values)
        lasts = [ch.last_ns for ch in self.channels.values() if ch.last_ns is not None]
        if self.dt_ns is None or not lasts or self._last_done_ns == max(lasts):
            return None
        return self.estimate_at(max(lasts))

    def _started(self):
        return [ch for ch in self.channels.values() if ch.last_ns is not None]

    def estimate_at(self, b_ns: int) -> WindowResult:
        """Estimates from the samples stamped in (b - window, b]."""
        cfg = self.cfg
        prepared = {
            name: prepare_channel(win, self.fs_hz, cfg) for name, win in self._windows(b_ns).items()
        }
        ref = prepared.get(cfg.reference) if cfg.reference else None
        estimates = {
            door: estimate_door(door, prepared[door], ref, self.fs_hz, b_ns / 1e9, cfg)
            for door in cfg.doors
        }
        self._last_done_ns = b_ns
        counters = {s: copy.copy(ch.counters) for s, ch in self.channels.items()}
        inputs = {name: (p.quality, p.reason) for name, p in prepared.items()}
        return WindowResult(b_ns / 1e9, estimates, counters, inputs)

    def _windows(self, b_ns: int) -> dict[str, ChannelWindow]:
        dt_out = self.dt_ns * self.cfg.decimate
        n_w = int(round(self.cfg.window_s * self.fs_hz))
        picked = {}
        for name, ch in self.channels.items():
            if ch.stamps is None or len(ch.stamps) == 0:
                picked[name] = (np.zeros(0, np.int64), np.zeros((0, 4)))
                continue
            stamps = ch.stamps.latest()[:, 0]
            lo = int(np.searchsorted(stamps, b_ns - n_w * dt_out, side="right"))
            hi = int(np.searchsorted(stamps, b_ns, side="right"))
            picked[name] = (stamps[lo:hi], ch.values.latest(stamps.size - lo)[: hi - lo])
        ends = [s[-1] for s, _ in picked.values() if s.size]
        t_last = max(ends) if ends else b_ns
        grid = {}
        for name, (stamps, vals) in picked.items():
            contiguous = (
                stamps.size == n_w
                and stamps[-1] == t_last
                and stamps[-1] - stamps[0] == (n_w - 1) * dt_out
            )
            if contiguous:  # the usual case: no re-gridding needed
                cols = vals.T.copy()  # contiguous rows: fast FFTs and dot products
                grid[name] = ChannelWindow(cols[0], cols[1], cols[2] > 0.5, cols[3] > 0.5)
                continue
            filt = np.zeros(n_w)
            raw = np.zeros(n_w)
            valid = np.zeros(n_w, dtype=bool)
            clip = np.zeros(n_w, dtype=bool)
            j = n_w - 1 - np.rint((t_last - stamps) / dt_out).astype(np.int64)
            ok = (j >= 0) & (j < n_w)
            j, vals = j[ok], vals[ok]
            filt[j], raw[j] = vals[:, 0], vals[:, 1]
            valid[j], clip[j] = vals[:, 2] > 0.5, vals[:, 3] > 0.5
            grid[name] = ChannelWindow(filt, raw, valid, clip)
        firsts = [int(np.argmax(w.valid)) for w in grid.values() if w.valid.any()]
        start = min(firsts) if firsts else n_w
        return {
            name: ChannelWindow(
                w.filtered[start:], w.raw[start:], w.valid[start:], w.clipped[start:]
            )
            for name, w in grid.items()
        }


def analyze_recording(rec: Recording, cfg: AnalyzerConfig, progress=None) -> list[WindowResult]:
    """Rolling estimates over a Recording, fed hop by hop and sensor by sensor like a live
    stream (so the numbers equal the node's). progress(fraction) is called after each chunk.
    The grid's rate is the recording's (a line through every stamp), not the first stamps'
    median step: jittered or coarse stamps would set a wrong grid (the same on clean ones)."""
    cfg = cfg if cfg.fs_hz > 0 else replace(cfg, fs_hz=rec.fs_hz)
    analyzer = Analyzer(cfg)
    ns = stamps_ns(rec.time_s)
    accel = {s: rec.accel_ms2(s) for s in cfg.sensors}
    chunk = max(1, int(round(cfg.hop_s * rec.fs_hz)))
    results = []
    for i in range(0, rec.n_samples, chunk):
        for sensor in cfg.sensors:
            analyzer.push(sensor, ns[i : i + chunk], accel[sensor][i : i + chunk])
        results += analyzer.poll()
        if progress is not None:
            progress(min(1.0, (i + chunk) / rec.n_samples))
    return results


def analyze_whole(rec: Recording, cfg: AnalyzerConfig) -> WindowResult:
    """One estimate over the whole recording (window = its length), on a grid at the
    recording's rate (see analyze_recording)."""
    duration_s = rec.n_samples / rec.fs_hz
    whole = replace(
        cfg,
        fs_hz=cfg.fs_hz if cfg.fs_hz > 0 else rec.fs_hz,
        window_s=duration_s + 1.0 / rec.fs_hz,
        hop_s=duration_s + 1.0 / rec.fs_hz,
        min_window_s=min(cfg.min_window_s, duration_s),
    )
    analyzer = Analyzer(whole)
    ns = stamps_ns(rec.time_s)
    for sensor in whole.sensors:
        analyzer.push(sensor, ns, rec.accel_ms2(sensor))
    result = analyzer.flush()
    if result is not None:
        for door, est in result.estimates.items():
            if door in rec.axes or (est.has_estimate and est.quality != "suspect"):
                continue  # the user named its door normal, or the axis gave a sound fit
            hint = moving_axis_hint(rec, door, cfg.axis)
            if hint:
                est.reason = (est.reason + hint) if est.reason else hint[2:]
    return result


AXIS_HINT_RATIO = 3.0  # another axis this much livelier (rms) than the configured one: say so


def moving_axis_hint(rec: Recording, sensor: str, axis: str) -> str:
    """'; axis x moves 40 x more ...' when another axis of `sensor` carries far more motion
    (sample-to-sample change, which gravity and drift do not reach) than `axis`."""
    with np.errstate(invalid="ignore", over="ignore"):
        motion = {a: float(np.std(np.diff(rec.axis_ms2(sensor, a)))) for a in AXES}
    mine = max(motion[axis], 1e-12)
    other = max((a for a in AXES if a != axis), key=motion.get)
    ratio = motion[other] / mine
    if not ratio > AXIS_HINT_RATIO:
        return ""
    return (f"; axis {other} moves {ratio:.0f} x more than {axis}: if it is the door "
            f"normal, say so with --axes {sensor}={other} (each sensor, e.g. "
            f"portal={other},{sensor}={other}) or --axis {other}")


def _fmt(value, ci, digits) -> str:
    if value is None:
        return "-"
    return f"{value:.{digits}f} [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"


def summary_table(result: WindowResult) -> str:
    """One row per door sensor (mode, f0 and zeta with 95 % intervals, excitation, RMS,
    quality), the reasons below; what `busdoor analyze` prints and the demo reports."""
    delays = any(_delay_significant(e) for e in result.estimates.values())
    rows = [
        ("sensor", "mode", "f0 Hz [95 %]", "zeta [95 %]", "excitation Hz", "rms m/s^2", "quality")
        + (("delay ms [95 %]",) if delays else ())
    ]
    notes = []
    for door, e in result.estimates.items():
        row = _row(door, e)
        if delays:
            row += (_fmt(None if e.delay_s is None else 1e3 * e.delay_s,
                         e.delay_s_ci95 and tuple(1e3 * v for v in e.delay_s_ci95), 1),)
        rows.append(row)
        if e.reason:
            notes.append(f"  {door}: {e.reason}")
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(lines + notes)


DELAY_SHOWN_S = 0.002  # a door-minus-portal sensor delay beyond this (and its interval
#                        clear of 0) gets a column: separately clocked sensors lag by samples


def _delay_significant(e: DoorEstimate) -> bool:
    if e.delay_s is None or e.delay_s_ci95 is None:
        return False
    lo, hi = e.delay_s_ci95
    return abs(e.delay_s) > DELAY_SHOWN_S and (lo > 0 or hi < 0)


def _row(door: str, e: DoorEstimate) -> tuple[str, ...]:
    exc = "-" if e.excitation_hz is None else f"{e.excitation_hz:.3f}"
    rms = "-" if e.rms_ms2 is None else f"{e.rms_ms2:.4f}"
    return (
        door,
        e.mode or "-",
        _fmt(e.f0_hz, e.f0_hz_ci95, 3),
        _fmt(e.zeta, e.zeta_ci95, 4),
        exc,
        rms,
        e.quality,
    )
