"""Sensor streams with their own clocks -> one time grid.

On a bus every accelerometer has its own clock and driver: the streams never share stamps
exactly, may run at different rates, jitter, drop or repeat samples, and drift apart (up to
~100 ppm). Every consumer (bag reader, replay, analyzer, gap node) puts them on one grid with
`interpolate`, a 4-point Lagrange (cubic) interpolation on each stream's own stamps:

- at a grid time that is one of the stream's stamps it returns that sample exactly, so streams
  that already share stamps pass through unchanged (CSV -> bag -> CSV stays exact);
- between stamps its error for a sinusoid of frequency f sampled at fs is at most
  (3/128) (2 pi f / fs)^4 of the amplitude for uniform stamps: 8.5e-5 at 10 Hz and 256 Hz,
  1.4e-3 at 20 Hz, 0.7 % at 30 Hz (tested); a sub-sample clock offset is thus removed, not
  left as a phase ramp that the modal fit would read as damping;
- a single dropped sample is bridged (the cubic over a step of two, counted as missing);
  no value is made up across a longer gap: a grid time whose bracketing step is longer than
  FILL_STEPS median steps of that stream is left out and counted.

What the stamps cannot show (a sensor whose data lag its own stamps) is the analyzer's delay
estimate, not this module's business.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

GAP_STEPS = 1.5  # a step longer than this many median steps is a gap (dropped samples)
FILL_STEPS = 2.5  # ... and up to this long the cubic still bridges it: one dropped sample
SAME_RATE_REL = 1e-3  # rates closer than this are one nominal rate (drift reported in ppm)


@dataclass
class StreamReport:
    """How one stream met the grid: its own rate, offset and faults, all counted."""

    received: int
    duplicates: int = 0  # repeated stamps (the first is kept)
    out_of_order: int = 0  # stamps older than an earlier one (sorted back into place)
    gaps: int = 0  # steps longer than GAP_STEPS median steps
    missing: int = 0  # samples those gaps lack
    rate_hz: float = 0.0  # from the stream's own stamps over its whole span
    jitter_rel: float = 0.0  # max |step - median step| / median step outside gaps
    drift_ppm: float = 0.0  # rate against the grid's, where both are one nominal rate
    offset_s: float = 0.0  # median of (own stamp - nearest grid stamp): the clock offset
    interpolated: bool = False  # False: its stamps were the grid's, values passed through


@dataclass
class Aligned:
    """Streams on one grid: time_ns (n,), values[name] (n, k), with the grid's source."""

    time_ns: np.ndarray
    values: dict[str, np.ndarray]
    grid: str  # name of the stream whose stamps are the grid ('' when all shared stamps)
    reports: dict[str, StreamReport]
    skipped: dict[str, int] = field(default_factory=dict)  # reason -> count, for Recording


