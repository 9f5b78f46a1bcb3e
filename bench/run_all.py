"""Run every benchmark in bench/ one after the other (`make bench`); each prints its own table.

    .venv/bin/python bench/run_all.py [name ...]    # e.g. replay analyzer_accuracy
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(names: list[str]) -> int:
    scripts = sorted(HERE.glob("bench_*.py"))
    if names:
        scripts = [s for s in scripts if s.stem.removeprefix("bench_") in names]
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    failed = []
    for script in scripts:
        print(f"\n=== {script.stem} ===", flush=True)
        start = time.monotonic()
        if subprocess.run([sys.executable, str(script)], env=env).returncode:
            failed.append(script.stem)
        print(f"--- {script.stem}: {time.monotonic() - start:.0f} s wall", flush=True)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
