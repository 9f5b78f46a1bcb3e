"""Accuracy of the door eigenfrequency / damping estimators on simulated 60 s windows.

    .venv/bin/python bench/bench_analyzer_accuracy.py [--windows 200] [--seed 1]

Each window: busdoor_ros.core.sim with f0 ~ U(8, 14) Hz and zeta ~ U(0.02, 0.10) drawn per leaf,
an ISO 8608 road (class C or D, 30-60 km/h) through the bus body (coloured portal excitation),
in a third of the windows a portal line within +-4 % of the left leaf's f0, and white sensor
noise of 10 % of the door's RMS on every y channel. Both leaves are estimated, so 2 x windows
estimates per method. Peers run in the same loop on the same data:
  ours (reference)   busdoor analyze: EIV-ML transmissibility fit, portal as input
  ours (output-only) busdoor analyze --reference '': Whittle ML of the door alone
  thesis app. A      FFT, lfilter(butter(4, 0.1)) over the spectrum, arg-max, half-power
  welch half-power   scipy-style Welch (8 s Hann), arg-max, half-power
  pyOMA2 SSIcov / FDD / EFDD, koma-python covssi: output-only on portal/left/right y,
                     decimated to 64 Hz; the pole chosen automatically (see _pick_pole;
                     for pyOMA2 SSIcov among the poles its stability labels mark stable);
                     FDD/EFDD peak-picked at the door's Welch peak
Metrics: median |f0 error| %, relative RMSE of zeta %, coverage of the stated 95 % intervals,
median compute time per window and leaf.

    .venv/bin/python bench/bench_analyzer_accuracy.py --thesis-check bags/sample.csv

runs the thesis' method and ours on the bundled sample against bags/sample_truth.json.

    .venv/bin/python bench/bench_analyzer_accuracy.py --delays --windows 100

the same windows without and with door sensors lagging the portal by U(0, 15) ms: ours (delay
fitted jointly with f0 and zeta) against the previous estimator (no delay term), same run.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
import warnings

import numpy as np
from scipy import signal

from busdoor_ros.core.modal import AnalyzerConfig, analyze_whole
from busdoor_ros.core.modal.baselines import thesis_app_a, welch_half_power
from busdoor_ros.core.recording import Recording
from busdoor_ros.core.sensor_chain import delay
from busdoor_ros.core.sim import LeafParams, Scenario, simulate

LEAVES = ("left", "right")
FS = 256.0
BAND = (5.0, 20.0)


PRE_S = 2.0  # simulated before the window, so a delayed sensor's start-up is outside it


def make_window(seed: int, delay_s: float = 0.0):
    """A 60 s window and its truth; delay_s: both door sensors lag the portal by this (s)."""
    rng = np.random.default_rng(seed)
    truth = {leaf: (rng.uniform(8, 14), rng.uniform(0.02, 0.10)) for leaf in LEAVES}
    leaves = {leaf: LeafParams.from_modal(f, z) for leaf, (f, z) in truth.items()}
    tonal = ()
    if rng.uniform() < 1 / 3:  # an excitation line near the left leaf's eigenfrequency
        f_line = truth["left"][0] * (1 + rng.uniform(-0.04, 0.04))
        tonal = ((f_line, rng.uniform(0.05, 0.3)),)
    scenario = Scenario(
        duration_s=60.0 + (PRE_S if delay_s else 0.0),
        road_class=str(rng.choice(["C", "D"])),
        speed_kmh=float(rng.uniform(30, 60)),
        leaves=leaves,
        noise_g=0.0,
        quantum_g=0.0,
        tonal_portal=tonal,
    )
    sim = simulate(scenario, seed=seed)
    rec = sim.recording
    if delay_s:
        for leaf in LEAVES:
            rec.accel[leaf][:, 1] = delay(rec.accel[leaf][:, 1], delay_s, FS)
        rec = rec.select(PRE_S)
        rec.time_s = rec.time_s - rec.time_s[0]
    doors_rms = np.mean([rec.accel[leaf][:, 1].std() for leaf in LEAVES])
    noisy = {}
    for sensor, values in rec.accel.items():
        v = values.copy()
        scale = 0.1 * (v[:, 1].std() if sensor in LEAVES else doors_rms)
        v[:, 1] += scale * rng.standard_normal(v.shape[0])
        noisy[sensor] = v
    return Recording(rec.time_s, noisy, "g", f"bench(seed={seed})"), truth, bool(tonal)


def ours(rec, reference=True):
    cfg = AnalyzerConfig(
        sensors=rec.sensors if reference else LEAVES, reference="portal" if reference else ""
    )
    t = time.perf_counter()
    est = analyze_whole(rec, cfg).estimates
    dt = (time.perf_counter() - t) / len(LEAVES)
    out = {}
    for leaf, e in est.items():
        if e.has_estimate:
            out[leaf] = (e.f0_hz, e.zeta, e.f0_hz_ci95, e.zeta_ci95)
        else:
            out[leaf] = (np.nan, np.nan, None, None)
    return out, dt


def thesis(rec):
    out, t = {}, time.perf_counter()
    for leaf in LEAVES:
        out[leaf] = (*thesis_app_a(rec.axis_ms2(leaf, "y"), FS, BAND), None, None)
    return out, (time.perf_counter() - t) / len(LEAVES)


def welch(rec):
    out, t = {}, time.perf_counter()
    for leaf in LEAVES:
        out[leaf] = (*welch_half_power(rec.axis_ms2(leaf, "y"), FS, BAND), None, None)
    return out, (time.perf_counter() - t) / len(LEAVES)


def _outputs(rec):
    y = np.column_stack([rec.axis_ms2(s, "y") for s in ("portal", "left", "right")])
    y = signal.detrend(y, axis=0)
    return signal.decimate(y, 4, axis=0, zero_phase=True), FS / 4


def _welch_peaks(rec):
    return {leaf: welch_half_power(rec.axis_ms2(leaf, "y"), FS, BAND)[0] for leaf in LEAVES}


def _pick_pole(freqs_by_order, zetas_by_order, target_hz):
    """Automatic stabilisation pick: at each order the physical pole (0 < zeta < 0.3, in the
    search band) nearest to the door's Welch peak; the median over the orders that have one
    within 10 % of it."""
    picks = []
    for f, z in zip(freqs_by_order, zetas_by_order, strict=True):
        ok = np.isfinite(f) & np.isfinite(z) & (z > 0) & (z < 0.3) & (f > BAND[0]) & (f < BAND[1])
        if not ok.any():
            continue
        f, z = f[ok], z[ok]
        i = int(np.argmin(np.abs(f - target_hz)))
        if abs(f[i] - target_hz) < 0.1 * target_hz:
            picks.append((f[i], z[i]))
    if not picks:
        return np.nan, np.nan
    arr = np.array(picks)
    return float(np.median(arr[:, 0])), float(np.median(arr[:, 1]))


def koma_ssi(rec):
    import koma.oma as ko

    t = time.perf_counter()
    y, fs = _outputs(rec)
    orders = np.arange(4, 42, 2)
    lam, _, ords = ko.covssi(y, fs, 20, orders, showinfo=False)
    fn, xi = np.abs(lam) / 2 / np.pi, -np.real(lam) / np.abs(lam)
    by_f = [fn[ords == o] for o in orders]
    by_z = [xi[ords == o] for o in orders]
    peaks = _welch_peaks(rec)
    out = {leaf: (*_pick_pole(by_f, by_z, peaks[leaf]), None, None) for leaf in LEAVES}
    return out, (time.perf_counter() - t) / len(LEAVES)


def pyoma_ssi(rec):
    from pyoma2.algorithms import SSI
    from pyoma2.setup import SingleSetup

    t = time.perf_counter()
    y, fs = _outputs(rec)
    setup = SingleSetup(y, fs=fs)
    ssi = SSI(name="ssi", method="cov", br=20, ordmax=40, step=2, calc_unc=False)
    setup.add_algorithms(ssi)
    setup.run_by_name("ssi")
    stable = ssi.result.Lab == 1  # pyOMA2's own stability labels (frequency, damping, shape)
    fn = np.where(stable, ssi.result.Fn_poles, np.nan)  # (modes, orders)
    xi = np.where(stable, ssi.result.Xi_poles, np.nan)
    by_f = [fn[:, o] for o in range(4, fn.shape[1], 2)]
    by_z = [xi[:, o] for o in range(4, fn.shape[1], 2)]
    peaks = _welch_peaks(rec)
    out = {leaf: (*_pick_pole(by_f, by_z, peaks[leaf]), None, None) for leaf in LEAVES}
    return out, (time.perf_counter() - t) / len(LEAVES)


def pyoma_fdd(rec, enhanced: bool):
    from pyoma2.algorithms import EFDD, FDD
    from pyoma2.setup import SingleSetup

    t = time.perf_counter()
    y, fs = _outputs(rec)
    setup = SingleSetup(y, fs=fs)
    alg = (EFDD if enhanced else FDD)(name="fdd", nxseg=512, method_SD="per")
    setup.add_algorithms(alg)
    setup.run_by_name("fdd")
    peaks = _welch_peaks(rec)
    out = {}
    for leaf in LEAVES:
        try:
            setup.mpe("fdd", sel_freq=[peaks[leaf]])
            f = float(np.ravel(alg.result.Fn)[0])
            z = float(np.ravel(alg.result.Xi)[0]) if enhanced else np.nan
        except Exception:  # the peer failing on a window counts as a miss
            f, z = np.nan, np.nan
        out[leaf] = (f, z, None, None)
    return out, (time.perf_counter() - t) / len(LEAVES)


METHODS = {
    "ours (reference)": lambda r: ours(r, True),
    "ours (output-only)": lambda r: ours(r, False),
    "thesis app. A": thesis,
    "welch half-power": welch,
    "pyOMA2 SSIcov": pyoma_ssi,
    "pyOMA2 FDD": lambda r: pyoma_fdd(r, False),
    "pyOMA2 EFDD": lambda r: pyoma_fdd(r, True),
    "koma covssi": koma_ssi,
}


def _zeta_rmse(rows, name):
    err = [(r["zeta"] - r["zeta_true"]) / r["zeta_true"] for r in rows if r["method"] == name]
    return float(np.sqrt(np.mean(np.where(np.isfinite(err), err, 1.0) ** 2)))


def summarise(rows, names):
    header = (
        f"{'method':20s} {'n':>4s} {'med|f0 err|%':>13s} {'zeta rRMSE%':>12s} "
        f"{'cov f0':>7s} {'cov zeta':>8s} {'ms/leaf':>8s} {'fail':>5s}"
    )
    lines = [header]
    for name in names:
        sel = [r for r in rows if r["method"] == name]
        f_err = np.array([abs(r["f0"] - r["f0_true"]) / r["f0_true"] for r in sel])
        z_err = np.array([(r["zeta"] - r["zeta_true"]) / r["zeta_true"] for r in sel])
        fail = int(np.sum(~np.isfinite(f_err)))
        # A miss counts against the method: its error is the search band's width.
        f_err = np.where(np.isfinite(f_err), f_err, 1.0)
        z_rmse = np.sqrt(np.mean(np.where(np.isfinite(z_err), z_err, 1.0) ** 2))
        cov_f = [r["f0_ci"][0] <= r["f0_true"] <= r["f0_ci"][1] for r in sel if r["f0_ci"]]
        cov_z = [r["zeta_ci"][0] <= r["zeta_true"] <= r["zeta_ci"][1] for r in sel if r["zeta_ci"]]
        ms = 1000 * np.median([r["time_s"] for r in sel])
        cf = f"{100 * np.mean(cov_f):6.1f}%" if cov_f else "    n/a"
        cz = f"{100 * np.mean(cov_z):7.1f}%" if cov_z else "     n/a"
        lines.append(
            f"{name:20s} {len(sel):4d} {100 * np.median(f_err):13.3f} "
            f"{100 * z_rmse:12.2f} {cf} {cz} {ms:8.2f} {fail:5d}"
        )
    return "\n".join(lines)


def thesis_check(csv_path: str) -> int:
    """The thesis' method and ours on the bundled sample, against its sample_truth.json."""
    import json
    from pathlib import Path

    from busdoor_ros.core.recording import read_csv

    rec = read_csv(csv_path)
    truth = json.loads(Path(csv_path).with_name("sample_truth.json").read_text())
    n = rec.n_samples
    df = FS / n
    print(f"{csv_path}: {n} samples, {n / FS:.3f} s, FFT resolution {df:.4f} Hz\n")
    print(f"{'method':34s} {'left f0':>8s} {'zeta':>7s} {'right f0':>9s} {'zeta':>7s}")
    rows = [("truth (simulator)", {d: (truth["f0_hz"][d], truth["zeta"][d]) for d in LEAVES})]
    whole = analyze_whole(rec, AnalyzerConfig()).estimates
    rows.append(("ours (reference, EIV-ML)", {d: (whole[d].f0_hz, whole[d].zeta) for d in LEAVES}))
    oo = analyze_whole(rec, AnalyzerConfig(sensors=LEAVES, reference="")).estimates
    rows.append(("ours (output-only, Whittle)", {d: (oo[d].f0_hz, oo[d].zeta) for d in LEAVES}))
    full = (0.0, FS / 2)
    for name, band in (("thesis app. A, global arg-max", full), ("thesis app. A, 5-20 Hz", BAND)):
        rows.append((name, {d: thesis_app_a(rec.axis_ms2(d, "y"), FS, band) for d in LEAVES}))
    rows.append(
        (
            "welch half-power, 5-20 Hz",
            {d: welch_half_power(rec.axis_ms2(d, "y"), FS) for d in LEAVES},
        )
    )
    for name, vals in rows:
        (fl, zl), (fr, zr) = vals["left"], vals["right"]
        print(f"{name:34s} {fl:8.3f} {zl:7.4f} {fr:9.3f} {zr:7.4f}")
    return 0


