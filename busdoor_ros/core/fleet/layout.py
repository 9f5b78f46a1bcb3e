"""The fleet layout: ROOT/<bus_id>/<start time>.<csv | bag> (or a folder of one file per sensor),
start in ISO 8601 with '-' for ':'.

`2026-03-02T07-45-00.csv` is UTC; a zone in the name wins (`...07-45-00+01-00`, `...Z`);
fractional seconds are allowed (`07-45-00.250`). A bag's own start time wins over its name when
its stamps are wall-clock times (see tasks.start_time). Anything else under ROOT is skipped with
a reason, never silently.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path

from busdoor_ros.core.bags import BAG_SUFFIXES, is_bag_dir

_START = re.compile(
    r"^(?P<date>\d{4}-\d{2}-\d{2})T(?P<h>\d{2})-(?P<m>\d{2})-(?P<s>\d{2})(?:\.(?P<frac>\d{1,9}))?"
    r"(?P<tz>Z|[+-]\d{2}(?:-?\d{2})?)?$"
)
_BUS_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class FleetEntry:
    """One recording of the fleet: `key` (bus/name, relative to ROOT) identifies it in the store."""

    bus: str
    path: Path
    start_utc: datetime  # from the name (timezone-aware, UTC)
    kind: str  # 'csv', 'bag' or 'sensors' (a folder of one file per sensor)

    @property
    def key(self) -> str:
        return f"{self.bus}/{self.path.name}"


def parse_start(stem: str) -> datetime | None:
    """The UTC start time a recording's name gives, or None when it is not one."""
    match = _START.match(stem)
    if not match:
        return None
    frac = (match["frac"] or "").ljust(6, "0")[:6]
    try:
        naive = datetime.fromisoformat(
            f"{match['date']}T{match['h']}:{match['m']}:{match['s']}.{frac or '000000'}"
        )
    except ValueError:
        return None
    tz = match["tz"]
    offset = timedelta(0)
    if tz and tz != "Z":
        digits = tz[1:].replace("-", "")
        hours, minutes = int(digits[:2]), int(digits[2:] or 0)
        if hours > 23 or minutes > 59:
            return None
        offset = timedelta(hours=hours, minutes=minutes) * (1 if tz[0] == "+" else -1)
    return (naive - offset).replace(tzinfo=timezone.utc)


def _recording(path: Path) -> tuple[str, str] | None:
    """(stem, kind) of a path that is a recording in the layout, else None."""
    if path.is_dir():
        if not is_bag_dir(path):  # a folder of one file per sensor
            return (path.name, "sensors") if any(p.is_file() for p in path.iterdir()) else None
        if not (path / "metadata.yaml").exists():
            return None
        stem = path.name[:-4] if path.name.endswith(".bag") else path.name
        return stem, "bag"
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return path.name[: -len(suffix)], "csv"
    if suffix in BAG_SUFFIXES:
        return path.name[: -len(suffix)], "bag"
    return None


def scan_fleet(root: str | Path) -> tuple[list[FleetEntry], list[tuple[str, str]]]:
    """(entries sorted by bus and start, [(path, reason skipped)]) of the fleet under `root`."""
    root = Path(root)
    entries: list[FleetEntry] = []
    skipped: list[tuple[str, str]] = []
    for bus_dir in sorted(root.iterdir()):
        if not bus_dir.is_dir():
            skipped.append((str(bus_dir), "a file directly under ROOT (expected ROOT/<bus>/...)"))
            continue
        if (bus_dir / "metadata.yaml").exists():
            skipped.append((str(bus_dir), "a bag directly under ROOT, not in a bus folder"))
            continue
        if not _BUS_ID.match(bus_dir.name):
            skipped.append((str(bus_dir), "not a bus id (letters, digits, '_', '-', '.')"))
            continue
        for path in sorted(bus_dir.iterdir()):
            found = _recording(path)
            if found is None:
                skipped.append((str(path), "not a CSV, bag or folder of sensor files"))
                continue
            stem, kind = found
            start = parse_start(stem)
            if start is None:
                skipped.append(
                    (str(path), "name is not a start time like 2026-03-02T07-45-00[Z|+01-00]")
                )
                continue
            entries.append(FleetEntry(bus_dir.name, path, start, kind))
    entries.sort(key=lambda e: (e.bus, e.start_utc, e.path.name))
    return entries, skipped


def start_name(start_utc: datetime) -> str:
    """The file stem for a start time (UTC, whole seconds): 2026-03-02T07-45-00."""
    return start_utc.astimezone(timezone.utc).strftime("%Y-%m-%dT%H-%M-%S")
