"""argparse types with the project's ranges: a bad number is one line naming the option, exit 2.

Each subcommand also declares which of its arguments are inputs and which outputs
(set_defaults(inputs=..., outputs=...)); main() refuses an output that is an input, or one in a
folder that does not exist, before any work starts.
"""

from __future__ import annotations

import argparse
import math

from busdoor_ros.core.bags import parse_sensor_map
from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.outputs import check_outputs
from busdoor_ros.core.sources import read_recording


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number")
    return value


def positive(text: str) -> float:
    """A finite number > 0."""
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be > 0")
    return value


def non_negative(text: str) -> float:
    """A finite number >= 0."""
    value = _number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be >= 0")
    return value


def finite(text: str) -> float:
    return _number(text)


def count(text: str) -> int:
    """An integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be >= 0")
    return value


def check_io(args: argparse.Namespace) -> None:
    """Inputs and outputs the subcommand declared, checked before it runs."""
    def values(names):
        return {f"--{n.replace('_', '-')}" if n not in positional else n: getattr(args, n, None)
                for n in names}  # fmt: skip

    positional = getattr(args, "positional", ())
    check_outputs(values(getattr(args, "inputs", ())), values(getattr(args, "outputs", ())))


def add_source_maps(parser) -> None:
    """--sensor, --topics and --axes: one file per sensor, bags of other drivers and sensors
    mounted another way; every command that reads a recording takes them."""
    parser.add_argument(
        "--sensor", metavar="NAME=FILE", action="append", default=[],
        help="one file per sensor, each with its own clock (repeat: --sensor portal=table.csv "
        "--sensor left=top.csv); a vendor export (Xsens DOT) or a CSV of that sensor; "
        "instead of a recording, or with a folder of per-sensor files: FILE inside it (files "
        "named portal.csv, left.csv, right.csv need no option)",
    )  # fmt: skip
    parser.add_argument(
        "--topics", metavar="MAP", default="",
        help="bag topics per sensor, e.g. portal=/imu_front/data,left=/door_l/imu,right=/door_r/imu"
        " (default: /busdoor/<sensor>/imu)",
    )  # fmt: skip
    parser.add_argument(
        "--axes", metavar="MAP", default="",
        help="the sensor axis along the door normal, with sign, e.g. left=-x,right=z (default y)",
    )  # fmt: skip


def source_maps(args) -> tuple[dict | None, dict | None]:
    """(topics, axes) of add_source_maps' options, None where not given."""
    topics = parse_sensor_map(args.topics, "--topics") or None
    return topics, parse_sensor_map(args.axes, "--axes") or None


def sensor_files(args) -> dict[str, str] | None:
    """--sensor NAME=FILE options as {sensor: file}, None when not given."""
    return parse_sensor_map(",".join(getattr(args, "sensor", []) or []), "--sensor") or None


def read_input(args, path, units=None, lenient=False):
    """The recording a command reads: `path` (CSV or bag) or the --sensor files, with
    --topics and --axes applied; one call for every command."""
    files = sensor_files(args)
    if path is None and not files:
        raise ParameterError("no recording: give a CSV, a bag, a folder of per-sensor files, or "
                             "--sensor NAME=FILE per sensor")
    return read_recording(path, units, lenient, *source_maps(args), sensor_files=files)
