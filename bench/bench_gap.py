"""Withheld-effect benchmark of the gap diagnosis, on simulated road excitation AND on real bus
floor vibration (../shared/data/bratislava-bus) as portal motion, door leaves simulated on top.

Prints per excitation the confusion matrix, accuracy, per-effect accuracy, false alarms and the
median held-out shrink, checked against the targets of issue 5, and beside them a peer measured
in the same run: the same fits judged in-sample (training residual, same margin), i.e. what the
held-out simulation buys. Also the diagnosis time against the simulator's time per recording.

    .venv/bin/python bench/bench_gap.py [--n 70] [--seed 0] [--base-data DIR] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from busdoor_ros.core.gap.benchmark import run_benchmark

DEFAULT_FLOOR = Path(__file__).resolve().parents[2] / "shared" / "data" / "bratislava-bus"
TARGETS = {"accuracy": 0.90, "min_effect": 0.70, "false_alarms": 0.10, "median_shrink": 0.5}


def check(result) -> list[str]:
    acc = result.per_effect_accuracy()
    worst = min(acc.values())
    return [
        f"accuracy {100 * result.accuracy:.1f} % (target >= 90 %): "
        f"{'PASS' if result.accuracy >= TARGETS['accuracy'] else 'FAIL'}",
        f"worst effect {min(acc, key=acc.get)} {100 * worst:.1f} % (target >= 70 %): "
        f"{'PASS' if worst >= TARGETS['min_effect'] else 'FAIL'}",
        f"false alarms {100 * result.false_alarm_rate:.1f} % (target <= 10 %): "
        f"{'PASS' if result.false_alarm_rate <= TARGETS['false_alarms'] else 'FAIL'}",
        f"median shrink {result.median_shrink:.3f} (target <= 0.5): "
        f"{'PASS' if result.median_shrink <= TARGETS['median_shrink'] else 'FAIL'}",
        f"peer (in-sample decision): accuracy {100 * result.in_sample_accuracy:.1f} %, false "
        f"alarms {100 * result.in_sample_false_alarm_rate:.1f} %; held-out / in-sample accuracy "
        f"ratio {result.accuracy / max(result.in_sample_accuracy, 1e-9):.2f}",
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=70)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--base-data", default=str(DEFAULT_FLOOR))
    ap.add_argument("--json", help="write both summaries and all cases here")
    ap.add_argument("--only", choices=("sim", "floor"), help="run one excitation only")
    args = ap.parse_args()
    runs = []
    if args.only != "floor":
        runs.append(("simulated road", None))
    if args.only != "sim":
        if Path(args.base_data).is_dir():
            runs.append(("bus floor", args.base_data))
        else:
            print(f"(skipping bus floor excitation: {args.base_data} not found)")
    out = {}
    for label, base in runs:
        t0 = time.perf_counter()
        result = run_benchmark(args.n, args.seed, base, progress=lambda c: print(
            f"{c.index + 1:4d} {c.truth:17s} -> {c.found:17s} (peer {c.in_sample:17s}) gap "
            f"{c.gap_before:.4f} -> {c.gap_after:.4f} {c.elapsed_s:5.1f} s {c.source}",
            flush=True))
        wall = time.perf_counter() - t0
        diag_s = sum(c.elapsed_s for c in result.cases)
        print()
        print(result.table())
        for line in check(result):
            print("  " + line)
        print(f"  time: {wall:.0f} s total, median diagnosis "
              f"{statistics.median(c.elapsed_s for c in result.cases):.2f} s per 52.8 s recording;"
              f" simulation share {(wall - diag_s) / wall:.2f} of the run")
        print(flush=True)
        summary = result.summary()
        summary["cases"] = [vars(c) for c in result.cases]
        out[label] = summary
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
