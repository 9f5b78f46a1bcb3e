"""One recording of the fleet -> its door rows: the work of one Dask task (or one process).

Never raises: a recording that cannot be analysed comes back with the reason, so one bad file is
one failure row, not the end of the run.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, field
from datetime import datetime, timezone

from busdoor_ros.core.bags import read_recording
from busdoor_ros.core.errors import BusdoorError, RecordingError
from busdoor_ros.core.fleet.layout import FleetEntry
from busdoor_ros.core.gap import diagnose
from busdoor_ros.core.modal import AnalyzerConfig, analyze_whole

EPOCH_2000_S = 946684800.0  # stamps from here on are wall-clock times, not time since start


@dataclass
class TaskResult:
    key: str
    bus: str
    path: str
    rows: list[dict] = field(default_factory=list)
    error: str | None = None  # reason, when the recording could not be analysed
    elapsed_s: float = 0.0


@dataclass(frozen=True)
class TaskOptions:
    units: str | None = None
    lenient: bool = False
    axis: str = "y"
    reference: str = "portal"
    gap: bool = False
    topics: dict | None = None  # sensor -> Imu topic of another driver's bags
    axes: dict | None = None  # sensor -> its axis along the door normal ('-x')
    sensor_files: dict | None = None  # sensor -> its file inside each per-sensor folder


def start_time(entry: FleetEntry, first_stamp_s: float) -> datetime:
    """A bag's own start time wins when its stamps are wall-clock times; else the name's."""
    if entry.kind == "bag" and first_stamp_s >= EPOCH_2000_S:
        return datetime.fromtimestamp(first_stamp_s, tz=timezone.utc)
    return entry.start_utc


def analyze_entry(entry: FleetEntry, options: TaskOptions) -> TaskResult:
    t0 = time.perf_counter()
    result = TaskResult(entry.key, entry.bus, str(entry.path))
    try:
        result.rows = _rows(entry, options)
    except BusdoorError as exc:
        result.error = str(exc)
    except Exception as exc:  # a bug must not end the fleet run: record it with where it was
        where = traceback.extract_tb(exc.__traceback__)[-1]
        result.error = (f"{entry.path}: internal error {type(exc).__name__}: {exc} "
                        f"(at {where.filename}:{where.lineno})")
    result.elapsed_s = time.perf_counter() - t0
    return result


def _rows(entry: FleetEntry, options: TaskOptions) -> list[dict]:
    files = options.sensor_files if entry.kind == "sensors" else None
    rec = read_recording(entry.path, options.units, options.lenient, options.topics, options.axes,
                         sensor_files=files)
    reference = options.reference if options.reference in rec.sensors else ""
    sensors = rec.sensors if reference else tuple(s for s in rec.sensors if s != "portal")
    cfg = AnalyzerConfig(sensors=sensors, reference=reference, axis=options.axis)
    if not cfg.doors:
        raise RecordingError(f"{entry.path}: no door sensor besides the reference {reference}")
    whole = analyze_whole(rec, cfg)
    if whole is None:
        raise RecordingError(
            f"{entry.path}: too short to analyse: {rec.n_samples} samples ({rec.duration_s:.3g} s)"
        )
    gap = _gap(rec) if options.gap else {}
    start = start_time(entry, float(rec.time_s[0]))
    rows = []
    for door, est in whole.estimates.items():
        f0_ci, zeta_ci = est.f0_hz_ci95 or (None, None), est.zeta_ci95 or (None, None)
        delay_ci = getattr(est, "delay_s_ci95", None) or (None, None)
        rows.append({
            "recording": entry.key, "door": door, "bus": entry.bus, "start_utc": start,
            "duration_s": rec.duration_s,
            "f0_hz": est.f0_hz, "f0_lo_hz": f0_ci[0], "f0_hi_hz": f0_ci[1],
            "zeta": est.zeta, "zeta_lo": zeta_ci[0], "zeta_hi": zeta_ci[1],
            "delay_s": getattr(est, "delay_s", None),
            "delay_lo_s": delay_ci[0], "delay_hi_s": delay_ci[1],
            "quality": est.quality, "reason": est.reason or None,
            "excitation_hz": est.excitation_hz, "rms_ms2": est.rms_ms2, **gap,
        })
    return [{k: _plain(v) for k, v in r.items()} for r in rows]


def _gap(rec) -> dict:
    diag = diagnose(rec)
    return {
        "gap_verdict": diag.verdict,
        "gap_effect": diag.effect, "gap_before": diag.gap_before, "gap_after": diag.gap_after,
    }


def _plain(value):
    """numpy scalars -> Python floats (the store and pickles take those everywhere)."""
    if hasattr(value, "item") and not isinstance(value, datetime):
        return value.item()
    return value
