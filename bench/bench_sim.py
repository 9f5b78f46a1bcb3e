"""Simulator speed and agreement against scipy peers, measured in one run.

    .venv/bin/python bench/bench_sim.py [--duration 4] [--full 120]

Rows: our exact linear door (matrix exponential, FOH, lfilter over modal coordinates) against
scipy.signal.lsim of the same SDOF; our compiled RK4 with each nonlinear effect against
scipy.integrate.solve_ivp (DOP853, rtol 1e-8) on the same input. Both peers get the same
band-limited (4x upsampled) portal input, so the differences are the integrators'. CPU seconds.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import scipy.integrate
import scipy.signal

from busdoor_ros.core.effects import REGISTRY
from busdoor_ros.core.sim import (
    LEAVES,
    Effect,
    ForceLaw,
    Scenario,
    respond,
    simulate,
)
from busdoor_ros.core.sim.door import UPSAMPLE, band_limited_upsample


def cpu(fn):
    t0 = time.process_time()
    out = fn()
    return out, time.process_time() - t0


def mid(ranges: dict[str, tuple[float, float]]) -> dict[str, float]:
    return {k: 0.5 * (lo + hi) for k, (lo, hi) in ranges.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration", type=float, default=4.0, help="s, for the peer rows")
    parser.add_argument("--full", type=float, default=120.0, help="s, for the whole simulate()")
    args = parser.parse_args()
    scenario = Scenario(duration_s=args.duration)
    fs, leaves = scenario.fs_hz, scenario.leaves
    base = simulate(scenario, seed=1).truth.portal_accel_ms2
    fine = band_limited_upsample(base, UPSAMPLE)
    t_fine = np.arange(fine.size) / (fs * UPSAMPLE)
    t = np.arange(base.size) / fs
    rows = []

    ours, t_ours = cpu(lambda: respond(base, fs, leaves))

    def lsim_peer():
        out = {}
        for leaf in LEAVES:
            p = leaves[leaf]
            sys = scipy.signal.lti(
                [[0, 1], [-p.k_n_per_m / p.m_kg, -p.c_ns_per_m / p.m_kg]],
                [[0], [1]],
                [[1, 0]],
                [[0]],
            )
            out[leaf] = scipy.signal.lsim(sys, -fine, t_fine, interp=True)[1][::UPSAMPLE]
        return out

    peer, t_peer = cpu(lsim_peer)
    err = max(np.abs(ours.z_m[k] - peer[k]).max() / np.abs(peer[k]).max() for k in LEAVES)
    rows.append(("none (exact)", "scipy.signal.lsim", t_ours, t_peer, err))

    # the first nonlinear law of a process loads numba's compiled RK4 loop (or compiles it)
    _, t_load = cpu(lambda: respond(base[:64], fs, leaves, (Effect("impacts", mid(
        REGISTRY["impacts"].ranges)),)))
    for name, ranges in ((n, s.ranges) for n, s in REGISTRY.items()):
        if name in ("none", "tonal_force"):
            continue
        effect = Effect(name, mid(ranges))
        ours, t_ours = cpu(lambda effect=effect: respond(base, fs, leaves, (effect,)))
        law = ForceLaw(leaves, (effect,), base.size / fs)
        m = np.array([law.laws[0].m, law.laws[1].m])

        def rhs(time_s, y, law=law, m=m):
            a_b = np.interp(time_s, t_fine, fine)
            f = law.forces(y[:2], y[2:], time_s)
            return [y[2], y[3], -a_b - f[0] / m[0], -a_b - f[1] / m[1]]

        sol, t_peer = cpu(
            lambda rhs=rhs: scipy.integrate.solve_ivp(
                rhs,
                (0, t[-1]),
                [0, 0, 0, 0],
                method="DOP853",
                t_eval=t,
                rtol=1e-8,
                atol=1e-12,
            )
        )
        err = max(
            np.abs(ours.z_m[k] - sol.y[i]).max() / np.abs(sol.y[i]).max()
            for i, k in enumerate(LEAVES)
        )
        rows.append((f"{name} ({ours.method} x{ours.n_substeps})", "solve_ivp DOP853", t_ours,
                     t_peer, err))

    print(f"door response of 2 leaves, {args.duration:g} s at {fs:g} Hz (CPU s; the compiled RK4 "
          f"loop loaded once before, {t_load:.2f} s)")
    print(
        f"{'case':32s} {'peer':20s} {'ours':>8s} {'peer':>8s} {'speedup':>8s} {'max rel diff':>13s}"
    )
    for case, peer_name, a, b, e in rows:
        print(f"{case:32s} {peer_name:20s} {a:8.3f} {b:8.3f} {b / a:8.1f} {e:13.2e}")
    full, t_full = cpu(
        lambda: simulate(
            Scenario(
                duration_s=args.full,
                effects=(Effect("impacts", mid(REGISTRY["impacts"].ranges)),),
            ),
            seed=2,
        )
    )
    print(
        f"whole simulate() with impacts, 3 sensors, {args.full:g} s: {t_full:.2f} CPU s "
        f"(target <= 3 s); {math.prod(full.recording.accel['left'].shape)} values per sensor"
    )


if __name__ == "__main__":
    main()
