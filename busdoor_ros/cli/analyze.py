"""`busdoor analyze RECORDING --json OUT.json`: the analyzer node's core code, offline."""

from __future__ import annotations

import dataclasses
import json
import math
import sys

from busdoor_ros.core.bags import read_recording
from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.modal import (
    AnalyzerConfig,
    WindowResult,
    analyze_recording,
    analyze_whole,
    summary_table,
)

LONG_S = 300.0  # recordings longer than this get a progress bar on stderr


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "analyze",
        help="eigenfrequency, damping and excitation of each door sensor (table and JSON)",
        description="Runs the analyzer node's core (busdoor_ros.core.modal) over a CSV (thesis "
        "layout) or a bag: one estimate over the whole recording, and with --window S the "
        "rolling estimates every --hop seconds as well.",
    )
    p.add_argument("recording", metavar="RECORDING", help="CSV or bag")
    p.add_argument("--json", metavar="OUT.json", help="write the results here")
    p.add_argument("--window", type=float, metavar="S", help="rolling window length [s]")
    p.add_argument("--hop", type=float, default=1.0, metavar="S", help="rolling hop [s] (1)")
    p.add_argument("--units", help="units of CSV values, 'g' or 'm/s^2' (if the header omits)")
    p.add_argument("--lenient", action="store_true", help="skip bad CSV rows, report counts")
    p.add_argument("--axis", default="y", choices=("x", "y", "z"))
    p.add_argument(
        "--reference",
        default="portal",
        help="reference (input) sensor; '' for output-only of every sensor but the portal "
        "(default portal, if present)",
    )
    p.add_argument(
        "--search-band",
        type=float,
        nargs=2,
        default=(5.0, 20.0),
        metavar=("LO", "HI"),
        help="eigenfrequency search band [Hz] (5 20)",
    )
    p.set_defaults(run=run)


def run(args) -> int:
    rec = read_recording(args.recording, args.units, lenient=args.lenient)
    for reason, count in rec.skipped_rows.items():
        print(f"busdoor analyze: skipped {count} row(s): {reason}", file=sys.stderr)
    reference = args.reference if args.reference in rec.sensors else ""
    # Output-only analyses the door sensors; the portal is never a door.
    sensors = rec.sensors if reference else tuple(s for s in rec.sensors if s != "portal")
    try:
        cfg = AnalyzerConfig(
            sensors=sensors,
            reference=reference,
            axis=args.axis,
            window_s=args.window or 60.0,
            hop_s=args.hop,
            min_window_s=min(20.0, args.window or 60.0),
            search_band_hz=tuple(args.search_band),
        )
    except ParameterError as exc:
        raise ParameterError(f"options: {exc}") from None
    if not cfg.doors:
        raise ParameterError(f"{args.recording}: no door sensor besides the reference {reference}")
    whole = analyze_whole(rec, cfg)
    out = {
        "recording": str(args.recording),
        "fs_hz": rec.fs_hz,
        "duration_s": rec.duration_s,
        "config": _jsonable(dataclasses.asdict(cfg)),
        "sensors": {d: _jsonable(e.as_dict()) for d, e in whole.estimates.items()},
        "counters": {s: dataclasses.asdict(c) for s, c in whole.counters.items()},
    }
    if args.window:
        progress = _bar if rec.duration_s > LONG_S else None
        windows = analyze_recording(rec, cfg, progress)
        if progress:
            print(file=sys.stderr)
        out["windows"] = [_window_json(w) for w in windows]
    print(summary_table(whole))
    if args.window:
        good = [w for w in windows if any(e.has_estimate for e in w.estimates.values())]
        print(f"{len(windows)} rolling windows of {cfg.window_s:g} s, {len(good)} with estimates")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(out, handle, indent=1)
    return 0


def _window_json(w: WindowResult) -> dict:
    return {
        "t_end_s": w.t_end_s,
        "sensors": {d: _jsonable(e.as_dict()) for d, e in w.estimates.items()},
    }


def _jsonable(value):
    """NaN / inf -> None (JSON has neither); tuples -> lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def _bar(fraction: float) -> None:
    filled = int(40 * fraction)
    print(
        f"\ranalyze [{'#' * filled}{'.' * (40 - filled)}] {100 * fraction:3.0f} %",
        end="",
        file=sys.stderr,
        flush=True,
    )
