"""Per door f0 / zeta series and a change detector that knows the estimates' intervals and the
door's normal day-to-day wander.

Model, per door and quantity q (f0 or zeta), in log units so changes are relative: the day's
value y_d = ln q is the inverse-variance mean of that day's estimates (variance se_d^2 from
their 95 % intervals) and y_d = mu + w_d + e_d with w_d the day's wander (sd sigma_w: the prior,
0.5 % for f0, or what the baseline days show, whichever is larger) and e_d the estimation error.
mu is the mean of the first baseline days. A two-sided CUSUM on z_d = (y_d - mu) / sd_d with
reference k = 1.5 and threshold h = 6 (sd units) alarms when the door has moved beyond wander
and intervals: with a baseline of 7 days, 0 of 540 healthy 60-day door series alarmed on the
simulated fleets of seeds 0-2 (k = 1: 2.4 %), a 3 % fall of f0 over 40 days found in ~9 days.
`since` is the CUSUM's change point (the day after its last zero before the alarm);
`change_rel` the move of the last days against the baseline; `confidence` the two-sided normal
probability that this move is not wander plus estimation error.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from datetime import date

import numpy as np

Z95 = 1.959963984540054
QUANTITIES = {"f0": ("f0_hz", "f0_lo_hz", "f0_hi_hz"), "zeta": ("zeta", "zeta_lo", "zeta_hi")}


@dataclass(frozen=True)
class TrendSettings:
    wander_rel: dict = field(default_factory=lambda: {"f0": 0.005, "zeta": 0.03})  # sd per day
    baseline_days: int = 7  # at most this many first days (and at most a third of the series)
    min_baseline_days: int = 3
    k: float = 1.5  # CUSUM reference, in sd
    h: float = 6.0  # CUSUM threshold, in sd (k, h chosen on simulated fleets of seeds 0-2)
    recent_days: int = 3  # days averaged for change_rel


@dataclass
class Series:
    """One door's daily values of one quantity (days as dates, values in the quantity's unit)."""

    bus: str
    door: str
    quantity: str
    days: list[date]
    value: np.ndarray  # daily inverse-variance mean (quantity's unit)
    lo: np.ndarray  # its 95 % interval from the estimates alone
    hi: np.ndarray
    n_estimates: np.ndarray
    cusum_hi: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cusum_lo: np.ndarray = field(default_factory=lambda: np.zeros(0))
    baseline: float = float("nan")
    wander_rel: float = float("nan")
    alarm: Alarm | None = None


@dataclass
class Alarm:
    bus: str
    door: str
    quantity: str
    since: date  # first day of the change
    alarmed_on: date  # the day the CUSUM crossed h
    change_rel: float
    confidence: float

    def as_json(self) -> dict:
        """The ALARMS.json entry, exactly these keys."""
        return {"bus": self.bus, "door": self.door, "quantity": self.quantity,
                "since": self.since.isoformat(), "change_rel": self.change_rel,
                "confidence": self.confidence}


@dataclass
class TrendResult:
    series: list[Series]
    alarms: list[Alarm]
    unused: dict[str, int]  # reason -> rows not used (no estimate, no interval)
    short: list[tuple[str, str, str]]  # (bus, door, quantity) with too few days to judge


def daily_series(rows: list[dict], quantity: str) -> tuple[dict, dict[str, int]]:
    """(bus, door) -> (days, y, var) in log units of `quantity`, and unused rows by reason."""
    col, col_lo, col_hi = QUANTITIES[quantity]
    per_day: dict = defaultdict(lambda: defaultdict(list))
    unused: dict[str, int] = defaultdict(int)
    for r in rows:
        q, lo, hi = r.get(col), r.get(col_lo), r.get(col_hi)
        if q is None or not (q > 0):
            unused[f"{quantity}: no estimate ({r.get('quality') or 'unknown'})"] += 1
            continue
        if lo is None or hi is None or not (0 < lo <= q <= hi) or hi == lo:
            unused[f"{quantity}: no usable 95 % interval"] += 1
            continue
        se = (math.log(hi) - math.log(lo)) / (2 * Z95)
        day = r["start_utc"].date() if hasattr(r["start_utc"], "date") else r["start_utc"]
        per_day[(r["bus"], r["door"])][day].append((math.log(q), se * se))
    out = {}
    for key, days in per_day.items():
        ordered = sorted(days)
        y, var, n = [], [], []
        for d in ordered:
            vals = np.array(days[d])
            w = 1.0 / vals[:, 1]
            y.append(float(np.sum(w * vals[:, 0]) / np.sum(w)))
            var.append(float(1.0 / np.sum(w)))
            n.append(len(vals))
        out[key] = (ordered, np.array(y), np.array(var), np.array(n))
    return out, dict(unused)


def detect(series: Series, y: np.ndarray, var: np.ndarray, s: TrendSettings) -> None:
    """Fill in baseline, wander, CUSUMs and the alarm of one series (log values y, var)."""
    n = y.size
    b = min(s.baseline_days, max(s.min_baseline_days, n // 3))
    base_y, base_var = y[:b], var[:b]
    prior = s.wander_rel[series.quantity]
    spread = float(np.var(base_y, ddof=1)) - float(np.mean(base_var)) if b > 1 else 0.0
    wander = math.sqrt(max(prior * prior, spread))
    w = 1.0 / (wander**2 + base_var)
    mu = float(np.sum(w * base_y) / np.sum(w))
    var_mu = float(1.0 / np.sum(w))
    sd = np.sqrt(wander**2 + var + var_mu)
    z = (y - mu) / sd
    hi, lo = np.zeros(n), np.zeros(n)
    for i in range(b, n):
        hi[i] = max(0.0, hi[i - 1] + z[i] - s.k)
        lo[i] = max(0.0, lo[i - 1] - z[i] - s.k)
    series.cusum_hi, series.cusum_lo = hi, lo
    series.baseline, series.wander_rel = math.exp(mu), wander
    crossed = np.flatnonzero((hi > s.h) | (lo > s.h))
    if crossed.size == 0:
        return
    i = int(crossed[0])
    path = hi if hi[i] > s.h else lo
    start = i
    while start > b and path[start - 1] > 0:
        start -= 1
    recent = slice(max(start, n - s.recent_days), n)
    m = recent.stop - recent.start
    shift = float(np.mean(y[recent]) - mu)
    sd_shift = math.sqrt(wander**2 / m + float(np.mean(var[recent])) / m + var_mu)
    confidence = math.erf(abs(shift) / sd_shift / math.sqrt(2.0))
    series.alarm = Alarm(series.bus, series.door, series.quantity, series.days[start],
                         series.days[i], math.expm1(shift), confidence)


def trend(rows: list[dict], settings: TrendSettings | None = None) -> TrendResult:
    """Series, alarms and the bookkeeping of unused rows for every bus, door and quantity."""
    s = settings or TrendSettings()
    out, alarms, unused, short = [], [], {}, []
    for quantity in QUANTITIES:
        per_door, skipped = daily_series(rows, quantity)
        unused.update(skipped)
        for (bus, door), (days, y, var, n) in sorted(per_door.items()):
            half = Z95 * np.sqrt(var)
            series = Series(bus, door, quantity, days, np.exp(y), np.exp(y - half),
                            np.exp(y + half), n)
            if len(days) < s.min_baseline_days + 1:
                short.append((bus, door, quantity))
            else:
                detect(series, y, var, s)
            out.append(series)
            if series.alarm:
                alarms.append(series.alarm)
    return TrendResult(out, alarms, unused, short)
