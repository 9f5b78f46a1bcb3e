"""The fleet layout ROOT/<bus>/<start>.<csv|bag>: start times from names (UTC unless a zone is
given), a bag's own wall-clock start winning, and everything else skipped with a reason."""

from datetime import datetime, timedelta, timezone
from pathlib import Path

from busdoor_ros.core.fleet.layout import FleetEntry, parse_start, scan_fleet, start_name
from busdoor_ros.core.fleet.tasks import start_time

UTC = timezone.utc


def test_start_times_from_names():
    assert parse_start("2026-03-02T07-45-00") == datetime(2026, 3, 2, 7, 45, tzinfo=UTC)
    assert parse_start("2026-03-02T07-45-00Z") == datetime(2026, 3, 2, 7, 45, tzinfo=UTC)
    assert parse_start("2026-03-02T07-45-00+01-00") == datetime(2026, 3, 2, 6, 45, tzinfo=UTC)
    assert parse_start("2026-03-02T07-45-00-0530") == datetime(2026, 3, 2, 13, 15, tzinfo=UTC)
    assert parse_start("2026-03-02T07-45-00.250") == datetime(2026, 3, 2, 7, 45, 0, 250000,
                                                             tzinfo=UTC)
    for bad in ("2026-03-02T07:45:00", "2026-02-30T07-45-00", "drive1", "2026-03-02T25-00-00",
                "2026-03-02T07-45-00+25-00"):
        assert parse_start(bad) is None, bad
    when = datetime(2026, 3, 2, 7, 45, 9, tzinfo=UTC)
    assert parse_start(start_name(when)) == when


def test_scan_keeps_recordings_and_names_everything_else(tmp_path):
    (tmp_path / "bus1").mkdir()
    (tmp_path / "bus1" / "2026-03-02T07-45-00.csv").write_text("x")
    (tmp_path / "bus1" / "2026-03-01T07-45-00+02-00.mcap").write_bytes(b"x")
    bag = tmp_path / "bus1" / "2026-03-03T08-00-00"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("x")
    (tmp_path / "bus1" / "drive7.csv").write_text("x")
    (tmp_path / "bus1" / "notes.txt").write_text("x")
    (tmp_path / "bus1" / "empty_dir").mkdir()
    (tmp_path / "README.md").write_text("x")
    (tmp_path / "loose_bag").mkdir()
    (tmp_path / "loose_bag" / "metadata.yaml").write_text("x")
    entries, skipped = scan_fleet(tmp_path)
    assert [(e.bus, e.path.name, e.kind) for e in entries] == [
        ("bus1", "2026-03-01T07-45-00+02-00.mcap", "bag"),
        ("bus1", "2026-03-02T07-45-00.csv", "csv"),
        ("bus1", "2026-03-03T08-00-00", "bag"),
    ]
    assert entries[0].start_utc == datetime(2026, 3, 1, 5, 45, tzinfo=UTC)
    assert {Path(p).name for p, _ in skipped} == {
        "drive7.csv", "notes.txt", "empty_dir", "README.md", "loose_bag"}
    assert all(reason for _, reason in skipped)


def test_a_bags_wall_clock_start_wins_over_its_name():
    named = datetime(2026, 3, 2, 7, 45, tzinfo=UTC)
    bag = FleetEntry("bus1", Path("bus1/2026-03-02T07-45-00"), named, "bag")
    csv = FleetEntry("bus1", Path("bus1/2026-03-02T07-45-00.csv"), named, "csv")
    own = named + timedelta(seconds=37)
    assert start_time(bag, own.timestamp()) == own
    assert start_time(bag, 0.0) == named  # stamps from 0: time since start, the name wins
    assert start_time(csv, own.timestamp()) == named
