"""`busdoor model simulate | modes`: the model node's door model, offline."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from busdoor_ros.cli.options import add_source_maps, positive, read_input
from busdoor_ros.core.errors import ParameterError, RecordingError
from busdoor_ros.core.models import build, modal_properties, simulate
from busdoor_ros.core.models.builders import MODEL_KINDS, model_param_names
from busdoor_ros.core.models.closed_forms import Forcing
from busdoor_ros.core.outputs import write_text_atomic

FORCING_CHOICES = ("free", "constant", "periodic", "base")
# ch. 5: F = 25 N at the road's 1.7 Hz (omega from app. A)
DEFAULT_F_N = 25.0
DEFAULT_OMEGA_RAD_S = 10.730746216426404


def register(subparsers) -> None:
    parser = subparsers.add_parser("model", help="the thesis' door models offline")
    sub = parser.add_subparsers(dest="model_command", required=True, metavar="ACTION")

    sim = sub.add_parser(
        "simulate",
        help="simulate a model and write CSV",
        description="Exact discrete-time simulation (matrix exponential, FOH input) of a thesis "
        "model. Parameters by the thesis' names: sdof m k c (or f0_hz zeta); 2dof m1 m2 k1 k2 "
        "k3 c1 c2 c3; 2d m k1x k2x k1y k2y c1x c2x c1y c2y (or f0x_hz zetax f0y_hz zetay); "
        "2d2dof m1 m2 k1x..k3y c1x..c3y; forcing F (N), omega (rad/s); initial state u0, v0 "
        "(sdof) or u0_<c>, v0_<c> per coordinate c.",
    )
    _model_args(sim)
    sim.add_argument("--forcing", choices=FORCING_CHOICES, default="periodic")
    sim.add_argument(
        "--base",
        metavar="RECORDING",
        help="CSV or bag whose portal y acceleration excites the base (--forcing base; "
        "or --sensor NAME=FILE per sensor)",
    )
    add_source_maps(sim)
    sim.add_argument("--units", help="units of the --base CSV values, 'g' or 'm/s^2'")
    sim.add_argument(
        "--force-on", metavar="COORD", help="coordinate the force acts on (default u, 1, y, 1y)"
    )
    sim.add_argument(
        "--duration",
        type=positive,
        metavar="S",
        help="seconds (default 10; with --base: the whole recording)",
    )
    sim.add_argument(
        "--fs",
        type=positive,
        metavar="HZ",
        help="sample rate (default 256; with --base: the recording's, must match)",
    )
    sim.add_argument(
        "--hold",
        choices=("foh", "zoh"),
        default="foh",
        help="input between samples: linear (foh, default) or held (zoh)",
    )
    sim.add_argument("--csv", required=True, metavar="OUT.csv", help="output CSV ('-' = stdout)")
    sim.set_defaults(run=run_simulate, inputs=("base",), outputs=("csv",))

    modes = sub.add_parser("modes", help="print a model's modal properties as JSON")
    _model_args(modes)
    modes.set_defaults(run=run_modes)


def _model_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", choices=MODEL_KINDS, default="sdof")
    parser.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE", help="a parameter (repeatable)"
    )


def _parse_sets(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ParameterError(f"--set {item!r}: expected NAME=VALUE")
        try:
            out[name] = float(value)
        except ValueError:
            raise ParameterError(f"--set {name}: {value!r} is not a number") from None
    return out


def _split(kind: str, sets: dict[str, float], coords: tuple[str, ...]) -> tuple[dict, dict, dict]:
    """(model parameters, forcing F/omega, initial state) from the --set names."""
    model_names = set(model_param_names(kind))
    ic_names = {"u0", "v0"} if kind == "sdof" else {f"{q}0_{c}" for q in "uv" for c in coords}
    unknown = sorted(set(sets) - model_names - ic_names - {"F", "omega"})
    if unknown:
        known = sorted(model_names) + ["F", "omega"] + sorted(ic_names)
        raise ParameterError(f"--set: unknown name(s) {unknown} for model {kind}; known: {known}")
    model = {k: v for k, v in sets.items() if k in model_names}
    forcing = {k: v for k, v in sets.items() if k in ("F", "omega")}
    ics = {k: v for k, v in sets.items() if k in ic_names}
    return model, forcing, ics


def _initial(kind: str, ics: dict, coords) -> tuple[np.ndarray, np.ndarray]:
    if kind == "sdof":
        return np.array([ics.get("u0", 0.0)]), np.array([ics.get("v0", 0.0)])
    return (
        np.array([ics.get(f"u0_{c}", 0.0) for c in coords]),
        np.array([ics.get(f"v0_{c}", 0.0) for c in coords]),
    )


def _base_input(args, path: str | None, duration_s: float | None):
    rec = read_input(args, path, getattr(args, "units", None))
    path = path or rec.source
    if "portal" not in rec.sensors:
        raise RecordingError(
            f"{path}: no portal sensor to excite the base; has {list(rec.sensors)}"
        )
    if duration_s is not None:
        rec = rec.select(None, rec.time_s[0] + duration_s)
    steps = np.diff(rec.time_s)
    if rec.n_samples < 2 or not np.allclose(steps, np.median(steps), rtol=1e-6, atol=0):
        raise RecordingError(
            f"{path}: base excitation needs uniformly spaced samples "
            "(a gap or irregular stamps found)"
        )
    return rec.time_s, rec.axis_ms2("portal", "y")


def run_simulate(args) -> int:
    sets = _parse_sets(args.set)
    kind = args.model
    coords = build(kind).coords
    model_params, forcing_params, ics = _split(kind, sets, coords)
    model = build(kind, model_params, args.force_on)
    u0, v0 = _initial(kind, ics, coords)
    force = base = None
    if args.forcing == "base":
        if not args.base and not args.sensor:
            raise ParameterError("--forcing base needs --base RECORDING (or --sensor NAME=FILE)")
        if forcing_params:
            raise ParameterError("--forcing base takes no F or omega")
        time_s, base = _base_input(args, args.base, args.duration)
        fs_rec = 1.0 / float(np.median(np.diff(time_s)))
        if args.fs is not None and abs(args.fs - fs_rec) > 1e-6 * fs_rec:
            raise ParameterError(f"--fs {args.fs} Hz differs from {args.base}'s {fs_rec:g} Hz")
    else:
        if args.base or args.sensor:
            raise ParameterError(f"--base only goes with --forcing base, not {args.forcing}")
        duration_s = 10.0 if args.duration is None else args.duration
        fs_hz = 256.0 if args.fs is None else args.fs
        if not (duration_s > 0 and fs_hz > 0):
            raise ParameterError("--duration and --fs must be > 0")
        time_s = np.arange(int(round(duration_s * fs_hz)) + 1) / fs_hz
        forcing = Forcing(
            args.forcing,
            forcing_params.get("F", DEFAULT_F_N),
            forcing_params.get("omega", DEFAULT_OMEGA_RAD_S),
        )
        force = forcing.signal(time_s)
    sim = simulate(model, time_s, force, base, u0, v0, hold=args.hold)
    write_simulation_csv(sim, kind, args.csv)
    return 0


def write_simulation_csv(sim, kind: str, path: str) -> None:
    """`time,u,v,a` (sdof) or `time,u_<c>,v_<c>,a_<c>...`; repr floats (round trip exact)."""
    if kind == "sdof":
        header = ["time", "u", "v", "a"]
    else:
        header = ["time"] + [f"{q}_{c}" for c in sim.coords for q in "uva"]
    cols = [sim.time_s]
    for i in range(len(sim.coords)):
        cols += [sim.u[:, i], sim.v[:, i], sim.a[:, i]]
    table = np.column_stack(cols)
    text = ",".join(header) + "\n" + "".join(
        ",".join(repr(float(x)) for x in row) + "\n" for row in table
    )
    if path == "-":
        sys.stdout.write(text)
    else:
        write_text_atomic(Path(path), text)


def run_modes(args) -> int:
    kind = args.model
    model_params, _, _ = _split(kind, _parse_sets(args.set), build(kind).coords)
    model = build(kind, model_params)
    info = {"model": kind, "params": model.params, **modal_properties(model).as_dict()}
    print(json.dumps(info, indent=2))
    return 0
