"""Input-output peers for the reference mode, with and without door-sensor delays.

    .venv/bin/python bench/bench_reference_peers.py [--windows 100] [--seed 1] [--json out.json]

Our reference mode uses the portal as the input; the output-only peers of
bench_analyzer_accuracy (pyOMA2, koma) do not. This runs the input-output methods a modal
engineer would reach for on the same simulated windows:

  ours (reference)     busdoor_ros.core.modal.analyze_whole(rec, AnalyzerConfig(...)), exactly as
                       bench_analyzer_accuracy.ours; a delay estimate is read if the estimate
                       has one (DoorEstimate.delay_s / delay_s_ci95), else the column is n/a;
                       where AnalyzerConfig has fit_delay, also run with fit_delay=False
  sdypy-ema LSCF+LSFD  H1 = Pxy / Pxx (portal -> door y, scipy.signal.csd / welch, 8 s Hann,
                       50 % overlap), LSCF poles over 5-20 Hz up to order 2 * POL_ORDER_HIGH,
                       the pole picked automatically without a stabilisation chart (see
                       _pick_pole in bench_analyzer_accuracy: at each order the physical pole
                       nearest the |H1| peak, median over the orders with one within 10 %), then
                       LSFD (accelerance form, lower and upper residuals) with the LSCF pole
                       nearest that median; f0 and zeta are the median pick (the rule the
                       output-only SSI peers use), LSFD only reconstructs (its misfit in JSON)
  rational LS          the same H1 fitted by scipy.optimize.least_squares (unweighted, complex
                       residual, f_peak * (1 -/+ 0.35)) with the base-excitation transmissibility
                       (w0^2 + 2 i zeta w0 w) / (w0^2 - w^2 + 2 i zeta w0 w); 95 % intervals from
                       s^2 (J^T J)^-1
  rational LS + delay  the same times exp(-i w tau), tau fitted too

The H1 segment (--h1-segment-s, 8 s as welch_half_power) is the one setting the peers share and
were not tuned on: 16 s narrows the Hann leakage that biases the rational fit's zeta upwards
(most for light damping), while LSCF's picked damping gets noisier with fewer averages.

Windows: bench_analyzer_accuracy.make_window(seed) (f0 ~ U(8, 14) Hz, zeta ~ U(0.02, 0.10) per
leaf, ISO 8608 road C/D, a portal line near the left f0 in a third of the windows, white noise of
10 % of the door RMS). Each seed is run twice: as is (no delay) and with both door sensors lagging
the portal by delay_s ~ U(0, 15 ms) (one draw per window): sensor_chain.delay on the clean door y
channels before noise, simulated 2 s longer and the first 2 s cut so the delay's start-up is
outside the window. f0, zeta, road class, speed and line are the same draws in both variants
(the road realisation differs: 62 s are simulated).

Metrics per method and variant: median |f0 error| %, zeta relative RMSE % (a miss counts as
100 % in both, as in bench_analyzer_accuracy), median |delay error| ms where a delay is
estimated, coverage of the stated 95 % intervals, median compute time per window (both leaves).
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import logging
import sys
import time
import warnings
from contextlib import contextmanager

import bench_analyzer_accuracy as baa
import numpy as np
from bench_analyzer_accuracy import BAND, FS, LEAVES, _pick_pole, make_window
from scipy import optimize, signal

from busdoor_ros.core.modal import AnalyzerConfig, analyze_whole
from busdoor_ros.core.recording import Recording
from busdoor_ros.core.sensor_chain import delay
from busdoor_ros.core.sim import SimResult

PRE_S = 2.0  # simulated before the window and cut, so a delayed sensor's start-up is outside it
MAX_DELAY_S = 0.015
H1_SEGMENT_S = {"value": 8.0}  # H1: 8 s Hann segments (0.125 Hz), 50 % overlap, 14 averages
POL_ORDER_HIGH = 20  # sdypy-ema LSCF: model orders 2, 4, ..., 40 over 5-20 Hz
FIT_BAND_REL = 0.35  # rational LS over f_peak * (1 -/+ this), as our AnalyzerConfig.fit_band_rel
Z95 = 1.959963984540054


# --- windows -------------------------------------------------------------------------------


def window_delay_s(seed: int) -> float:
    """The door-sensor lag of the delayed variant of window `seed` (own stream: the window's
    draws stay those of make_window)."""
    return float(np.random.default_rng([seed, 10]).uniform(0.0, MAX_DELAY_S))


@contextmanager
def _delayed_simulate(delay_s: float):
    """make_window with the door y channels lagging by delay_s: bench_analyzer_accuracy's
    simulate, 2 s longer, door y delayed while still clean, the first 2 s cut."""
    original = baa.simulate

    def simulate(scenario, seed):
        longer = dataclasses.replace(scenario, duration_s=scenario.duration_s + PRE_S)
        sim = original(longer, seed=seed)
        rec = sim.recording
        for leaf in LEAVES:
            rec.accel[leaf][:, 1] = delay(rec.accel[leaf][:, 1], delay_s, FS)
        cut = rec.select(PRE_S)
        cut = Recording(cut.time_s - cut.time_s[0], cut.accel, cut.units, cut.source)
        return SimResult(cut, sim.truth)

    baa.simulate = simulate
    try:
        yield
    finally:
        baa.simulate = original


def window(seed: int, delay_s: float):
    """(rec, truth, tonal) of make_window(seed), its door sensors lagging by delay_s."""
    if not delay_s:
        return make_window(seed)
    if "delay_s" in inspect.signature(make_window).parameters:  # the lead's own delay option
        return make_window(seed, delay_s=delay_s)
    with _delayed_simulate(delay_s):
        return make_window(seed)


# --- methods -------------------------------------------------------------------------------


def _est(f0=np.nan, zeta=np.nan, f_ci=None, z_ci=None, tau=None, tau_ci=None, **extra):
    return dict(f0=f0, zeta=zeta, f0_ci=f_ci, zeta_ci=z_ci, delay=tau, delay_ci=tau_ci, **extra)


HAS_FIT_DELAY = "fit_delay" in {f.name for f in dataclasses.fields(AnalyzerConfig)}


def ours(rec, **options):
    """Reference mode exactly as bench_analyzer_accuracy.ours, plus the delay if there is one."""
    cfg = AnalyzerConfig(sensors=rec.sensors, reference="portal", **options)
    t = time.perf_counter()
    est = analyze_whole(rec, cfg).estimates
    dt = time.perf_counter() - t
    out = {}
    for leaf in LEAVES:
        e = est[leaf]
        if not e.has_estimate:
            out[leaf] = _est()
            continue
        tau, tau_ci = getattr(e, "delay_s", None), getattr(e, "delay_s_ci95", None)
        if options.get("fit_delay") is False:  # held at 0, not estimated
            tau, tau_ci = None, None
        out[leaf] = _est(e.f0_hz, e.zeta, e.f0_hz_ci95, e.zeta_ci95, tau, tau_ci)
    return out, dt


def h1(rec, leaf):
    """H1 estimate of the portal -> door y FRF (door / portal acceleration) on 0..FS/2."""
    x, y = rec.axis_ms2("portal", "y"), rec.axis_ms2(leaf, "y")
    nperseg = int(round(H1_SEGMENT_S["value"] * FS))
    f, pxy = signal.csd(x, y, fs=FS, window="hann", nperseg=nperseg)
    _, pxx = signal.welch(x, fs=FS, window="hann", nperseg=nperseg)
    return f, pxy / pxx


def _peak_hz(f, h):
    band = (f >= BAND[0]) & (f <= BAND[1])
    i = int(np.argmax(np.abs(np.where(band, h, 0))))
    return float(f[i]), float(np.abs(h[i]))


def sdypy_lscf(rec):
    from sdypy import EMA

    t = time.perf_counter()
    out = {}
    for leaf in LEAVES:
        f, h = h1(rec, leaf)
        f_peak, _ = _peak_hz(f, h)
        model = EMA.Model(
            frf=h[None, :],
            freq=f,
            lower=BAND[0],
            upper=BAND[1],
            pol_order_high=POL_ORDER_HIGH,
            frf_form="accelerance",  # H - 1 = -w^2 / D: an SDOF accelerance plus a constant
        )
        model.get_poles(method="lscf", show_progress=False)
        f0, zeta = _pick_pole(model.pole_freq, model.pole_xi, f_peak)
        if not np.isfinite(f0):
            out[leaf] = _est()
            continue
        # LSFD needs one pole of one order: the LSCF pole nearest the picked (f0, zeta).
        best = None
        for order, (fo, zo) in enumerate(zip(model.pole_freq, model.pole_xi, strict=True)):
            d = np.abs(fo - f0) / f0 + np.abs(zo - zeta) / zeta
            d = np.where(np.isfinite(d), d, np.inf)
            i = int(np.argmin(d))
            if best is None or d[i] < best[0]:
                best = (d[i], order, i)
        _, order, i = best
        model.pole_ind = np.array([[order, i]])
        recon, _ = model.get_constants(method="lsfd", whose_poles="own")
        sel = (model.freq >= BAND[0]) & (model.freq <= BAND[1])
        misfit = np.linalg.norm(recon[0, sel] - model.frf[0, sel]) / np.linalg.norm(
            model.frf[0, sel]
        )
        out[leaf] = _est(f0, zeta, lsfd_rel_misfit=float(misfit), lsfd_order=2 * (order + 1))
    return out, time.perf_counter() - t


def _transmissibility(f, f0, zeta, tau):
    w, w0 = 2 * np.pi * f, 2 * np.pi * f0
    damp = 2j * zeta * w0 * w
    return (w0 * w0 + damp) / (w0 * w0 - w * w + damp) * np.exp(-1j * w * tau)


def rational_ls(rec, with_delay: bool):
    t = time.perf_counter()
    out = {}
    for leaf in LEAVES:
        f, h = h1(rec, leaf)
        f_peak, h_peak = _peak_hz(f, h)
        sel = (f >= f_peak * (1 - FIT_BAND_REL)) & (f <= f_peak * (1 + FIT_BAND_REL))
        fb, hb = f[sel], h[sel]

        def residual(p, fb=fb, hb=hb):
            r = _transmissibility(fb, p[0], p[1], p[2] if with_delay else 0.0) - hb
            return np.concatenate([r.real, r.imag])

        zeta0 = float(np.clip(1 / (2 * h_peak), 0.005, 0.3))  # |H(f0)| ~ 1 / (2 zeta)
        x0, lo, hi = [f_peak, zeta0], [BAND[0], 1e-4], [BAND[1], 0.5]
        if with_delay:
            x0, lo, hi = x0 + [0.0], lo + [-0.05], hi + [0.05]
        try:
            sol = optimize.least_squares(residual, x0, bounds=(lo, hi), x_scale="jac")
            dof = sol.fun.size - sol.x.size
            cov = np.linalg.inv(sol.jac.T @ sol.jac) * (2 * sol.cost / dof)
            se = np.sqrt(np.diag(cov))
        except (ValueError, np.linalg.LinAlgError):
            out[leaf] = _est()
            continue
        ci = [(v - Z95 * s, v + Z95 * s) for v, s in zip(sol.x, se, strict=True)]
        tau, tau_ci = (sol.x[2], ci[2]) if with_delay else (None, None)
        out[leaf] = _est(sol.x[0], sol.x[1], ci[0], ci[1], tau, tau_ci)
    return out, time.perf_counter() - t


METHODS = {
    "ours (reference)": ours,
    "sdypy-ema LSCF+LSFD": sdypy_lscf,
    "rational LS": lambda r: rational_ls(r, False),
    "rational LS + delay": lambda r: rational_ls(r, True),
}
if HAS_FIT_DELAY:  # the estimator with a joint delay: also run it with the delay held at 0
    METHODS = {
        "ours (reference)": ours,
        "ours (reference, fit_delay=False)": lambda r: ours(r, fit_delay=False),
        **METHODS,
    }

SETTINGS = {
    "ours (reference)": "AnalyzerConfig(sensors=rec.sensors, reference='portal'), defaults",
    "sdypy-ema LSCF+LSFD": (
        "H1 Welch {h1_s:g} s Hann 50 % overlap; "
        f"LSCF lower={BAND[0]:g} upper={BAND[1]:g} Hz pol_order_high={POL_ORDER_HIGH}; "
        "per order the pole nearest the |H1| peak (0 < zeta < 0.3, within 10 %), median over "
        "orders; LSFD accelerance, both residuals, on the LSCF pole nearest the median"
    ),
    "rational LS": (
        f"same H1; least_squares trf, x_scale='jac', unweighted complex residual over "
        f"f_peak*(1+-{FIT_BAND_REL:g}); start f_peak, zeta=1/(2|H1|max); CI s^2 (J^T J)^-1"
    ),
    "rational LS + delay": "as rational LS, times exp(-i w tau), tau start 0, |tau| <= 50 ms",
    "ours (reference, fit_delay=False)": "as ours (reference), delay held at 0",
}


# --- run and summary -----------------------------------------------------------------------


def _interval_covers(ci, true):
    return ci is not None and ci[0] <= true <= ci[1]


def summarise(rows, names, variant):
    out = {}
    for name in names:
        sel = [r for r in rows if r["method"] == name and r["variant"] == variant]
        f_err = np.array([abs(r["f0"] - r["f0_true"]) / r["f0_true"] for r in sel])
        z_err = np.array([(r["zeta"] - r["zeta_true"]) / r["zeta_true"] for r in sel])
        fail = int(np.sum(~np.isfinite(f_err)))
        f_err = np.where(np.isfinite(f_err), f_err, 1.0)  # a miss: the search band's width
        z_err = np.where(np.isfinite(z_err), z_err, 1.0)
        d_err = [abs(r["delay"] - r["delay_true"]) for r in sel if r["delay"] is not None]
        cov = {}
        for key, true in (("f0", "f0_true"), ("zeta", "zeta_true"), ("delay", "delay_true")):
            with_ci = [r for r in sel if r[f"{key}_ci"] is not None]
            cov[key] = (
                float(np.mean([_interval_covers(r[f"{key}_ci"], r[true]) for r in with_ci]))
                if with_ci
                else None
            )
        times = {r["window"]: r["time_s"] for r in sel}
        out[name] = dict(
            n=len(sel),
            fail=fail,
            median_abs_f0_err_pct=100 * float(np.median(f_err)),
            zeta_rel_rmse_pct=100 * float(np.sqrt(np.mean(z_err**2))),
            median_abs_delay_err_ms=1e3 * float(np.median(d_err)) if d_err else None,
            p95_abs_delay_err_ms=1e3 * float(np.percentile(d_err, 95)) if d_err else None,
            coverage_f0=cov["f0"],
            coverage_zeta=cov["zeta"],
            coverage_delay=cov["delay"],
            median_ms_per_window=1e3 * float(np.nanmedian(list(times.values()))),
        )
    return out


def markdown(summary):
    def pct(v):
        return "n/a" if v is None else f"{100 * v:.1f} %"

    def ms(v):
        return "n/a" if v is None else f"{v:.2f}"

    lines = [
        "| windows | method | n | misses | median \\|f0 err\\| % | zeta rRMSE % "
        "| median \\|delay err\\| ms (p95) | cov f0 | cov zeta | cov delay | ms/window |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for variant, by_method in summary.items():
        for name, s in by_method.items():
            d = s["median_abs_delay_err_ms"]
            delay = "n/a" if d is None else f"{d:.2f} ({s['p95_abs_delay_err_ms']:.2f})"
            lines.append(
                f"| {variant} | {name} | {s['n']} | {s['fail']} | "
                f"{s['median_abs_f0_err_pct']:.3f} | {s['zeta_rel_rmse_pct']:.1f} | {delay} | "
                f"{pct(s['coverage_f0'])} | {pct(s['coverage_zeta'])} | "
                f"{pct(s['coverage_delay'])} | {ms(s['median_ms_per_window'])} |"
            )
    return "\n".join(lines)


def _jsonable(v):
    if isinstance(v, (tuple, list)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return float(v) if np.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--windows", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--methods", nargs="*", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--json", metavar="PATH", help="write the summary and every estimate")
    parser.add_argument(
        "--h1-segment-s", type=float, default=H1_SEGMENT_S["value"], help="Welch segment of H1"
    )
    args = parser.parse_args()
    logging.disable(logging.WARNING)
    warnings.filterwarnings("ignore")
    H1_SEGMENT_S["value"] = args.h1_segment_s
    settings = {m: SETTINGS[m].format(h1_s=args.h1_segment_s) for m in args.methods}
    rows = []
    start = time.monotonic()
    for w in range(args.windows):
        seed = args.seed * 100000 + w
        for variant, delay_s in (("no delay", 0.0), ("delayed", window_delay_s(seed))):
            rec, truth, tonal = window(seed, delay_s)
            for name in args.methods:
                try:
                    out, dt = METHODS[name](rec)
                except Exception as exc:  # a method crashing on a window is a miss
                    print(f"window {w} ({variant}): {name} failed: {exc!r}", file=sys.stderr)
                    out, dt = {leaf: _est() for leaf in LEAVES}, np.nan
                for leaf in LEAVES:
                    rows.append(
                        dict(
                            method=name,
                            variant=variant,
                            window=w,
                            seed=seed,
                            leaf=leaf,
                            line_in_window=tonal,
                            f0_true=truth[leaf][0],
                            zeta_true=truth[leaf][1],
                            delay_true=delay_s,
                            time_s=dt,
                            **out[leaf],
                        )
                    )
        if (w + 1) % 10 == 0:
            elapsed = time.monotonic() - start
            print(f"... {w + 1} windows, {elapsed:.0f} s", file=sys.stderr, flush=True)
    summary = {v: summarise(rows, args.methods, v) for v in ("no delay", "delayed")}
    has_delay = any(r["delay"] is not None for r in rows if r["method"] == "ours (reference)")
    print(
        f"{args.windows} windows x 2 leaves x (no delay, delayed U(0, {1e3 * MAX_DELAY_S:g} ms)),"
        f" 60 s at {FS:g} Hz, noise 10 % of door RMS, seed {args.seed}; ours "
        f"{'estimates' if has_delay else 'does not estimate'} a delay\n"
    )
    print(markdown(summary))
    print("\nsettings:")
    for name, text in settings.items():
        print(f"  {name}: {text}")
    if args.json:
        doc = dict(
            windows=args.windows,
            seed=args.seed,
            max_delay_s=MAX_DELAY_S,
            h1_segment_s=args.h1_segment_s,
            settings=settings,
            summary=summary,
            estimates=[{k: _jsonable(v) for k, v in r.items()} for r in rows],
        )
        with open(args.json, "w") as fh:
            json.dump(doc, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
