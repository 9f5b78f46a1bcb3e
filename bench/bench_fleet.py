"""Fleet analysis: `busdoor analyze FOLDER` with a process pool against one process, same run.

Simulates N recordings (thesis scenario, DURATION s each) into a temporary folder, then times
`analyze` over the folder with --jobs 1 and --jobs <cores>, alternating REPEATS times.

    .venv/bin/python bench/bench_fleet.py [n] [duration_s] [repeats]
"""

from __future__ import annotations

import contextlib
import io
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from busdoor_ros.cli import main as busdoor
from busdoor_ros.core.recording import write_csv
from busdoor_ros.core.sim import Scenario, simulate


def timed(folder: Path, jobs: int) -> float:
    start = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        code = busdoor(["analyze", str(folder), "--jobs", str(jobs)])
    if code:
        raise SystemExit(f"analyze --jobs {jobs} failed with {code}")
    return time.perf_counter() - start


def main(n: int = 8, duration_s: float = 120.0, repeats: int = 3) -> None:
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for seed in range(n):
            write_csv(simulate(Scenario(duration_s=duration_s), seed=seed).recording,
                      folder / f"drive{seed:03d}.csv")
        one, many = [], []
        for _ in range(repeats):
            one.append(timed(folder, 1))
            many.append(timed(folder, cores))
    t1, tn = statistics.median(one), statistics.median(many)
    print(f"{n} recordings x {duration_s:g} s (3 sensors, 256 Hz), median of {repeats}")
    print(f"{'processes':>10}{'wall s':>10}{'recordings/s':>14}")
    print(f"{1:>10}{t1:>10.2f}{n / t1:>14.2f}")
    print(f"{cores:>10}{tn:>10.2f}{n / tn:>14.2f}")
    print(f"speed-up with {cores} processes: {t1 / tn:.2f} x")


if __name__ == "__main__":
    main(*(int(a) if i != 1 else float(a) for i, a in enumerate(sys.argv[1:])))