def clean(stamps_ns, values) -> tuple[np.ndarray, np.ndarray, int, int]:
    """(stamps sorted and unique, their values, duplicates, out_of_order) of one stream."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    values = np.asarray(values, dtype=np.float64)
    late = stamps < np.maximum.accumulate(stamps)
    out_of_order = int(np.count_nonzero(late))
    order = np.argsort(stamps, kind="stable")
    stamps, values = stamps[order], values[order]
    first = np.concatenate(([True], np.diff(stamps) != 0))
    return stamps[first], values[first], int(np.count_nonzero(~first)), out_of_order


def median_step_ns(stamps_ns: np.ndarray) -> float:
    steps = np.diff(stamps_ns)
    steps = steps[steps > 0]
    return float(np.median(steps)) if steps.size else 0.0


CLOCKS_NS = (1_000_000, 100_000, 10_000, 1_000, 100, 10)  # 1 ms ... 10 ns stamp clocks
DEQUANTISE_REL = 1e-3  # a clock coarser than this share of the step: stamps re-derived


@dataclass
class ClockFit:
    """A stream's sample clock from its stamps: t_k = origin + k step, k counting dropped ones.

    The step comes from a least-squares line through every stamp (not the median step, which a
    1 ms logger clock at 256 Hz, steps of 3 and 4 ms, turns into 250 Hz). resolution_ns is the
    coarsest clock (1 ms ... 10 ns) every stamp is a multiple of; jitter_rel the worst distance
    of a stamp from the line beyond that resolution, in steps."""

    step_ns: float
    origin_ns: float
    index: np.ndarray  # (n,) int64 sample number of each stamp (gaps skip numbers)
    resolution_ns: int
    jitter_rel: float
    max_residual_ns: float

    @property
    def rate_hz(self) -> float:
        return 1e9 / self.step_ns if self.step_ns > 0 else 0.0

    @property
    def quantised(self) -> bool:
        """Stamps of a regular clock read by a coarse one: the line explains them all."""
        return (self.resolution_ns >= DEQUANTISE_REL * self.step_ns
                and self.max_residual_ns <= self.resolution_ns)  # fmt: skip

    def uniform_ns(self) -> np.ndarray:
        """The stamps the line gives (integer ns)."""
        return np.rint(self.origin_ns + self.step_ns * self.index).astype(np.int64)


def fit_clock(stamps_ns) -> ClockFit:
    """ClockFit of increasing stamps (see ClockFit). A step longer than GAP_STEPS steps skips
    the samples it lacks; jitter (arrival stamps) does not, since the index is the nearest
    sample number, kept strictly increasing."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    n = stamps.size
    if n < 2:
        return ClockFit(0.0, float(stamps[0]) if n else 0.0, np.arange(n), 1, 0.0, 0.0)
    t = (stamps - stamps[0]).astype(np.float64)
    seq = np.arange(n)
    slope, origin = np.polyfit(seq.astype(np.float64), t, 1)  # no sample dropped?
    if np.max(np.abs(t - (origin + slope * seq))) < 0.5 * slope:  # yes: jitter at most
        return _clock_fit(stamps, t, seq, slope, origin)
    m = min(n - 1, 64)  # steps over m samples: jitter and a coarse clock shrink by 1/m
    slope, origin = float(np.median((t[m:] - t[:-m]) / m)), 0.0
    size = min(n, 32)
    while True:  # index from the line, the line from the index, over a growing prefix
        seq = np.arange(size)
        k = np.rint((t[:size] - origin) / slope).astype(np.int64)
        k = np.maximum.accumulate(k - seq) + seq  # strictly increasing sample numbers
        k -= k[0]
        if k[-1] > 0:
            slope, origin = np.polyfit(k.astype(np.float64), t[:size], 1)
        if size == n:
            break
        size = min(n, 2 * size)
    return _clock_fit(stamps, t, k, slope, origin)


def _clock_fit(stamps, t, k, slope, origin) -> ClockFit:
    """ClockFit of stamps on the line origin + slope k (t: stamps from the first, float)."""
    residual = t - (origin + slope * k)
    worst = float(np.max(np.abs(residual)))
    rel = stamps - stamps[0]
    resolution = 1
    for clock in CLOCKS_NS:
        if clock > slope / 2:
            continue
        rem = rel % clock
        if np.all(np.minimum(rem, clock - rem) <= clock * 1e-3 + 1):
            resolution = clock
            break
    jitter = max(0.0, worst - resolution) / slope
    return ClockFit(float(slope), float(stamps[0]) + float(origin), k, resolution, jitter, worst)


def interpolate(src_ns, src_values, target_ns, max_step_ns: float) -> tuple[np.ndarray, np.ndarray]:
    """Values of a stream (stamps src_ns (m,) increasing, values (m,) or (m, k)) at target_ns:
    (values (n,) or (n, k), ok (n,) bool). 4-point Lagrange on the stream's own stamps, linear
    where a neighbour lies across a gap or beyond the ends; ok is False outside the stream's
    span and inside steps longer than max_step_ns (nothing is invented there)."""
    src = np.asarray(src_ns, dtype=np.int64)
    vals = np.asarray(src_values, dtype=np.float64)
    target = np.asarray(target_ns, dtype=np.int64)
    flat = vals.ndim == 1
    v = vals[:, None] if flat else vals
    out = np.full((target.size, v.shape[1]), np.nan)
    ok = np.zeros(target.size, dtype=bool)
    if src.size == 0 or target.size == 0:
        return (out[:, 0] if flat else out), ok
    i1 = np.searchsorted(src, target, side="right") - 1  # src[i1] <= t < src[i1 + 1]
    exact = (i1 >= 0) & (src[np.clip(i1, 0, None)] == target)
    out[exact] = v[i1[exact]]
    ok[exact] = True
    inner = ~exact & (i1 >= 0) & (i1 < src.size - 1)
    i1 = np.clip(i1, 0, src.size - 2)
    s1, s2 = src[i1], src[i1 + 1]
    inner &= (s2 - s1) <= max_step_ns
    idx = np.flatnonzero(inner)
    if idx.size:
        out[idx], ok[idx] = _lagrange(src, v, target[idx], i1[idx], max_step_ns), True
    return (out[:, 0] if flat else out), ok


