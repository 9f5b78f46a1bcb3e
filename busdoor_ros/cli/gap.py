"""`busdoor gap`: where the sim-to-real gap lies, which effect causes it, how far it shrinks."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from busdoor_ros.cli.options import add_source_maps, count, non_negative, positive, read_input
from busdoor_ros.core.effects import NAMED, REGISTRY
from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.gap import Settings, diagnose
from busdoor_ros.core.gap.benchmark import run_benchmark as bench
from busdoor_ros.core.gap.diagnose import BASELINES
from busdoor_ros.core.gap.report import write_report
from busdoor_ros.core.report import write_json
from busdoor_ros.core.sources import glitch_notes


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "gap", help="diagnose the sim-to-real gap (diagnose) or check it on withheld effects",
        description=__doc__,
    )
    sub = p.add_subparsers(dest="gap_command", required=True, metavar="ACTION")

    d = sub.add_parser(
        "diagnose", help="fit the baseline, rank the candidate effects, localise the gap",
        description="Fits the base-excited SDOF of each leaf on training blocks, measures the "
        "held-out gap by simulation from the measured portal motion against a noise floor "
        "estimated from the recording, ranks the named effects and their combinations and "
        "gives a verdict (adequate / explained / partly_explained / unexplained). Effects: "
        + "; ".join(f"{n} ({REGISTRY[n].kind}: {REGISTRY[n].term})" for n in NAMED),
    )
    d.add_argument("recording", nargs="?",
                   help="CSV (thesis layout: time, portal, left, right; g) or bag "
                   "(or --sensor NAME=FILE per sensor)")
    d.add_argument("--json", required=True, metavar="OUT.json", help="write the diagnosis here")
    d.add_argument("--report", metavar="DIR", help="also write DIR/report.md with PNG plots")
    d.add_argument("--baseline", choices=BASELINES, default="base",
                   help="base: base-excited SDOF (default); thesis: forced SDOF of ch. 5")
    d.add_argument("--units", default=None, help="units of a CSV without a unit header (g, m/s^2)")
    add_source_maps(d)
    d.add_argument("--margin", type=non_negative, default=Settings.margin_rel,
                   help="share of the gap above the floor an effect must remove "
                   "(default %(default)s)")
    d.add_argument("--search-band", type=positive, nargs=2, default=None, metavar=("LO", "HI"),
                   help="the analyzer's eigenfrequency search band [Hz] for the baseline's start "
                   "(default: the dominant resonance in 1 Hz - 0.4 fs)")
    d.add_argument("--no-combos", action="store_true", help="single effects only (faster)")
    d.add_argument("--no-discovery", action="store_true",
                   help="no sparse-regression term discovery (it also checks a verdict "
                   "within the floor)")
    d.add_argument("--without", default="", metavar="A,B",
                   help="effects left out of the library (comma list)")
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
    b.add_argument("--jsonl", metavar="OUT.jsonl", help="append every case here as it finishes")
    b.add_argument("--tables", default="linear,single,loo,pairs",
                   help="which tables: linear, single, loo (leave one effect out), pairs")
    b.add_argument("--quiet", action="store_true", help="no line per recording")
    b.set_defaults(run=run_benchmark, inputs=("base_data",), outputs=("json",))


def run_diagnose(args) -> int:
    rec = read_input(args, args.recording, args.units)
    for note in glitch_notes(rec) + [f"skipped {n} row(s): {why}"
                                     for why, n in rec.skipped_rows.items()]:
        print(f"busdoor gap diagnose: {note}", file=sys.stderr)
    without = {w.strip() for w in args.without.split(",") if w.strip()}
    bad = sorted(without - set(NAMED))
    if bad:
        raise ParameterError(f"--without: unknown effect(s) {bad}; choose from {NAMED}")
    band = tuple(args.search_band) if args.search_band else (0.0, 0.0)
    if band[0] >= band[1] > 0:
        raise ParameterError(f"--search-band {band[0]:g} {band[1]:g}: needs LO < HI")
    settings = Settings(margin_rel=args.margin, combos=not args.no_combos, search_band_hz=band,
                        discovery=not args.no_discovery,
                        candidates=tuple(n for n in NAMED if n not in without))
    diag = diagnose(rec, baseline=args.baseline, settings=settings)
    out = diag.to_json()
    write_json(args.json, out)
    if args.report:
        write_report(diag, args.report)
    top = ", ".join(f"{w['kind']} {_fmt_range(w)} {100 * w['share']:.0f} %" for w in diag.where[:4])
    effects = "+".join(diag.effects) or "none"
    print(f"{diag.verdict}: effect {diag.effect} (effects {effects}); held-out gap "
          f"{diag.gap_before:.4g} -> {diag.gap_after:.4g}, floor {diag.gap_floor:.3g}, "
          f"unexplained share {diag.unexplained_share:.2f} (baseline {diag.baseline}); "
          f"where: {top}; {diag.elapsed_s:.1f} s")
    for door, a in diag.analyzer_start.items():
        took = [what for what, yes in (
            (f"its sensor delay {1e3 * (a['sensor_delay_s'] or 0):.1f} ms taken out (own clocks)",
             a["sensor_delay_taken_out"]),
            (f"its f0 {a['f0_hz']:.3f} Hz / zeta {a['zeta']:.4f} as the baseline",
             a["baseline_from_analyzer"])) if yes]  # fmt: skip
        if took:
            print(f"  {door}: from the analyzer: " + "; ".join(took))
    if diag.blocks_note:
        print(f"  {diag.blocks_note}")
    if diag.alternatives:
        print("  as good within the noise: " + ", ".join(
            f"{'+'.join(c.names)} ({c.gap:.4g})" for c in diag.alternatives))
    if diag.floor.diff_significant(diag.gap_diff_base):  # a gap the total may hide
        print(f"  difference mode (left - right): gap {diag.gap_diff_base:.3g} -> "
              f"{diag.chosen.gap_diff:.3g}, floor {diag.floor.diff_floor:.3g}")
    if diag.effects:  # a stretch the named effects miss (the verdict's block rule)
        for b in diag.blocks:
            if b["gap_after"] > b["threshold"]:
                print(f"  held-out block {b['span_s'][0]:.1f}-{b['span_s'][1]:.1f} s: gap "
                      f"{b['gap_after']:.3g} above its threshold {b['threshold']:.3g}")
    for term in diag.discovered[:3]:
        print(f"  discovered: {term['expression']} (held-out gap {term['gap_without']:.4g} "
              f"-> {term['gap']:.4g})")
    return 0


def run_benchmark(args) -> int:
    def progress(c) -> None:
        if args.jsonl:
            with open(args.jsonl, "a") as handle:
                handle.write(json.dumps(vars(c), default=str) + "\n")
        if not args.quiet:
            truth = "+".join(c.truth) or "none"
            print(f"{c.table:6s} {c.index + 1:4d}/{args.n} {truth:38s} -> {c.verdict:16s} "
                  f"{'+'.join(c.effects) or 'none':38s} gap {c.gap_before:.4f} -> "
                  f"{c.gap_after:.4f} (floor {c.gap_floor:.4f}) {c.elapsed_s:.1f} s  {c.source}",
                  flush=True)

    if args.base_data and not Path(args.base_data).is_dir():
        raise ParameterError(f"--base-data {args.base_data}: not a directory")
    tables = tuple(t.strip() for t in args.tables.split(",") if t.strip())
    settings = Settings()  # what a user runs: discovery checks a verdict within the floor
    result = bench(args.n, args.seed, args.base_data, settings=settings, progress=progress,
                   tables=tables)
    print(result.text())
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
