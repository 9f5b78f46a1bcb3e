"""`busdoor`: one command, one subcommand per job, the same core code as the nodes."""

from __future__ import annotations

import argparse
import importlib
import sys

from busdoor_ros.cli.options import check_io
from busdoor_ros.core.errors import BusdoorError

# Each module defines register(subparsers), which adds its subcommand(s) with set_defaults(run=...).
SUBCOMMAND_MODULES = ("recordings", "sim", "analyze", "model", "gap", "fleet", "demo")
# Which module registers which command: a run imports only its own module (a subcommand module
# pulls in scipy, the simulator, rosbags ...: seconds of imports for a 0.1 s analysis).
COMMAND_MODULE = {
    "csv2bag": "recordings", "bag2csv": "recordings", "simulate": "sim", "analyze": "analyze",
    "model": "model", "gap": "gap", "fleet": "fleet", "demo": "demo",
}


class _Parser(argparse.ArgumentParser):
    """Bad options are one line naming the option (exit 2), not a usage block."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser with every subcommand, or with only `command`'s module when it is known."""
    parser = _Parser(prog="busdoor", description=__doc__)
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    module = COMMAND_MODULE.get(command or "")
    for name in (module,) if module else SUBCOMMAND_MODULES:
        try:
            loaded = importlib.import_module(f"busdoor_ros.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"busdoor_ros.cli.{name}":
                raise
            continue  # subcommand not built yet
        loaded.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser(argv[0] if argv else None).parse_args(argv)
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