def _lagrange(src, v, t, i1, max_step_ns):
    """Cubic through four stamps around [src[i1], src[i1+1]] (centred, else one-sided beside
    an end or a gap) none of whose steps is a gap, else linear through src[i1], src[i1+1].
    Times relative to src[i1], in float64 ns."""
    n = src.size
    lo, hi = int(i1.min()) - 1, int(i1.max()) + 2
    if lo >= 0 and hi < n and np.all(np.diff(src[lo : hi + 1]) <= max_step_ns):
        return _centred_cubic(src, v, t, i1)  # the usual case: no gap, no end near
    k = np.zeros_like(i1)
    cubic = np.zeros(i1.size, dtype=bool)
    steps_ok = np.diff(src) <= max_step_ns
    for shift in (-1, -2, 0):  # centred first, then one-sided beside a gap or an end
        start = i1 + shift
        fits = ~cubic & (start >= 0) & (start <= n - 4)
        s0 = np.clip(start, 0, max(n - 4, 0))
        if n >= 4:
            fits &= steps_ok[s0] & steps_ok[s0 + 1] & steps_ok[s0 + 2]
        else:
            fits[:] = False
        k = np.where(fits, s0, k)
        cubic |= fits
    knots = np.clip(k[:, None] + np.arange(4), 0, n - 1)  # (m, 4) indices
    x = (src[knots] - src[i1][:, None]).astype(np.float64)
    xt = (t - src[i1]).astype(np.float64)[:, None]
    w = np.ones((t.size, 4))
    with np.errstate(divide="ignore", invalid="ignore"):  # weights of rows that go linear
        for j in range(4):
            for m in range(4):
                if m != j:
                    w[:, j] *= (xt[:, 0] - x[:, m]) / (x[:, j] - x[:, m])
    cubic_values = np.einsum("ij,ijk->ik", w, v[knots]) if cubic.any() else 0.0
    lin = xt / (src[i1 + 1] - src[i1]).astype(np.float64)[:, None]
    linear_values = (1.0 - lin) * v[i1] + lin * v[i1 + 1]
    return np.where(cubic[:, None], cubic_values, linear_values)


def _centred_cubic(src, v, t, i1):
    """Lagrange through src[i1-1 .. i1+2], closed-form weights (times relative to src[i1])."""
    base = src[i1]
    x = (t - base).astype(np.float64)
    x0 = (src[i1 - 1] - base).astype(np.float64)
    x2 = (src[i1 + 1] - base).astype(np.float64)
    x3 = (src[i1 + 2] - base).astype(np.float64)
    a, b, c = x - x0, x - x2, x - x3
    w0 = x * b * c / (x0 * (x0 - x2) * (x0 - x3))
    w1 = a * b * c / (-x0 * x2 * x3)
    w2 = a * x * c / ((x2 - x0) * x2 * (x2 - x3))
    w3 = a * x * b / ((x3 - x0) * x3 * (x3 - x2))
    return (
        w0[:, None] * v[i1 - 1] + w1[:, None] * v[i1] + w2[:, None] * v[i1 + 1]
        + w3[:, None] * v[i1 + 2]
    )  # fmt: skip


def _report(stamps: np.ndarray, received: int, duplicates: int, out_of_order: int):
    step = median_step_ns(stamps)
    rep = StreamReport(received, duplicates, out_of_order)
    if step <= 0:
        return rep, step
    steps = np.diff(stamps)
    long = steps > GAP_STEPS * step
    rep.gaps = int(np.count_nonzero(long))
    rep.missing = int(np.sum(np.rint(steps[long] / step) - 1)) if rep.gaps else 0
    regular = steps[~long]
    rep.jitter_rel = float(np.max(np.abs(regular - step)) / step) if regular.size else 0.0
    # Rate over the whole span, counting the samples the gaps lack: robust to jitter.
    span = float(stamps[-1] - stamps[0])
    rep.rate_hz = (stamps.size - 1 + rep.missing) * 1e9 / span if span > 0 else 0.0
    return rep, step


