"""Door wear detection on simulated fleets (truth known): recall and precision of the alarms,
the share of healthy doors alarmed, and the delay in days from wear start to the first alarm.

A. Row level, >= 200 door series per seed: the store rows are drawn from the simulator's truth
   with an estimator's 95 % interval (sd = half-width / 1.96): the widths given, and the widths
   `fleet analyze` measured in part B.
B. End to end: `simulate fleet` -> `fleet analyze` (Dask, the real analyzer) -> `fleet trend`.

    .venv/bin/python bench/bench_fleet_detection.py [buses_a] [seeds_a] [buses_b] [days_b]
"""

from __future__ import annotations

import contextlib
import io
import json
import statistics
import sys
import tempfile
from datetime import date
from pathlib import Path

import numpy as np

from busdoor_ros.cli import main as busdoor
from busdoor_ros.core.fleet.simfleet import DOORS, FIRST_DAY, plan_fleet, synthetic_rows
from busdoor_ros.core.fleet.store import FleetStore
from busdoor_ros.core.fleet.trend import trend


def score(doors: dict, alarms: list, first_day: date) -> dict:
    """doors: (bus, door) -> wear start day or None; alarms: objects with bus, door, alarmed_on."""
    first = {}
    for a in alarms:
        day = (a.alarmed_on - first_day).days
        first[(a.bus, a.door)] = min(first.get((a.bus, a.door), day), day)
    wearing = {k: s for k, s in doors.items() if s is not None}
    healthy = [k for k, s in doors.items() if s is None]
    hits = {k: first[k] - s for k, s in wearing.items() if k in first and first[k] >= s}
    early = [k for k, s in wearing.items() if k in first and first[k] < s]
    false = [k for k in healthy if k in first]
    alarmed = len(first)
    delays = list(hits.values())
    return {
        "doors": len(doors), "wearing": len(wearing), "healthy": len(healthy),
        "recall": len(hits) / len(wearing) if wearing else float("nan"),
        "precision": len(hits) / alarmed if alarmed else float("nan"),
        "healthy_alarmed": len(false) / len(healthy) if healthy else float("nan"),
        "early": len(early),
        "delay_median_d": statistics.median(delays) if delays else float("nan"),
        "delay_p90_d": float(np.percentile(delays, 90)) if delays else float("nan"),
        "delay_max_d": max(delays) if delays else float("nan"),
    }


def line(label: str, s: dict) -> str:
    return (f"{label:<52}{s['doors']:>6}{s['wearing']:>6}{s['recall']:>8.3f}{s['precision']:>8.3f}"
            f"{100 * s['healthy_alarmed']:>9.2f}{s['delay_median_d']:>7.1f}{s['delay_p90_d']:>6.1f}"
            f"{s['delay_max_d']:>6}")


HEAD = (f"{'fleet':<52}{'doors':>6}{'wear':>6}{'recall':>8}{'precis.':>8}{'healthy%':>9}"
        f"{'delay':>7}{'p90':>6}{'max':>6}")


def row_level(buses: int, seeds: int, f0_ci: float, zeta_ci: float, days=60, per_day=2,
              wander_scale=1.0) -> dict:
    total: dict = {}
    alarms, doors = [], {}
    for seed in range(100, 100 + seeds):
        plan = plan_fleet(buses, days, per_day, seed, wear=max(1, buses // 5),
                          wander_scale=wander_scale)
        result = trend(synthetic_rows(plan, f0_ci, zeta_ci, seed=seed + 1000))
        for b, ds in plan.doors.items():
            for d, t in ds.items():
                doors[(f"{seed}:{b}", d)] = t.wear_start_day
        for a in result.alarms:
            a.bus = f"{seed}:{a.bus}"
            alarms.append(a)
    total = score(doors, alarms, FIRST_DAY)
    return total


def end_to_end(buses: int, days: int, tmp: Path) -> tuple[dict, float, float]:
    root, db = tmp / "fleet", tmp / "fleet.duckdb"
    quiet = contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO())
    with quiet[0], quiet[1]:
        assert busdoor(["simulate", "fleet", str(root), "--buses", str(buses), "--days", str(days),
                        "--per-day", "1", "--wear", str(max(1, buses // 3)), "--seed", "7",
                        "--duration", "30"]) == 0
        assert busdoor(["fleet", "analyze", str(root), "--db", str(db), "--quiet"]) == 0
        assert busdoor(["fleet", "trend", "--db", str(db), "--json", str(tmp / "a.json")]) == 0
    truth = json.loads((tmp / "fleet.truth.json").read_text())
    with FleetStore(db, read_only=True) as store:
        rows = store.door_rows()
    f0_ci = statistics.median((r["f0_hi_hz"] - r["f0_lo_hz"]) / 2 / r["f0_hz"] for r in rows)
    zeta_ci = statistics.median((r["zeta_hi"] - r["zeta_lo"]) / 2 / r["zeta"] for r in rows)
    result = trend(rows)
    doors = {(b, d): t["wear_start_day"] for b, ds in truth["doors"].items() for d, t in ds.items()}
    assert len(doors) == buses * len(DOORS)
    return score(doors, result.alarms, FIRST_DAY), f0_ci, zeta_ci


def main(buses_a=100, seeds_a=3, buses_b=10, days_b=20) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        e2e, f0_ci, zeta_ci = end_to_end(buses_b, days_b, Path(tmp))
    print(HEAD)
    print(line(f"B end to end: {buses_b} buses x {days_b} d x 1 x 30 s", e2e))
    for f0, ze, scale, what in ((f0_ci, zeta_ci, 1.0, "intervals as in B"),
                                (0.002, 0.02, 1.0, "intervals 0.2 % / 2 %"),
                                (0.005, 0.05, 1.0, "intervals 0.5 % / 5 %"),
                                (f0_ci, zeta_ci, 1.5, "as in B, wander 1.5 x prior"),
                                (f0_ci, zeta_ci, 2.0, "as in B, wander 2 x prior")):
        s = row_level(buses_a, seeds_a, f0, ze, wander_scale=scale)
        print(line(f"A {seeds_a}x{buses_a} buses x 60 d x 2, {what}", s))
    print(f"(measured 95 % half-widths in B: f0 {100 * f0_ci:.3f} %, zeta {100 * zeta_ci:.2f} %; "
          "daily wander sd 0.5 % of f0, 3 % of zeta; wear: f0 -3..-8 %, zeta +20..50 % by the "
          "last day; recall counts alarms on or after the wear start; delay in days)")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:]))
