"""`busdoor fleet analyze ROOT --db FLEET_DB` and `busdoor fleet trend --db FLEET_DB --json A`."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from busdoor_ros.cli.options import add_source_maps, sensor_files, source_maps
from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.fleet.layout import scan_fleet
from busdoor_ros.core.fleet.report import write_report
from busdoor_ros.core.fleet.run import run_fleet
from busdoor_ros.core.fleet.store import FleetStore
from busdoor_ros.core.fleet.tasks import TaskOptions
from busdoor_ros.core.fleet.trend import trend


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "fleet", help="a fleet of buses: analyse every recording into a store, find door wear",
        description="Fleet layout: ROOT/<bus_id>/<start time>.<csv|bag> or a folder "
        "ROOT/<bus_id>/<start time>/ of one file per sensor, the start time in ISO 8601 with '-' "
        "for ':' (2026-03-02T07-45-00, UTC unless the name gives a zone).",
    )
    sub = p.add_subparsers(dest="fleet_command", required=True, metavar="{analyze,trend}")
    a = sub.add_parser(
        "analyze", help="every recording not yet in the store, one Dask task each",
        description="Runs one dask.distributed task per recording (a LocalCluster on all cores, "
        "or the scheduler at --scheduler) and commits each recording's rows (one per door) to "
        "the DuckDB store as it finishes: a re-run only does what is missing, a killed run keeps "
        "what was committed, a failing recording is stored with its reason.",
    )
    a.add_argument("root", metavar="ROOT", help="fleet folder")
    a.add_argument("--db", required=True, metavar="FLEET_DB", help="DuckDB store (created)")
    a.add_argument("--scheduler", metavar="ADDRESS", help="dask scheduler (tcp://host:8786)")
    a.add_argument("--workers", type=int, default=0, metavar="N",
                   help="LocalCluster worker processes (0 = one per core)")
    a.add_argument("--gap", action="store_true", help="also diagnose the sim-to-real gap")
    a.add_argument("--retry-failed", action="store_true", help="retry recordings that failed")
    a.add_argument("--units", help="units of CSV values, 'g' or 'm/s^2' (if the header omits)")
    a.add_argument("--lenient", action="store_true", help="skip bad CSV rows, report counts")
    a.add_argument("--quiet", action="store_true", help="no progress bar")
    add_source_maps(a)
    a.set_defaults(run=run_analyze)

    t = sub.add_parser(
        "trend", help="per door f0 / zeta trends and alarms (ALARMS.json, HTML report)",
        description="Alarms when a door's f0 or zeta has moved beyond its estimates' intervals "
        "and its normal day-to-day wander (0.5 %% of f0, 3 %% of zeta, or more if the door's "
        "first days show more).",
    )
    t.add_argument("--db", required=True, metavar="FLEET_DB")
    t.add_argument("--json", required=True, metavar="ALARMS.json")
    t.add_argument("--report", metavar="DIR", help="write DIR/index.html with one plot per door")
    t.set_defaults(run=run_trend)


def run_analyze(args) -> int:
    root = Path(args.root)
    if not root.is_dir():
        raise ParameterError(f"{root}: not a fleet folder")
    if args.workers < 0:
        raise ParameterError(f"--workers must be >= 0, got {args.workers}")
    entries, skipped = scan_fleet(root)
    for path, reason in skipped:
        print(f"busdoor fleet: skipped {path}: {reason}", file=sys.stderr)
    topics, axes = source_maps(args)
    options = TaskOptions(units=args.units, lenient=args.lenient, gap=args.gap, topics=topics,
                          axes=axes, sensor_files=sensor_files(args))
    with FleetStore(args.db) as store:
        summary = run_fleet(entries, store, options, args.scheduler, args.workers,
                            args.retry_failed, progress=not args.quiet)
        n_rec, n_rows, n_fail = store.counts()
    for key, reason in sorted(summary.failed.items()):
        print(f"busdoor fleet: {key}: failed: {reason}", file=sys.stderr)
    print(_table(summary))
    print(f"{summary.total} recordings under {root} ({len(skipped)} other paths skipped): "
          f"{summary.analysed} analysed, {len(summary.failed)} failed, {summary.already} already "
          f"in the store; {summary.rate_per_s:.2f} recordings/s on {summary.workers} workers "
          f"({summary.wall_s:.1f} s, {summary.startup_s:.1f} s of it starting the cluster)")
    print(f"{args.db}: {n_rec} recordings, {n_rows} door rows, {n_fail} failed recordings")
    return 1 if summary.failed else 0


def _table(summary) -> str:
    rows = [("bus", "recordings", "new", "failed")]
    rows += [(b, str(c["recordings"]), str(c["new"]), str(c["failed"]))
             for b, c in sorted(summary.per_bus.items())]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows)


def run_trend(args) -> int:
    with FleetStore(args.db, read_only=True) as store:
        rows = store.door_rows()
    result = trend(rows)
    for reason, count in sorted(result.unused.items()):
        print(f"busdoor fleet trend: not used: {count} row(s): {reason}", file=sys.stderr)
    for bus, door, quantity in result.short:
        print(f"busdoor fleet trend: {bus} {door} {quantity}: too few days to judge",
              file=sys.stderr)
    with open(args.json, "w") as handle:
        json.dump({"alarms": [a.as_json() for a in result.alarms]}, handle, indent=1)
    if args.report:
        print(f"report: {write_report(result, args.report, args.db)}")
    n_doors = len({(s.bus, s.door) for s in result.series})
    print(f"{len(rows)} rows, {n_doors} doors: {len(result.alarms)} alarm(s)")
    for a in result.alarms:
        print(f"  {a.bus} {a.door} {a.quantity}: {100 * a.change_rel:+.2f} % since {a.since} "
              f"(alarmed {a.alarmed_on}, confidence {a.confidence:.3f})")
    return 0