def align_streams(streams: dict[str, tuple], reference: str | None = None) -> Aligned:
    """Streams name -> (stamps_ns, values (m,) or (m, k)) on one grid.

    Streams that share every stamp keep them (no interpolation). Otherwise the grid is the
    stamps of the fastest stream (the reference among equally fast ones, then the first), and
    every other stream is interpolated onto it; grid times some stream cannot give (before its
    first or after its last sample, inside its gaps) are dropped and counted.
    """
    cleaned, reports, steps = {}, {}, {}
    for name, (stamps, values) in streams.items():
        s, v, dup, late = clean(stamps, values)
        cleaned[name] = (s, v)
        reports[name], steps[name] = _report(s, np.asarray(stamps).size, dup, late)
    skipped: dict[str, int] = {}
    for name, rep in reports.items():
        if rep.duplicates:
            skipped[f"duplicated stamp ({name})"] = rep.duplicates
    names = list(cleaned)
    first = cleaned[names[0]][0]
    if all(np.array_equal(cleaned[n][0], first) for n in names[1:]):
        return Aligned(first, {n: cleaned[n][1] for n in names}, "", reports, skipped)

    top = max(rep.rate_hz for rep in reports.values())
    fast = [n for n in names if reports[n].rate_hz >= top * (1 - SAME_RATE_REL)]
    grid_name = reference if reference in fast else fast[0]
    grid = cleaned[grid_name][0]
    keep = np.ones(grid.size, dtype=bool)
    values = {}
    grid_rate = reports[grid_name].rate_hz
    for name in names:
        s, v = cleaned[name]
        rep = reports[name]
        if grid_rate > 0 and abs(rep.rate_hz / grid_rate - 1) < SAME_RATE_REL:
            rep.drift_ppm = 1e6 * (rep.rate_hz / grid_rate - 1)
        if name == grid_name:
            values[name] = v
            continue
        j = np.clip(np.searchsorted(grid, s), 1, grid.size - 1)
        nearest = np.where(s - grid[j - 1] < grid[j] - s, grid[j - 1], grid[j])
        rep.offset_s = float(np.median(s - nearest)) / 1e9
        values[name], ok = interpolate(s, v, grid, FILL_STEPS * steps[name])
        rep.interpolated = not np.array_equal(s, grid)
        if rep.interpolated and rep.missing:
            skipped[f"samples {name} dropped (counted; single ones bridged by the cubic)"] = (
                rep.missing
            )
        lost = keep & ~ok
        if lost.any():
            skipped[f"grid time without a sample of {name} (edge or gap)"] = int(lost.sum())
        keep &= ok
    kept = {n: v[keep] for n, v in values.items()}
    return Aligned(grid[keep], kept, grid_name, reports, skipped)


class GridResampler:
    """One live stream onto the grid origin_ns + k dt_ns, chunk by chunk, with `interpolate`.

    A grid time is given once three of the stream's stamps follow it (every knot the cubic
    may choose), and the gap threshold comes from the stream's own first PROBE stamps, so the
    numbers do not depend on how the stream is chunked. A stream already on the grid passes
    through exactly (held back by three samples).
    """

    PROBE = 32

    def __init__(self, origin_ns: int, dt_ns: int) -> None:
        self.origin_ns, self.dt_ns = int(origin_ns), int(dt_ns)
        self._src = np.zeros(0, dtype=np.int64)
        self._val = np.zeros(0)
        self._next_k: int | None = None
        self.max_step_ns: float | None = None
        self.rate_hz = 0.0  # the stream's own rate, once probed

    def push(self, stamps_ns: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Increasing stamps (n,) and values (n,) in; (grid stamps, values) ready out."""
        self._src = np.concatenate([self._src, np.asarray(stamps_ns, dtype=np.int64)])
        self._val = np.concatenate([self._val, np.asarray(values, dtype=np.float64)])
        if self.max_step_ns is None:
            if self._src.size < self.PROBE:
                return np.zeros(0, dtype=np.int64), np.zeros(0)
            step = median_step_ns(self._src[: self.PROBE])
            self.max_step_ns, self.rate_hz = FILL_STEPS * step, 1e9 / step
        if self._next_k is None:
            self._next_k = -(-(int(self._src[0]) - self.origin_ns) // self.dt_ns)  # ceil
        if self._src.size < 4:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        last_k = (int(self._src[-3]) - 1 - self.origin_ns) // self.dt_ns  # t < src[-3]
        if last_k < self._next_k:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        grid = self.origin_ns + np.arange(self._next_k, last_k + 1, dtype=np.int64) * self.dt_ns
        out, ok = interpolate(self._src, self._val, grid, self.max_step_ns)
        self._next_k = last_k + 1
        # keep the knots later grid times may need: from 2 stamps before the next one
        keep_from = max(0, int(np.searchsorted(self._src, grid[-1], side="right")) - 3)
        self._src, self._val = self._src[keep_from:], self._val[keep_from:]
        return grid[ok], out[ok]

    def flush(self) -> tuple[np.ndarray, np.ndarray]:
        """The end of the stream: the grid times up to its last stamp, held back so far."""
        if self._next_k is None or self.max_step_ns is None or self._src.size == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        last_k = (int(self._src[-1]) - self.origin_ns) // self.dt_ns
        if last_k < self._next_k:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        grid = self.origin_ns + np.arange(self._next_k, last_k + 1, dtype=np.int64) * self.dt_ns
        out, ok = interpolate(self._src, self._val, grid, self.max_step_ns)
        self._next_k = last_k + 1
        return grid[ok], out[ok]
