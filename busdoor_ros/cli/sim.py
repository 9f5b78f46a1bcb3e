"""`busdoor simulate`: a Ventura-style test drive from the simulator, as CSV and/or bag."""

from __future__ import annotations

import json
import math
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from busdoor_ros.cli.options import count, non_negative, positive
from busdoor_ros.core.bags import write_bag
from busdoor_ros.core.effects import EFFECT_NAMES, REGISTRY
from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.fleet.simfleet import plan_fleet, render_recording, write_truth
from busdoor_ros.core.outputs import atomic_output
from busdoor_ros.core.recording import write_csv
from busdoor_ros.core.sim import (
    LEAVES,
    Effect,
    Scenario,
    read_floor_csv,
    simulate,
)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate the thesis' test drive (portal, left, right; x/y/z in g) with ground truth",
        description="Road (ISO 8608) -> bus body (bounce near 1.7 Hz) -> portal -> door leaves "
        "(base-excited SDOF, thesis defaults, optional unmodelled effect) -> accelerometers. "
        "Effect parameters: "
        + "; ".join(f"{n}: {', '.join(REGISTRY[n].params) or '-'}" for n in EFFECT_NAMES),
    )
    p.add_argument("--seed", type=count, default=0, help="random seed (same seed, same data)")
    p.add_argument("--duration", type=positive, default=52.836, metavar="S", help="length in s")
    p.add_argument("--fs", type=positive, default=256.0, metavar="HZ", help="sample rate in Hz")
    p.add_argument("--road-class", default="C", help="ISO 8608 class A..H (default C)")
    p.add_argument("--speed", type=non_negative, default=40.0, metavar="KMH", help="speed in km/h")
    p.add_argument("--effect", choices=EFFECT_NAMES, default="none", help="unmodelled effect")
    p.add_argument(
        "--set", action="append", default=[], metavar="K=V", help="effect parameter (repeatable)"
    )
    p.add_argument(
        "--effect-leaves", default="left,right", help="leaves the effect acts on (comma list)"
    )
    p.add_argument(
        "--base",
        metavar="FLOOR.csv",
        help="external portal excitation: bus floor recording ('x y z' header, m/s^2, "
        "gravity on z), resampled to --fs; its y drives the doors, its length the duration",
    )
    p.add_argument("--base-fs", type=positive, default=500.0, metavar="HZ", help="rate of --base")
    p.add_argument("--disturbance-rel", type=non_negative, default=0.0, metavar="R",
                   help="forces nobody measures on each leaf (wind, passengers, the latch): "
                   "independent band-limited random forces whose response is R (rms) of the "
                   "leaf's response to the portal, e.g. 0.1")
    p.add_argument("--noise-g", type=non_negative, default=0.002, metavar="G",
                   help="sensor noise in g (rms, white, before the sensor's filter)")
    p.add_argument("--noise-axes", default="1,1,1", metavar="X,Y,Z",
                   help="each axis' noise relative to --noise-g (MEMS axes differ 1.5-2 x)")
    p.add_argument("--lowpass", type=positive, default=None, metavar="HZ",
                   help="the sensor's own digital low-pass (4th-order Butterworth), after "
                   "saturation, before the word")
    p.add_argument("--bits", type=count, default=12, metavar="N",
                   help="word size of the sensor's readings (default 12)")
    p.add_argument("--range-g", type=positive, default=2.0, metavar="G",
                   help="full range +- G of the word (default 2: 1/1024 g steps at 12 bits)")
    p.add_argument("--csv", metavar="OUT.csv", help="write the recording as CSV (g)")
    p.add_argument("--bag", metavar="OUT", help="write the recording as rosbag2 (mcap, m/s^2)")
    p.add_argument("--truth", metavar="OUT.json", help="write the ground truth as JSON")
    p.add_argument(
        "--plot", metavar="OUT.png", help="plot the y spectra (like the thesis' Figure 3.2)"
    )
    p.set_defaults(run=run, inputs=("base",), outputs=("csv", "bag", "truth", "plot"))
    sub = p.add_subparsers(dest="sim_command", metavar="{fleet}")
    f = sub.add_parser(
        "fleet", help="a simulated fleet in the fleet layout, with wear and truth",
        description="OUT/<bus>/<start>.csv for every bus, day and recording: each bus its own "
        "doors (f0 8-13 Hz), a daily wander, K doors wearing from a random day on (f0 falling "
        "3-8 %% by the end, zeta rising 20-50 %%); the truth in OUT.truth.json beside OUT.",
    )
    f.add_argument("out", metavar="OUT", help="fleet folder to create (must not exist)")
    f.add_argument("--buses", type=int, default=4, metavar="B")
    f.add_argument("--days", type=int, default=30, metavar="D")
    f.add_argument("--per-day", type=int, default=2, metavar="R", help="recordings a day")
    f.add_argument("--seed", type=int, default=0, metavar="S")
    f.add_argument("--wear", type=int, default=1, metavar="K", help="doors that wear")
    f.add_argument("--duration", type=float, default=60.0, metavar="S",
                   help="length of each recording in s (60)")
    f.add_argument("--jobs", type=int, default=0, metavar="N", help="processes (0 = per core)")
    f.set_defaults(run=run_fleet, inputs=(), outputs=())


