"""`busdoor analyze RECORDING --json OUT.json`: the analyzer node's core code, offline."""

from __future__ import annotations

import dataclasses
import os
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from busdoor_ros.cli.options import add_source_maps, count, positive, sensor_files, source_maps
from busdoor_ros.core.bags import find_recordings, is_bag_dir, is_sensor_folder
from busdoor_ros.core.errors import BusdoorError, ParameterError, RecordingError
from busdoor_ros.core.modal import (
    AnalyzerConfig,
    WindowResult,
    analyze_recording,
    analyze_whole,
    summary_table,
)
from busdoor_ros.core.modal.window import AUTO_BAND, search_band
from busdoor_ros.core.report import json_ready, write_json
from busdoor_ros.core.sources import glitch_notes, read_recording

LONG_S = 300.0  # recordings longer than this get a progress bar on stderr


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "analyze",
        help="eigenfrequency, damping and excitation of each door sensor (table and JSON)",
        description="Runs the analyzer node's core (busdoor_ros.core.modal) over a CSV (thesis "
        "layout) or a bag: one estimate over the whole recording, and with --window S the "
        "rolling estimates every --hop seconds as well. Given a folder of recordings (a fleet), "
        "analyses each in a pool of --jobs processes and prints one summary table.",
    )
    p.add_argument("recording", metavar="RECORDING", nargs="?",
                   help="CSV, bag, or a folder of them (or --sensor NAME=FILE per sensor)")
    p.add_argument(
        "--jobs", type=count, default=0, metavar="N",
        help="processes for a folder of recordings (0 = one per CPU)",
    )
    p.add_argument("--json", metavar="OUT.json", help="write the results here")
    p.add_argument("--window", type=positive, metavar="S", help="rolling window length [s]")
    p.add_argument("--hop", type=positive, default=1.0, metavar="S", help="rolling hop [s] (1)")
    p.add_argument("--units", help="units of CSV values, 'g' or 'm/s^2' (if the header omits)")
    p.add_argument("--lenient", action="store_true", help="skip bad CSV rows, report counts")
    p.add_argument("--axis", default="y", choices=("x", "y", "z"))
    add_source_maps(p)
    p.add_argument(
        "--reference",
        default=None,
        help="reference (input) sensor; '' for output-only of every sensor but the portal "
        "(default portal, if present; a sensor named here must be in the recording)",
    )
    p.add_argument(
        "--search-band",
        type=positive,
        nargs=2,
        default=None,
        metavar=("LO", "HI"),
        help="eigenfrequency search band [Hz] (default: the dominant resonance in 1 Hz - "
        "0.4 fs; the thesis' doors: 5 20)",
    )
    p.set_defaults(run=run, inputs=("recording",), outputs=("json",), positional=("recording",))


def run(args) -> int:
    path = Path(args.recording) if args.recording else None
    if path and path.is_dir() and not (is_bag_dir(path) or is_sensor_folder(path)
                                       or sensor_files(args)):
        return run_fleet(args, find_recordings(path))
    progress = _bar if args.window else None
    out, table, notes = analyze_file(str(path) if path else None, _options(args), progress)
    for note in notes:
        print(f"busdoor analyze: {note}", file=sys.stderr)
    print(table)
    if args.json:
        write_json(args.json, out)
    return 0


def run_fleet(args, recordings: list[Path]) -> int:
    """Every recording in its own process; failures are counted and listed, never fatal."""
    jobs = args.jobs or os.cpu_count() or 1
    options = _options(args)
    results: dict[str, dict] = {}
    failed: dict[str, str] = {}
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(analyze_file, str(p), options, None): str(p) for p in recordings}
        for done, future in enumerate(as_completed(futures), start=1):
            name = futures[future]
            try:
                results[name] = future.result()[0]
            except BusdoorError as exc:
                failed[name] = str(exc)
            except Exception as exc:  # a bug or a dead worker: one named row, the rest goes on
                failed[name] = f"{type(exc).__name__}: {exc}"
            _bar(done / len(futures), f"{done}/{len(futures)} recordings")
    print(file=sys.stderr)
    print(fleet_table({k: results[k] for k in sorted(results)}, failed))
    for name, reason in sorted(failed.items()):
        print(f"busdoor analyze: {name}: failed: {reason}", file=sys.stderr)
    print(f"{len(results)} of {len(recordings)} recordings analysed with {jobs} processes"
          + (f", {len(failed)} failed" if failed else ""))
    if args.json:
        write_json(args.json, {"recordings": results, "failed": failed})
    return 1 if failed else 0


def _options(args) -> dict:
    return {
        "units": args.units, "lenient": args.lenient, "axis": args.axis,
        "maps": source_maps(args), "sensor_files": sensor_files(args),
        "reference": args.reference, "window_s": args.window, "hop_s": args.hop,
        "search_band_hz": tuple(args.search_band) if args.search_band else AUTO_BAND,
    }


