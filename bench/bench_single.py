"""One recording end to end: `busdoor analyze FILE.csv` against a bare Python process that only
`numpy.loadtxt`s the same file, alternating, same run (issue 14 asks for <= 2 x).

    .venv/bin/python bench/bench_single.py [duration_s] [repeats]
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from busdoor_ros.core.recording import write_csv
from busdoor_ros.core.sim import Scenario, simulate


def wall(cmd: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main(duration_s: float = 120.0, repeats: int = 7) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "drive.csv"
        write_csv(simulate(Scenario(duration_s=duration_s), seed=1).recording, path)
        bare = [sys.executable, "-c",
                f"import numpy; numpy.loadtxt({str(path)!r}, delimiter=',', skiprows=1)"]
        ours = [sys.executable, "-c", "import sys; from busdoor_ros.cli import main; "
                f"sys.exit(main(['analyze', {str(path)!r}]))"]
        wall(ours), wall(bare)  # warm the page cache and the bytecode caches
        t_bare, t_ours = [], []
        for _ in range(repeats):
            t_bare.append(wall(bare))
            t_ours.append(wall(ours))
    b, o = statistics.median(t_bare), statistics.median(t_ours)
    print(f"{duration_s:g} s recording (3 sensors, 256 Hz, {path.name}), median of {repeats}")
    print(f"{'process':>36}{'wall s':>9}")
    print(f"{'python -c numpy.loadtxt(file)':>36}{b:>9.3f}")
    print(f"{'busdoor analyze file':>36}{o:>9.3f}")
    print(f"ratio analyze / loadtxt: {o / b:.2f} (target <= 2)")


if __name__ == "__main__":
    args = sys.argv[1:]
    main(float(args[0]) if args else 120.0, int(args[1]) if len(args) > 1 else 7)
