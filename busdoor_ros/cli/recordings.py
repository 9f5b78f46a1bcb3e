"""`busdoor csv2bag` and `busdoor bag2csv`: the thesis' CSV <-> rosbag2 of sensor_msgs/Imu."""

from __future__ import annotations

import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from busdoor_ros.cli.options import add_source_maps, read_input, sensor_files, source_maps
from busdoor_ros.core.bag_meta import csv_time_origin_ns
from busdoor_ros.core.bags import STORAGES, is_bag_path, read_bag, write_bag
from busdoor_ros.core.errors import RecordingError
from busdoor_ros.core.recording import Recording, stamps_ns, write_csv
from busdoor_ros.core.sources import glitch_notes


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "csv2bag",
        help="CSV recording -> rosbag2 of sensor_msgs/Imu (m/s^2), one topic per sensor",
        description="Write /busdoor/<sensor>/imu for every sensor of the CSV; stamps are the "
        "CSV's time from --start-time on. OUT must not exist.",
    )
    p.add_argument("csv", metavar="IN.csv", nargs="?", help="CSV (or --sensor NAME=FILE ...)")
    p.add_argument("bag", metavar="OUT", help="rosbag2 directory to create")
    p.add_argument("--storage", choices=STORAGES, default="mcap")
    p.add_argument(
        "--units", help="units of the CSV values, 'g' or 'm/s^2' (needed if the header omits them)"
    )
    p.add_argument(
        "--lenient", action="store_true", help="skip bad rows instead of failing; report counts"
    )
    p.add_argument(
        "--start-time", metavar="T", default=None,
        help="stamp of the CSV's first row: seconds since the epoch, an ISO 8601 date-time, "
        "'keep' (the CSV's own time) or 'now'; default: the CSV's modification time (bags "
        "do not start in 1970). A CSV whose time is already epoch time keeps it.",
    )
    add_source_maps(p)
    p.set_defaults(run=csv2bag, inputs=("csv",), outputs=("bag",), positional=("csv", "bag"))

    p = subparsers.add_parser(
        "bag2csv",
        help="bag (rosbag2 dir, .mcap, .db3 or ROS 1 .bag) -> CSV, one sensor per Imu topic",
        description="Imu topics put on one time grid (each topic may have its own clock); grid "
        "times a topic cannot give (edges, gaps) are dropped and counted.",
    )
    p.add_argument("bag", metavar="IN", nargs="?", help="bag (or --sensor NAME=FILE ...)")
    p.add_argument("csv", metavar="OUT.csv")
    p.add_argument(
        "--units", default="g", help="units of the CSV written: 'g' (default, the thesis') or m/s^2"
    )
    p.add_argument(
        "--lenient", action="store_true",
        help="a bag with a gap: keep the longest stretch without one (the rest counted)",
    )
    add_source_maps(p)
    p.set_defaults(run=bag2csv, inputs=("bag",), outputs=("csv",), positional=("csv", "bag"))


def csv2bag(args) -> int:
    if args.csv and is_bag_path(args.csv):
        raise RecordingError(f"{args.csv}: a bag already; csv2bag reads CSV files")
    rec = read_input(args, args.csv, args.units, args.lenient)
    report_skipped(rec)
    first_file = Path(args.csv) if args.csv else Path(next(iter(sensor_files(args).values())))
    origin_ns = start_time_ns(args.start_time, first_file, float(rec.time_s[0]))
    write_bag(rec, args.bag, storage=args.storage, time_origin_ns=origin_ns)
    start = datetime.fromtimestamp((origin_ns + stamps_ns(rec.time_s[:1])[0]) / 1e9, timezone.utc)
    print(f"{args.bag}: {rec.n_samples} samples x {len(rec.sensors)} Imu topics ({args.storage}),"
          f" starting {start.isoformat(timespec='seconds')}")
    return 0


EPOCH_TIME_S = 1e9  # a CSV whose time starts after 2001-09-09 carries epoch time already


def start_time_ns(option: str | None, csv: Path, first_s: float) -> int:
    """ns added to the CSV's time: see csv2bag --start-time."""
    if option == "keep" or (option is None and first_s >= EPOCH_TIME_S):
        return 0
    if option is None:
        start_s = csv.stat().st_mtime
    elif option == "now":
        start_s = time.time()
    else:
        try:
            start_s = float(option)
        except ValueError:
            try:
                moment = datetime.fromisoformat(option)
            except ValueError:
                raise RecordingError(
                    f"--start-time {option!r}: not seconds, an ISO 8601 time, 'keep' or 'now'"
                ) from None
            if moment.tzinfo is None:
                moment = moment.replace(tzinfo=timezone.utc)
            start_s = moment.timestamp()
    return int(round(start_s * 1e9)) - int(stamps_ns(np.array([first_s]))[0])


def bag2csv(args) -> int:
    topics, axes = source_maps(args)
    if args.bag:
        rec = read_bag(args.bag, topics, lenient=args.lenient,
                       time_origin_ns=csv_time_origin_ns(Path(args.bag)))
        rec = rec.with_axes(axes) if axes else rec
    else:  # --sensor files: written as one CSV on one grid
        rec = read_input(args, None, None, args.lenient)
    report_skipped(rec)
    write_csv(rec, args.csv, units=args.units)
    print(f"{args.csv}: {rec.n_samples} samples of {', '.join(rec.sensors)} in {args.units}")
    return 0


def report_skipped(rec: Recording) -> None:
    """One line per reason (and per sensor with glitches) on stderr: never silent."""
    for reason, count in sorted(rec.skipped_rows.items()):
        print(f"{rec.source}: skipped {count} row(s): {reason}", file=sys.stderr)
    for note in glitch_notes(rec):
        print(f"{rec.source}: {note}", file=sys.stderr)