def analyze_file(path: str, options: dict, progress=None) -> tuple[dict, str, list[str]]:
    """(JSON-ready result, printed table, notes) of one recording; one process's work."""
    files = options.get("sensor_files")
    if path is None and not files:
        raise ParameterError("no recording: give a CSV or bag, or --sensor NAME=FILE per sensor")
    rec = read_recording(path, options["units"], options["lenient"], *options["maps"],
                         sensor_files=files)  # fmt: skip
    path = path or rec.source
    notes = [f"skipped {count} row(s): {reason}" for reason, count in rec.skipped_rows.items()]
    notes += glitch_notes(rec)
    reference = options["reference"]
    if reference is None:  # the default: the portal when the recording has one
        reference = "portal" if "portal" in rec.sensors else ""
    elif reference and reference not in rec.sensors:
        raise ParameterError(
            f"--reference {reference}: no such sensor in {path}; has {list(rec.sensors)} "
            "('' = output-only)"
        )
    # Output-only analyses the door sensors; the portal is never a door.
    sensors = rec.sensors if reference else tuple(s for s in rec.sensors if s != "portal")
    window_s = options["window_s"]
    try:
        cfg = AnalyzerConfig(
            sensors=sensors,
            reference=reference,
            axis=options["axis"],
            window_s=window_s or 60.0,
            hop_s=options["hop_s"],
            min_window_s=min(20.0, window_s or 60.0),
            search_band_hz=options["search_band_hz"],
        )
    except ParameterError as exc:
        raise ParameterError(f"options: {exc}") from None
    if not cfg.doors:
        raise ParameterError(f"{path}: no door sensor besides the reference {reference}")
    if window_s:
        _check_hop(path, rec, options["hop_s"])
    whole = analyze_whole(rec, cfg)
    if whole is None:  # the analyzer had no window to report
        raise RecordingError(
            f"{path}: too short to analyse: {rec.n_samples} samples ({rec.duration_s:.3g} s)"
        )
    out = {
        "recording": path,
        "fs_hz": rec.fs_hz,
        "duration_s": rec.duration_s,
        "skipped_rows": dict(rec.skipped_rows),
        # sensor -> reason -> isolated bad samples bridged; sensors left out, and why
        "glitches": json_ready(rec.glitches),
        "excluded": dict(rec.excluded),
        # per sensor of a bag: how its stream met the common grid (rate, drift, offset, faults)
        "alignment": json_ready(rec.alignment),
        "config": json_ready(dataclasses.asdict(cfg)),
        "sensors": {d: json_ready(e.as_dict()) for d, e in whole.estimates.items()},
        "counters": {s: dataclasses.asdict(c) for s, c in whole.counters.items()},
    }
    band_note = search_band(cfg, rec.fs_hz)[1]
    if band_note:
        notes.append(band_note)
    table = summary_table(whole)
    if window_s:
        long_file = progress if rec.duration_s > LONG_S else None
        windows = analyze_recording(rec, cfg, long_file)
        if long_file:
            print(file=sys.stderr)
        out["windows"] = [_window_json(w) for w in windows]
        good = [w for w in windows if any(e.has_estimate for e in w.estimates.values())]
        table += (f"\n{len(windows)} rolling windows of {cfg.window_s:g} s, "
                  f"{len(good)} with estimates")
    return out, table, notes


MAX_WINDOWS = 100_000  # rolling estimates per recording (--hop bounded by this and one sample)


def _check_hop(path: str, rec, hop_s: float) -> None:
    if hop_s * rec.fs_hz < 1.0:
        raise ParameterError(
            f"--hop {hop_s:g}: shorter than one sample ({1 / rec.fs_hz:.6g} s) of {path}"
        )
    if rec.duration_s / hop_s > MAX_WINDOWS:
        raise ParameterError(
            f"--hop {hop_s:g}: {rec.duration_s / hop_s:.3g} windows over {path} "
            f"({rec.duration_s:.6g} s); at most {MAX_WINDOWS}, use a longer hop"
        )


def fleet_table(results: dict[str, dict], failed: dict[str, str] | None = None) -> str:
    """One row per recording and door: f0, zeta, excitation, quality; one per failed file."""
    rows = [("recording", "sensor", "f0 Hz", "zeta", "excitation Hz", "quality")]
    for name, out in results.items():
        for door, e in out["sensors"].items():
            rows.append((
                Path(name).name, door,
                "-" if e["f0_hz"] is None else f"{e['f0_hz']:.3f}",
                "-" if e["zeta"] is None else f"{e['zeta']:.4f}",
                "-" if e["excitation_hz"] is None else f"{e['excitation_hz']:.3f}",
                e["quality"],
            ))
    for name, reason in sorted((failed or {}).items()):
        rows.append((Path(name).name, "-", "-", "-", "-", f"failed: {reason[:60]}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows)


def _window_json(w: WindowResult) -> dict:
    return {
        "t_end_s": w.t_end_s,
        "sensors": {d: json_ready(e.as_dict()) for d, e in w.estimates.items()},
    }


def _bar(fraction: float, what: str = "") -> None:
    filled = int(40 * fraction)
    print(
        f"\ranalyze [{'#' * filled}{'.' * (40 - filled)}] {100 * fraction:3.0f} % {what}",
        end="",
        file=sys.stderr,
        flush=True,
    )
