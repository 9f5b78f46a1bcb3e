"""`busdoor COMMAND` imports only the module that registers COMMAND (issue 14: imports were most
of a single-recording run), and that map covers every command the full parser knows."""

import subprocess
import sys

from busdoor_ros.cli import COMMAND_MODULE, build_parser


def _commands(parser):
    action = next(a for a in parser._actions if a.dest == "command")
    return set(action.choices)


def test_every_command_is_mapped_to_the_module_that_registers_it():
    full = _commands(build_parser())
    assert full == set(COMMAND_MODULE)
    for command in full:
        assert command in _commands(build_parser(command))


def test_analyze_does_not_import_the_simulator_or_other_subcommands():
    code = (
        "import sys\n"
        "from busdoor_ros.cli import build_parser\n"
        "build_parser('analyze').parse_args(['analyze', 'x.csv'])\n"
        "print(','.join(m for m in sys.modules if m.startswith('busdoor_ros')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = set(out.stdout.strip().split(","))
    assert "busdoor_ros.cli.analyze" in loaded
    assert not {m for m in loaded if m.startswith("busdoor_ros.core.sim")}
    assert not {"busdoor_ros.cli.gap", "busdoor_ros.cli.demo", "busdoor_ros.cli.model"} & loaded