DELAY_METHODS = {"ours (joint delay)": {}, "previous (no delay term)": {"fit_delay": False}}


def delay_bench(n_windows: int, seed: int) -> int:
    """Door sensors lagging the portal by U(0, 15) ms against the same windows without a
    delay: ours (f0, zeta and the delay fitted jointly) and the previous estimator (no delay
    term), same data, same run."""
    rows = []
    for w in range(n_windows):
        lag_s = float(np.random.default_rng(seed * 7919 + w).uniform(0.0, 0.015))
        for case, delay_s in (("no delay", 0.0), ("delay 0-15 ms", lag_s)):
            rec, truth, _ = make_window(seed * 100000 + w, delay_s)
            for name, extra in DELAY_METHODS.items():
                t = time.perf_counter()
                est = analyze_whole(rec, AnalyzerConfig(**extra)).estimates
                dt = (time.perf_counter() - t) / len(LEAVES)
                for leaf, e in est.items():
                    ok = e.has_estimate
                    rows.append(dict(
                        case=case, method=name, f0=e.f0_hz if ok else np.nan,
                        zeta=e.zeta if ok else np.nan, f0_ci=e.f0_hz_ci95, zeta_ci=e.zeta_ci95,
                        f0_true=truth[leaf][0], zeta_true=truth[leaf][1], time_s=dt,
                        delay=e.delay_s, delay_ci=e.delay_s_ci95, delay_true=delay_s,
                        quality=e.quality,
                    ))  # fmt: skip
        if (w + 1) % 20 == 0:
            print(f"... {w + 1} windows", file=sys.stderr, flush=True)
    print(f"{n_windows} windows x 2 leaves, each without and with a door delay U(0, 15) ms\n")
    for case in ("no delay", "delay 0-15 ms"):
        sel = [r for r in rows if r["case"] == case]
        print(f"{case}:")
        print(summarise(sel, list(DELAY_METHODS)))
        for name in DELAY_METHODS:
            m = [r for r in sel if r["method"] == name]
            err = np.array([abs(r["delay"] - r["delay_true"]) for r in m if r["delay"] is not None])
            cov = [r["delay_ci"][0] <= r["delay_true"] <= r["delay_ci"][1] for r in m
                   if r["delay_ci"] and r["delay_ci"][1] > r["delay_ci"][0]]  # fmt: skip
            good = np.mean([r["quality"] == "good" for r in m])
            suspect = np.mean([r["quality"] == "suspect" for r in m])
            line = f"  {name:26s} quality good {100 * good:5.1f} %, suspect {100 * suspect:5.1f} %"
            if cov:
                line += (
                    f"; delay |err| median {1e3 * np.median(err):.3f} ms, p95 "
                    f"{1e3 * np.percentile(err, 95):.3f} ms, max {1e3 * err.max():.3f} ms, "
                    f"95 % coverage {100 * np.mean(cov):.1f} %"
                )
            print(line)
        print()
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--windows", type=int, default=200)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--methods", nargs="*", default=list(METHODS))
    parser.add_argument("--thesis-check", metavar="CSV", help="only run the thesis check on CSV")
    parser.add_argument(
        "--delays", action="store_true", help="door sensor delays: ours against the previous fit"
    )
    args = parser.parse_args()
    logging.disable(logging.WARNING)
    warnings.filterwarnings("ignore")
    if args.thesis_check:
        return thesis_check(args.thesis_check)
    if args.delays:
        return delay_bench(args.windows, args.seed)
    rows = []
    for w in range(args.windows):
        rec, truth, tonal = make_window(args.seed * 100000 + w)
        for name in args.methods:
            try:
                out, dt = METHODS[name](rec)
            except Exception as exc:  # a peer crashing on a window is a miss, not the end
                print(f"window {w}: {name} failed: {exc!r}", file=sys.stderr)
                out, dt = {leaf: (np.nan, np.nan, None, None) for leaf in LEAVES}, np.nan
            for leaf in LEAVES:
                f0, zeta, f_ci, z_ci = out[leaf]
                rows.append(
                    dict(
                        method=name,
                        window=w,
                        leaf=leaf,
                        tonal=tonal and leaf == "left",
                        line_in_window=tonal,
                        f0=f0,
                        zeta=zeta,
                        f0_ci=f_ci,
                        zeta_ci=z_ci,
                        f0_true=truth[leaf][0],
                        zeta_true=truth[leaf][1],
                        time_s=dt,
                    )
                )
        if (w + 1) % 20 == 0:
            print(f"... {w + 1} windows", file=sys.stderr, flush=True)
    print(f"{args.windows} windows x 2 leaves, 60 s at 256 Hz, noise 10 % of door RMS\n")
    print(summarise(rows, args.methods))
    print("\nwindows without an excitation line:")
    print(summarise([r for r in rows if not r["line_in_window"]], args.methods))
    print("\nwindows with an excitation line within 4 % of f0 (left leaf only):")
    print(summarise([r for r in rows if r["tonal"]], args.methods))
    ours_rmse = _zeta_rmse(rows, "ours (reference)")
    ratios = ", ".join(
        f"{m} {_zeta_rmse(rows, m) / ours_rmse:.0f}x" for m in args.methods if "ours" not in m
    )
    print(f"\nzeta rel RMSE, peer / ours (reference): {ratios}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
