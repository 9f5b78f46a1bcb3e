"""A simulated fleet in the fleet layout, with its truth: each bus its own doors (f0 8-13 Hz,
zeta 0.04-0.09), a daily wander (sd 0.5 % of f0, 3 % of zeta; shared by the day's recordings of a
door, 0.1 % / 0.5 % more per recording for load), and `wear` doors that wear from a random day
on: f0 falling 3-8 % by the end of the period, zeta rising 20-50 %, both linearly.

plan_fleet gives the truth of every recording; write_fleet renders it with the simulator
(ROOT/<bus>/<start>.csv, truth in ROOT.truth.json beside the folder); synthetic_rows draws store
rows from the truth with an estimator's 95 % interval width, for detection studies on thousands
of door series without simulating every recording.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from datetime import date, datetime, timedelta, timezone
from pathlib import Path

import numpy as np

from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.fleet.layout import start_name
from busdoor_ros.core.recording import write_csv
from busdoor_ros.core.sim import LeafParams, Scenario, simulate
from busdoor_ros.core.thesis import LEAF_MASS_KG

DOORS = ("left", "right")
FIRST_DAY = date(2026, 3, 2)
MASS_KG = LEAF_MASS_KG


@dataclass
class DoorTruth:
    f0_hz: float  # before wear, without wander
    zeta: float
    wear_start_day: int | None = None  # day index wear begins (None: healthy)
    f0_drop_rel: float = 0.0  # reached on the last day
    zeta_rise_rel: float = 0.0

    def factors(self, day: int, days: int) -> tuple[float, float]:
        """(f0, zeta) wear factors on `day` (1, 1 before wear starts)."""
        if self.wear_start_day is None or day < self.wear_start_day:
            return 1.0, 1.0
        progress = (day - self.wear_start_day + 1) / (days - self.wear_start_day)
        return 1.0 - self.f0_drop_rel * progress, 1.0 + self.zeta_rise_rel * progress


@dataclass
class RecordingTruth:
    bus: str
    day: int
    start_utc: str  # ISO 8601
    seed: int
    f0_hz: dict[str, float]
    zeta: dict[str, float]


@dataclass
class FleetPlan:
    buses: int
    days: int
    per_day: int
    seed: int
    wear: int
    doors: dict[str, dict[str, DoorTruth]] = field(default_factory=dict)
    recordings: list[RecordingTruth] = field(default_factory=list)

    def to_json(self) -> dict:
        out = asdict(self)
        out["wander_rel_sd"] = {"f0_day": F0_WANDER_DAY, "f0_recording": F0_WANDER_REC,
                                "zeta_day": ZETA_WANDER_DAY, "zeta_recording": ZETA_WANDER_REC}
        out["first_day"] = FIRST_DAY.isoformat()
        return out


F0_WANDER_DAY, F0_WANDER_REC = 0.005, 0.001
ZETA_WANDER_DAY, ZETA_WANDER_REC = 0.03, 0.005


def plan_fleet(buses: int, days: int, per_day: int, seed: int, wear: int,
               wander_scale: float = 1.0) -> FleetPlan:
    """The truth of a fleet; wander_scale multiplies every wander sd (robustness studies)."""
    for name, value, least in (("buses", buses, 1), ("days", days, 4), ("per_day", per_day, 1)):
        if value < least:
            raise ParameterError(f"--{name.replace('_', '-')} must be >= {least}, got {value}")
    if not 0 <= wear <= buses * len(DOORS):
        raise ParameterError(f"--wear must be in 0..{buses * len(DOORS)} (doors), got {wear}")
    rng = np.random.default_rng(seed)
    plan = FleetPlan(buses, days, per_day, seed, wear)
    names = [f"bus{i:03d}" for i in range(buses)]
    for bus in names:
        plan.doors[bus] = {d: DoorTruth(float(rng.uniform(8.0, 13.0)),
                                        float(rng.uniform(0.04, 0.09))) for d in DOORS}
    all_doors = [(b, d) for b in names for d in DOORS]
    for i in rng.permutation(len(all_doors))[:wear]:
        bus, door = all_doors[i]
        t = plan.doors[bus][door]
        t.wear_start_day = int(rng.integers(max(1, days // 4), max(2, (2 * days) // 3)))
        t.f0_drop_rel = float(rng.uniform(0.03, 0.08))
        t.zeta_rise_rel = float(rng.uniform(0.2, 0.5))
    day0 = datetime(FIRST_DAY.year, FIRST_DAY.month, FIRST_DAY.day, 6, tzinfo=timezone.utc)
    for bus in names:
        for day in range(days):
            wander = {d: (rng.normal(0, F0_WANDER_DAY * wander_scale),
                          rng.normal(0, ZETA_WANDER_DAY * wander_scale)) for d in DOORS}
            for r in range(per_day):
                minutes = int(r * 14 * 60 / per_day + rng.integers(0, 30))
                start = day0 + timedelta(days=day, minutes=minutes)
                f0, zeta = {}, {}
                for d in DOORS:
                    t = plan.doors[bus][d]
                    wf, wz = t.factors(day, days)
                    f0[d] = t.f0_hz * wf * (1 + wander[d][0]
                                            + rng.normal(0, F0_WANDER_REC * wander_scale))
                    zeta[d] = t.zeta * wz * (1 + wander[d][1]
                                             + rng.normal(0, ZETA_WANDER_REC * wander_scale))
                plan.recordings.append(RecordingTruth(
                    bus, day, start.isoformat(), int(rng.integers(0, 2**31 - 1)), f0, zeta))
    return plan


def leaf(f0_hz: float, zeta: float):
    k = MASS_KG * (2 * math.pi * f0_hz) ** 2
    return LeafParams(MASS_KG, k, 2 * zeta * math.sqrt(k * MASS_KG))


def recording_path(root: Path, r: RecordingTruth) -> Path:
    return root / r.bus / f"{start_name(datetime.fromisoformat(r.start_utc))}.csv"


def render_recording(root: str, r: RecordingTruth, duration_s: float) -> str:
    """Simulate one recording of the plan into the layout; returns its path."""
    leaves = {d: leaf(r.f0_hz[d], r.zeta[d]) for d in DOORS}
    rec = simulate(Scenario(duration_s=duration_s, leaves=leaves), seed=r.seed).recording
    path = recording_path(Path(root), r)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".csv.partial")
    write_csv(rec, tmp)
    tmp.replace(path)
    return str(path)


def truth_path(root: str | Path) -> Path:
    root = Path(root)
    return root.with_name(root.name + ".truth.json")


def write_truth(plan: FleetPlan, root: str | Path) -> Path:
    path = truth_path(root)
    path.write_text(json.dumps(plan.to_json(), indent=1))
    return path


def synthetic_rows(plan: FleetPlan, f0_ci_rel: float, zeta_ci_rel: float, seed: int) -> list[dict]:
    """Store rows as `fleet analyze` would write them: the truth plus an estimation error whose
    sd is the 95 % half-width / 1.96 (relative), with that interval."""
    rng = np.random.default_rng(seed)
    rows = []
    for r in plan.recordings:
        for d in DOORS:
            row = {"bus": r.bus, "door": d, "recording": f"{r.bus}/{r.start_utc}",
                   "start_utc": datetime.fromisoformat(r.start_utc), "quality": "good"}
            for q, truth, rel in (("f0", r.f0_hz[d], f0_ci_rel), ("zeta", r.zeta[d], zeta_ci_rel)):
                est = truth * math.exp(rng.normal(0, rel / 1.96))
                cols = ("f0_hz", "f0_lo_hz", "f0_hi_hz") if q == "f0" else ("zeta", "zeta_lo",
                                                                            "zeta_hi")
                row.update({cols[0]: est, cols[1]: est * math.exp(-rel),
                            cols[2]: est * math.exp(rel)})
            rows.append(row)
    return rows
