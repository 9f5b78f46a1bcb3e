"""`busdoor`: one command, one subcommand per job, the same core code as the nodes."""

from __future__ import annotations

import argparse
import importlib
import sys

from busdoor_ros.core.errors import BusdoorError

# Each module defines register(subparsers), which adds its subcommand(s) with set_defaults(run=...).
SUBCOMMAND_MODULES = ("recordings", "sim", "analyze", "model", "gap", "demo")


class _Parser(argparse.ArgumentParser):
    """Bad options are one line naming the option (exit 2), not a usage block."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="busdoor", description=__doc__)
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
    from busdoor_ros.cli.options import check_io

    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help (0) or a bad option (2, one line already printed)
        return int(exc.code or 0)
    try:
        check_io(args)
        return int(args.run(args) or 0)
    except BusdoorError as exc:
        print(f"busdoor {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except PermissionError as exc:  # a folder or file the user may not read or write
        print(f"busdoor {args.command}: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
