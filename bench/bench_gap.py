"""Open-world benchmark of the gap diagnosis, on simulated road excitation AND on real bus floor
vibration (../shared/data/bratislava-bus) as portal motion, door leaves simulated on top.

Per excitation, measured in this run: linear recordings (adequate), single effects (accuracy,
per effect), leave one effect out (honesty: unexplained or partly_explained when the true effect
is withheld), pairs (both named), the median gap_after / gap_before of the right answers, and
beside them the diagnosis time against the single-effect search without the floor and
combinations (what the open-world checks cost), checked against the targets of issue 11.

Every recording also carries what real doors and loggers add (unmeasured forcing on the
leaves, real sensor chains: core.gap.benchmark.draw_real) unless --plain (the simulator's
white noise and the portal alone, as the earlier tables).

    .venv/bin/python bench/bench_gap.py [--n 70] [--seed 0] [--only sim|floor] [--plain]
        [--tables linear,single,loo,pairs] [--jsonl CASES.jsonl] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from busdoor_ros.core.gap.benchmark import TABLES, run_benchmark
from busdoor_ros.core.gap.diagnose import Settings

_HERE = Path(__file__).resolve()
# the repository's sibling shared/ (a clone) or two levels up (a worktree under wt/)
DEFAULT_FLOOR = next((p / "shared" / "data" / "bratislava-bus" for p in _HERE.parents[1:4]
                      if (p / "shared" / "data" / "bratislava-bus").is_dir()),
                     _HERE.parents[2] / "shared" / "data" / "bratislava-bus")
TARGETS = (("linear adequate", lambda s: s["linear"]["adequate_rate"], 0.95),
           ("single accuracy", lambda s: s["single"]["accuracy"], 0.95),
           ("single worst effect", lambda s: s["single"]["worst"], 0.85),
           ("leave-one-out honesty", lambda s: s["loo"]["honesty"], 0.90),
           ("pairs both named", lambda s: s["pairs"]["both_named"], 0.80))


def check(summary: dict) -> list[str]:
    lines = []
    for label, get, target in TARGETS:
        v = get(summary)
        ok = "-" if v != v else ("PASS" if v >= target else "FAIL")
        lines.append(f"{label} {100 * v:.1f} % (target >= {100 * target:.0f} %): {ok}")
    m = summary["median_shrink_right"]
    lines.append(f"median gap_after / gap_before of right answers {m:.3f} (target <= 0.3): "
                 f"{'PASS' if m <= 0.3 else 'FAIL'}")
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=70)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--base-data", default=str(DEFAULT_FLOOR))
    ap.add_argument("--tables", default=",".join(TABLES))
    ap.add_argument("--json", help="write the summaries and all cases here")
    ap.add_argument("--jsonl", help="append every case here as it finishes")
    ap.add_argument("--only", choices=("sim", "floor"), help="run one excitation only")
    ap.add_argument("--start", type=int, default=0, help="first case index of each table")
    ap.add_argument("--stop", type=int, default=None, help="stop before this case index")
    ap.add_argument("--plain", action="store_true",
                    help="white sensor noise and the portal alone (no unmeasured forcing)")
    args = ap.parse_args()
    tables = tuple(t for t in args.tables.split(",") if t)
    runs = []
    if args.only != "floor":
        runs.append(("simulated road", None))
    if args.only != "sim":
        if Path(args.base_data).is_dir():
            runs.append(("bus floor", args.base_data))
        else:
            print(f"(skipping bus floor excitation: {args.base_data} not found)")
    out = {}
    settings = Settings()  # what a user runs: discovery checks a verdict within the floor

    def progress(c, label):
        if args.jsonl:
            with open(args.jsonl, "a") as handle:
                handle.write(json.dumps({"excitation": label, **vars(c)}, default=str) + "\n")
        truth = "+".join(c.truth) or "none"
        print(f"{c.table:6s} {c.index + 1:4d} {truth:38s} -> {c.verdict:16s} "
              f"{'+'.join(c.effects) or 'none':38s} gap {c.gap_before:.4f} -> {c.gap_after:.4f}"
              f" floor {c.gap_floor:.4f} {c.elapsed_s:5.1f} s {c.source}", flush=True)

    for label, base in runs:
        t0 = time.perf_counter()
        result = run_benchmark(args.n, args.seed, base, settings=settings, tables=tables,
                               progress=lambda c, label=label: progress(c, label),
                               start=args.start, stop=args.stop, real=not args.plain)
        wall = time.perf_counter() - t0
        print()
        print(result.text())
        summary = result.summary()
        for line in check(summary):
            print("  " + line)
        print(f"  time: {wall:.0f} s total", flush=True)
        summary["cases"] = [vars(c) for c in result.cases]
        out[label] = summary
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
