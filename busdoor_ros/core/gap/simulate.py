"""A fitted model's door response to the measured portal: the simulator's integrator over the
whole record (from rest at its start), and the linear leaves' transmissibility by FFT.

The portal is input, not held-out data: a model is simulated over the whole record and judged
on the held-out blocks only (held_out_only), and a door with stops does not forget where it
was within seconds (from rest 2 s before a block, the true impact model itself left a gap of
0.45).
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
from scipy.fft import irfft, next_fast_len, rfft

from busdoor_ros.core.effects import REGISTRY
from busdoor_ros.core.gap.fits import Fit
from busdoor_ros.core.gap.prepare import GapData
from busdoor_ros.core.sim import LEAVES, respond

WARM_S = 2.0  # a held-out block's residual is filtered over the block and this span before it


def simulate_model(fit: Fit, data: GapData, i0: int = 0, i1: int | None = None):
    """The simulator's door integrator (respond) with the fitted leaves and force effects; door
    names mapped onto the simulator's leaves. Returns the DoorResponse keyed by door name."""
    names = dict(zip(data.doors, LEAVES, strict=False))
    sim_leaves = {names[d]: p for d, p in fit.leaf_params().items()}
    for leaf in LEAVES:  # a single-door recording: the other leaf is a silent copy
        sim_leaves.setdefault(leaf, next(iter(sim_leaves.values())))
    effects = [type(e)(e.name, dict(e.params), tuple(names[d] for d in e.leaves))
               for e in fit.sim_effects()]
    with np.errstate(all="ignore"):  # a diverging fitted law gives inf/NaN, judged by callers
        resp = respond(data.portal_ms2[i0:i1], data.fs_hz, sim_leaves, tuple(effects),
                       t0_s=i0 / data.fs_hz, duration_s=data.duration_s,
                       extra_force=fit.extra_force())
    for table in (resp.z_m, resp.v_m_per_s, resp.accel_ms2):
        for d in data.doors:
            table[d] = table.pop(names[d]) if d != names[d] else table[d]
    return resp


def held_out_only(accel: dict, split, fs_hz: float) -> dict:
    """A whole-record prediction kept on each held-out block and the WARM_S before it (the span
    its residual is filtered over), NaN elsewhere: what metrics.residual judges."""
    warm = int(round(WARM_S * fs_hz))
    n = next(iter(accel.values())).shape[0]
    span = np.zeros(n, dtype=bool)
    for i0, i1 in split.held_out:
        span[max(0, i0 - warm):i1] = True
    return {d: np.where(span, a, np.nan) for d, a in accel.items()}


def ensemble(fit: Fit) -> list[Fit]:
    """fit with each term's parameters replaced by every combination of its alternatives (a term
    whose parameters the training blocks leave open: `EffectSpec.ensemble`)."""
    specs = [REGISTRY.get(t.name) for t in fit.terms]  # discovered terms are in no registry
    options = [s.ensemble(t.params) if s is not None and s.ensemble and t.feasible
               else [t.params] for s, t in zip(specs, fit.terms, strict=True)]
    if all(len(o) == 1 for o in options):
        return [fit]
    return [dataclasses.replace(fit, terms=tuple(dataclasses.replace(t, params=p)
                                                 for t, p in zip(fit.terms, combo, strict=True)))
            for combo in itertools.product(*options)]


def portal_spectrum(data: GapData):
    """rfft of the portal zero-padded by 4 s to a fast length (a linear convolution from rest)
    and s = j w of its bins."""
    length = next_fast_len(data.n_samples + int(4 * data.fs_hz), real=True)
    return rfft(data.portal_ms2, length), 2j * np.pi * np.fft.rfftfreq(length, 1.0 / data.fs_hz)


def transmitted(data: GapData, fit: Fit) -> dict[str, np.ndarray]:
    """Door y of the linear leaves for the measured portal: the transmissibility
    (c s + k) / (m s^2 + c s + k), by FFT."""
    portal, s_j = portal_spectrum(data)
    return {d: transmissibility(portal, s_j, fit.b_z[d], fit.b_zd[d], data.n_samples)
            for d in data.doors}


def transmissibility(portal_spec, s_j, b_z, b_zd, n) -> np.ndarray:
    return irfft(portal_spec * (b_zd * s_j + b_z) / (s_j**2 + b_zd * s_j + b_z))[:n]