def run_fleet(args) -> int:
    out = Path(args.out)
    if out.exists():
        raise ParameterError(f"{out}: exists already, not overwriting")
    if not (math.isfinite(args.duration) and args.duration >= 20.0):
        raise ParameterError(f"--duration must be >= 20 s (the analyzer's shortest window), "
                             f"got {args.duration}")
    if args.jobs < 0 or args.seed < 0:
        raise ParameterError("--jobs and --seed must be >= 0")
    plan = plan_fleet(args.buses, args.days, args.per_day, args.seed, args.wear)
    out.mkdir(parents=True)
    with ProcessPoolExecutor(max_workers=args.jobs or os.cpu_count() or 1) as pool:
        list(pool.map(render_recording, [str(out)] * len(plan.recordings), plan.recordings,
                      [args.duration] * len(plan.recordings), chunksize=4))
    truth = write_truth(plan, out)
    worn = [f"{b} {d}" for b, ds in plan.doors.items() for d, t in ds.items()
            if t.wear_start_day is not None]
    print(f"{out}: {len(plan.recordings)} recordings of {args.duration:g} s, {args.buses} buses x "
          f"{args.days} days x {args.per_day}; wearing: {', '.join(worn) or 'none'}; "
          f"truth {truth}")
    return 0


def parse_sets(items: list[str]) -> dict[str, float]:
    params = {}
    for item in items:
        key, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            params[key.strip()] = float(value)
        except ValueError:
            raise ParameterError(f"--set {item!r}: expected NAME=NUMBER") from None
    return params


def run(args) -> int:
    if not (args.csv or args.bag or args.truth or args.plot):
        raise ParameterError("nothing to write: give --csv, --bag, --truth and/or --plot")
    params = parse_sets(args.set)
    leaves = tuple(s.strip() for s in args.effect_leaves.split(",") if s.strip())
    effects = () if args.effect == "none" and not params else (Effect(args.effect, params, leaves),)
    base = read_floor_csv(args.base, args.base_fs, args.fs) if args.base else None
    try:
        axes = tuple(float(x) for x in args.noise_axes.split(","))
    except ValueError:
        axes = ()
    if len(axes) != 3:
        raise ParameterError(f"--noise-axes {args.noise_axes!r}: expected three numbers X,Y,Z")
    if not 1 <= args.bits <= 32:
        raise ParameterError(f"--bits must be in 1..32, got {args.bits}")
    scenario = Scenario(
        duration_s=args.duration,
        fs_hz=args.fs,
        road_class=args.road_class,
        speed_kmh=args.speed,
        effects=effects,
        base_accel_ms2=base,
        disturbance_rel=args.disturbance_rel,
        noise_g=args.noise_g,
        noise_axes_rel=axes,
        lowpass_hz=args.lowpass,
        quantum_g=2.0 * args.range_g / 2 ** args.bits,
    )
    result = simulate(scenario, args.seed)
    rec = result.recording
    if args.csv:
        write_csv(rec, args.csv)
    if args.bag:
        write_bag(rec, args.bag)
    summary = truth_summary(result)
    if args.truth:
        with open(args.truth, "w") as handle:
            json.dump(summary, handle, indent=2)
    if args.plot:
        plot_spectra(result, args.plot)
    written = ", ".join(p for p in (args.csv, args.bag, args.truth, args.plot) if p)
    print(f"{written}: {rec.n_samples} samples at {rec.fs_hz:g} Hz, seed {args.seed}")
    f0 = ", ".join(f"{leaf} {summary['f0_hz'][leaf]:.4g} Hz" for leaf in LEAVES)
    zeta = ", ".join(f"{leaf} {summary['zeta'][leaf]:.4g}" for leaf in LEAVES)
    print(
        f"truth: f0 {f0}; zeta {zeta}; excitation {summary['excitation_hz']:.4g} Hz; "
        f"effects {[e['name'] for e in summary['effects']] or ['none']}"
    )
    return 0


def truth_summary(result) -> dict:
    """JSON-ready ground truth (the scalar part; the clean signals stay in Truth)."""
    truth = result.truth
    return {
        "seed": truth.seed,
        "f0_hz": truth.f0_hz,
        "zeta": truth.zeta,
        "leaves": {
            leaf: {"m_kg": p.m_kg, "k_n_per_m": p.k_n_per_m, "c_ns_per_m": p.c_ns_per_m}
            for leaf, p in truth.leaves.items()
        },
        "effects": [
            {"name": e.name, "params": e.params, "leaves": list(e.leaves)} for e in truth.effects
        ],
        "excitation_hz": truth.excitation_hz,
        "z_rms_m": {leaf: float(math.sqrt((z**2).mean())) for leaf, z in truth.z_m.items()},
        "integrator": truth.integrator,
        "n_substeps": truth.n_substeps,
    }


def plot_spectra(result, path: str) -> None:
    """FFT amplitude of the y channels (in g), truth f0 and excitation marked."""
    import matplotlib  # a second of imports, only for --plot

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec, truth = result.recording, result.truth
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for ax, sensor in zip(axes, rec.sensors, strict=True):
        y = rec.accel[sensor][:, 1]
        amp = 2 * np.abs(np.fft.rfft(y - y.mean())) / y.size
        freq = np.fft.rfftfreq(y.size, 1 / rec.fs_hz)
        ax.plot(freq, amp, lw=0.6)
        ax.axvline(truth.excitation_hz, color="C2", ls="--", lw=0.8, label="excitation (truth)")
        if sensor in truth.f0_hz:
            ax.axvline(truth.f0_hz[sensor], color="C3", ls="--", lw=0.8, label="f0 (truth)")
        ax.set_ylabel(f"{sensor} y [g]")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlim(0, 30)
    axes[-1].set_xlabel("frequency [Hz]")
    fig.suptitle(f"FFT amplitude of the y accelerations, {rec.source}", fontsize=10)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=90, format=Path(path).suffix.lstrip(".") or "png")
    plt.close(fig)
