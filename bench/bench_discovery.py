"""Term discovery: our forward selection (busdoor_ros.core.gap.discover) against PySINDy's STLSQ
on the same library, the same training rows and the same held-out simulation, in one run.

Each recording holds one effect and the diagnosis knows NO named effect (candidates=()), so the
gap is unexplained and discovery must find the term. For PySINDy, STLSQ (sequentially
thresholded least squares, pysindy.STLSQ) is fitted on the RMS-scaled library matrix with the
baseline columns, at several thresholds; the library terms it keeps are simulated like ours.
Reported: the terms found, the held-out gap with them against the baseline's and the floor, and
the time of each method.

    .venv/bin/python bench/bench_discovery.py [--seed 5]   (pip install pysindy)
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from busdoor_ros.core.effects import REGISTRY
from busdoor_ros.core.gap import Settings, diagnose
from busdoor_ros.core.gap.discover import setup
from busdoor_ros.core.gap.models import set_up
from busdoor_ros.core.sim import Effect, Scenario, simulate

CASES = ("cubic_stiffness", "coulomb_friction", "impacts", "stiffness_drift", "none")
THRESHOLDS = (0.02, 0.05, 0.1)
MAX_TERMS = 3


def stlsq(fitted, diag, threshold):
    import pysindy as ps

    chosen = diag.chosen
    su = setup(*fitted, chosen)
    doors = su.doors
    blocks, ys = [], []
    n_lib = len(su.lib)
    for i, d in enumerate(doors):
        r_z = su.data.z_f[d][su.mask]
        r_zd = su.data.zd_f[d][su.mask]
        x = np.zeros((r_z.size, 2 * len(doors) + n_lib))
        x[:, 2 * i], x[:, 2 * i + 1] = r_z, r_zd
        for j, term in enumerate(su.lib):
            x[:, 2 * len(doors) + j] = su.columns[term.label][d]
        blocks.append(x)
        ys.append(-su.data.a_f[d][su.mask])
    x, y = np.vstack(blocks), np.concatenate(ys)
    scale = np.sqrt(np.mean(x**2, axis=0)) + 1e-300
    opt = ps.STLSQ(threshold=threshold, alpha=1e-9, max_iter=20)
    opt.fit(x / scale, y[:, None] / np.std(y))
    coef = np.ravel(opt.coef_)[2 * len(doors):]
    keep = [su.lib[j] for j in np.argsort(-np.abs(coef)) if coef[j] != 0][:MAX_TERMS]
    if not keep:
        return [], diag.gap_before
    cand, _ = su.evaluate(*fitted, chosen, keep)
    return [t.label for t in keep], cand.gap


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--duration", type=float, default=30.0)
    args = ap.parse_args()
    try:
        import pysindy  # noqa: F401
    except ModuleNotFoundError:
        print("pysindy not installed (pip install pysindy): only our forward selection runs")
    settings = Settings(n_blocks=6, combos=False, candidates=(), discovery=True)
    print(f"{'effect':18s} {'gap_before':>10s} {'floor':>8s} | ours: terms, gap, s | "
          "STLSQ (threshold): terms, gap, s")
    for i, name in enumerate(CASES):
        effects = ()
        if name != "none":
            spec = REGISTRY[name]
            effects = (Effect(name, {k: lo + 0.7 * (hi - lo)
                                     for k, (lo, hi) in spec.ranges.items()}),)
        sim = simulate(Scenario(duration_s=args.duration, effects=effects), seed=args.seed + i)
        fitted = set_up(sim.recording, settings)
        t0 = time.perf_counter()
        diag = diagnose(sim.recording, settings=settings, fitted=fitted)
        t_ours = diag.timing_s.get("discovery_s", 0.0)
        ours = [d["term"] for d in diag.discovered]
        gap_ours = diag.discovered[-1]["gap"] if diag.discovered else diag.gap_before
        line = (f"{name:18s} {diag.gap_before:10.4g} {diag.gap_floor:8.3g} | {ours}, "
                f"{gap_ours:.4g}, {t_ours:.1f} s |")
        if "pysindy" in sys.modules and diag.verdict != "adequate":
            for th in THRESHOLDS:
                t0 = time.perf_counter()
                terms, gap = stlsq(fitted, diag, th)
                line += f" ({th:g}) {terms}, {gap:.4g}, {time.perf_counter() - t0:.1f} s;"
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
