"""`busdoor gap`: where the sim-to-real gap lies, which effect causes it, how far it shrinks."""

from __future__ import annotations

import sys
from pathlib import Path

from busdoor_ros.cli.options import add_source_maps, count, non_negative, source_maps
from busdoor_ros.core.bags import read_recording
from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.gap import EFFECTS, Settings, diagnose
from busdoor_ros.core.gap.diagnose import BASELINES
from busdoor_ros.core.report import write_json


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "gap", help="diagnose the sim-to-real gap (diagnose) or check it on withheld effects",
        description=__doc__,
    )
    sub = p.add_subparsers(dest="gap_command", required=True, metavar="ACTION")

    d = sub.add_parser(
        "diagnose", help="fit the baseline, rank the candidate effects, localise the gap",
        description="Fits the base-excited SDOF of each leaf on training blocks, measures the "
        "held-out gap by simulation from the measured portal motion, ranks the effects "
        f"{', '.join(EFFECTS[1:])} and names one only when it is significant.",
    )
    d.add_argument("recording", help="CSV (thesis layout: time, portal, left, right; g) or bag")
    d.add_argument("--json", required=True, metavar="OUT.json", help="write the diagnosis here")
    d.add_argument("--report", metavar="DIR", help="also write DIR/report.md with PNG plots")
    d.add_argument("--baseline", choices=BASELINES, default="base",
                   help="base: base-excited SDOF (default); thesis: forced SDOF of ch. 5")
    d.add_argument("--units", default=None, help="units of a CSV without a unit header (g, m/s^2)")
    add_source_maps(d)
    d.add_argument("--margin", type=non_negative, default=Settings.margin_rel,
                   help="relative held-out improvement an effect must reach (default %(default)s)")
    d.set_defaults(run=run_diagnose, inputs=("recording",), outputs=("json", "report"),
                   positional=("recording",))

    b = sub.add_parser(
        "benchmark", help="diagnose N simulated recordings with hidden effects; confusion matrix",
    )
    b.add_argument("--n", type=count, default=70, help="number of recordings (default 70)")
    b.add_argument("--seed", type=count, default=0, help="random seed")
    b.add_argument("--base-data", metavar="DIR",
                   help="real bus floor CSVs (x y z, 500 Hz) as portal motion instead of the road")
    b.add_argument("--json", metavar="OUT.json", help="write the scores and every case here")
    b.add_argument("--quiet", action="store_true", help="no line per recording")
    b.set_defaults(run=run_benchmark, inputs=("base_data",), outputs=("json",))


def run_diagnose(args) -> int:
    rec = read_recording(args.recording, args.units, False, *source_maps(args))
    diag = diagnose(rec, baseline=args.baseline, settings=Settings(margin_rel=args.margin))
    out = diag.to_json()
    write_json(args.json, out)
    if args.report:
        from busdoor_ros.core.gap.report import write_report

        write_report(diag, args.report)
    top = ", ".join(f"{w['kind']} {_fmt_range(w)} {100 * w['share']:.0f} %" for w in diag.where[:4])
    print(f"effect {diag.effect}: held-out gap {diag.gap_before:.4g} -> {diag.gap_after:.4g} "
          f"(baseline {diag.baseline}); where: {top}; {diag.elapsed_s:.1f} s")
    return 0


def run_benchmark(args) -> int:
    from busdoor_ros.core.gap.benchmark import run_benchmark as bench

    def progress(c) -> None:
        if not args.quiet:
            print(f"{c.index + 1:4d}/{args.n} {c.truth:17s} -> {c.found:17s} gap "
                  f"{c.gap_before:.4f} -> {c.gap_after:.4f}  {c.source}", flush=True)

    if args.base_data and not Path(args.base_data).is_dir():
        raise ParameterError(f"--base-data {args.base_data}: not a directory")
    result = bench(args.n, args.seed, args.base_data, progress=progress)
    print(result.table())
    if args.json:
        out = result.summary()
        out["cases"] = [vars(c) for c in result.cases]
        write_json(args.json, out)
    return 0


def _fmt_range(w: dict) -> str:
    r = w["range"]
    if isinstance(r, str):
        return r
    unit = w["unit"]
    if unit == "m":
        return f"{1e3 * r[0]:.3g}-{1e3 * r[1]:.3g} mm"
    return f"{r[0]:.4g}-{r[1]:.4g} {unit}"


if __name__ == "__main__":
    sys.exit(0)
