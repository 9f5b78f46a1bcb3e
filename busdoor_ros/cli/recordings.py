"""`busdoor csv2bag` and `busdoor bag2csv`: the thesis' CSV <-> rosbag2 of sensor_msgs/Imu."""

from __future__ import annotations

import sys

from busdoor_ros.cli.options import add_source_maps, source_maps
from busdoor_ros.core.bags import STORAGES, read_bag, write_bag
from busdoor_ros.core.recording import Recording, read_csv, write_csv


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "csv2bag",
        help="CSV recording -> rosbag2 of sensor_msgs/Imu (m/s^2), one topic per sensor",
        description="Write /busdoor/<sensor>/imu for every sensor of the CSV; stamps are the "
        "CSV's time. OUT must not exist.",
    )
    p.add_argument("csv", metavar="IN.csv")
    p.add_argument("bag", metavar="OUT", help="rosbag2 directory to create")
    p.add_argument("--storage", choices=STORAGES, default="mcap")
    p.add_argument(
        "--units", help="units of the CSV values, 'g' or 'm/s^2' (needed if the header omits them)"
    )
    p.add_argument(
        "--lenient", action="store_true", help="skip bad rows instead of failing; report counts"
    )
    p.set_defaults(run=csv2bag, inputs=("csv",), outputs=("bag",), positional=("csv", "bag"))

    p = subparsers.add_parser(
        "bag2csv",
        help="bag (rosbag2 dir, .mcap, .db3 or ROS 1 .bag) -> CSV, one sensor per Imu topic",
        description="Imu topics put on one time grid (each topic may have its own clock); grid "
        "times a topic cannot give (edges, gaps) are dropped and counted.",
    )
    p.add_argument("bag", metavar="IN")
    p.add_argument("csv", metavar="OUT.csv")
    p.add_argument(
        "--units", default="g", help="units of the CSV written: 'g' (default, the thesis') or m/s^2"
    )
    add_source_maps(p)
    p.set_defaults(run=bag2csv, inputs=("bag",), outputs=("csv",), positional=("csv", "bag"))


def csv2bag(args) -> int:
    rec = read_csv(args.csv, args.units, lenient=args.lenient)
    report_skipped(rec)
    write_bag(rec, args.bag, storage=args.storage)
    print(f"{args.bag}: {rec.n_samples} samples x {len(rec.sensors)} Imu topics ({args.storage})")
    return 0


def bag2csv(args) -> int:
    topics, axes = source_maps(args)
    rec = read_bag(args.bag, topics)
    rec = rec.with_axes(axes) if axes else rec
    report_skipped(rec)
    write_csv(rec, args.csv, units=args.units)
    print(f"{args.csv}: {rec.n_samples} samples of {', '.join(rec.sensors)} in {args.units}")
    return 0


def report_skipped(rec: Recording) -> None:
    """One line per reason on stderr, so dropped input is never silent."""
    for reason, count in sorted(rec.skipped_rows.items()):
        print(f"{rec.source}: skipped {count} row(s): {reason}", file=sys.stderr)
