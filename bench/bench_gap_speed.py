"""Speed of `busdoor gap diagnose` on a 120 s, 3-sensor recording: this tree with the floor,
combinations and discovery against the single-effect search, and (--main DIR, e.g. from
`git archive main | tar -x -C DIR`) today's main in the same run. CPU and wall seconds of each
diagnosis in its own process (the machine's load is printed beside them); the full diagnosis
also with an empty cache of compiled RK4 loops (BUSDOOR_CACHE_DIR), as on a new machine.

    .venv/bin/python bench/bench_gap_speed.py [--main /tmp/main_tree] [--dir /tmp/gap_speed]
        [--repeat 3]

Each diagnosis runs --repeat times, interleaved, and the least CPU and wall seconds are
printed (as timeit does): this shared VM's speed moves by 1.5 x within minutes.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

COLD = {}  # marks the job run with an empty cache of compiled RK4 loops
CLI = "import sys; from busdoor_ros.cli import main; sys.exit(main(sys.argv[1:]))"
RECORDINGS = {
    "impacts": ["--seed", "3", "--effect", "impacts", "--set", "gap_m=2.5e-4",
                "--set", "k_stop_n_per_m=2e6"],
    "linear": ["--seed", "4"],
}


def run(args: list[str], env=None, cwd=None) -> tuple[float, float]:
    """cwd: python -c puts it first on sys.path (before PYTHONPATH): --main runs from there."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", CLI, *args], check=True, env=env, cwd=cwd,
                   stdout=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return cpu, time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--main", help="a checkout of main to compare with (PYTHONPATH)")
    ap.add_argument("--dir", default=str(Path(tempfile.gettempdir()) / "busdoor_gap_speed"),
                    help="where the recordings go (outside the checkout: they are generated)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each diagnosis (least kept)")
    args = ap.parse_args()
    out = Path(args.dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    for name, sim_args in RECORDINGS.items():
        csv = out / f"{name}120.csv"
        run(["simulate", "--duration", "120", *sim_args, "--csv", str(csv)])
        jobs = []
        if args.main:
            env = {**os.environ, "PYTHONPATH": args.main}
            jobs.append(("main (single-effect search)",
                         ["gap", "diagnose", str(csv), "--json", str(out / "m.json")], env,
                         args.main))
        jobs.append(("this tree, --no-combos --no-discovery",
                     ["gap", "diagnose", str(csv), "--json", str(out / "s.json"), "--no-combos",
                      "--no-discovery"], None, None))
        full = ["gap", "diagnose", str(csv), "--json", str(out / "f.json")]
        jobs.append(("this tree, combinations + discovery", full, None, None))
        jobs.append(("the same, RK4 loop not compiled yet", full, COLD, None))
        times = {label: [] for label, *_ in jobs}
        for _ in range(args.repeat):  # interleaved: a slow spell of the VM hits every row
            for label, cli, env, cwd in jobs:
                if env is COLD:  # a new machine: numba compiles the loop (an empty cache)
                    env = {**os.environ, "BUSDOOR_CACHE_DIR": tempfile.mkdtemp(dir=out)}
                times[label].append(run(cli, env, cwd))
        print(f"{name} 120 s (least of {args.repeat}; load average {os.getloadavg()[0]:.1f}):")
        for label, runs in times.items():
            cpu, wall = min(c for c, _ in runs), min(w for _, w in runs)
            print(f"  {label:40s} cpu {cpu:6.1f} s  wall {wall:6.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
