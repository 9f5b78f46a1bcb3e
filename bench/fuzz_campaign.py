"""The long fuzz campaign: test/test_fuzz.py's targets with many random examples each.

    .venv/bin/python bench/fuzz_campaign.py [EXAMPLES_PER_TARGET] [-k EXPR]

Runs pytest on test/test_fuzz.py with HYPOTHESIS_PROFILE=campaign (random, not derandomized,
EXAMPLES_PER_TARGET examples per target, default 20000) and prints, per target, pass or the
falsifying example hypothesis shrank. What it found so far is in docs/fuzzing.md.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str]) -> int:
    examples = argv[0] if argv and argv[0].isdigit() else "20000"
    extra = [a for a in argv if not a.isdigit()]
    env = {**os.environ, "HYPOTHESIS_PROFILE": "campaign", "BUSDOOR_FUZZ_EXAMPLES": examples,
           "ROS_AUTOMATIC_DISCOVERY_RANGE": os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE",
                                                           "LOCALHOST")}  # fmt: skip
    started = time.monotonic()
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--durations=0",
           str(REPO / "test" / "test_fuzz.py"), *extra]  # fmt: skip
    proc = subprocess.run(cmd, env=env, cwd=REPO)  # streamed: a killed campaign still shows
    print(f"fuzz campaign: {examples} examples per target, {time.monotonic() - started:.0f} s, "
          f"exit {proc.returncode}")
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
