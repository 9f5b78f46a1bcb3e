"""`busdoor`: one command, one subcommand per job, the same core code as the nodes."""

from __future__ import annotations

import argparse
import importlib
import sys

from busdoor_ros.core.errors import BusdoorError

# Each module defines register(subparsers), which adds its subcommand(s) with set_defaults(run=...).
SUBCOMMAND_MODULES = ("recordings", "sim", "analyze", "model", "gap", "demo")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="busdoor", description=__doc__)
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(f"busdoor_ros.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"busdoor_ros.cli.{name}":
                raise
            continue  # subcommand not built yet
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except BusdoorError as exc:
        print(f"busdoor {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
