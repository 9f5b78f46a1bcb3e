"""One fit per effect name: the linear base-excited SDOF of each leaf plus that effect's term.

Everything is written per unit mass, a_leaf = -F/m (busdoor_ros.core.sim.door), and fitted by
linear least squares of the equation of motion on the training samples (equation error):

    -a_f = b_z z_f + b_zd z'_f + theta * r(z_f, z'_f, t, other leaf)

per leaf, the two leaves stacked so an effect's coefficient is shared where the simulator's force
law shares it (one Effect with the same parameters on the leaves it acts on). The effect may act on
both leaves or on one; each choice is fitted and the one with the smallest training residual kept.
The nonlinear knobs (v_eps of the friction, gap_m of the stops, freq_hz of the tonal force) are
scanned on the training residual. Physical signs (f_c, k_c > 0, k_stop > k/4) are required: a
fit that needs otherwise is marked infeasible and can never be chosen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import welch

from busdoor_ros.core.gap.prepare import GapData
from busdoor_ros.core.gap.split import BlockSplit
from busdoor_ros.core.sim import EFFECT_NAMES, Effect, LeafParams

EFFECTS = EFFECT_NAMES  # the contract's vocabulary, owned by the simulator that makes them
MASS_KG = 80.0  # thesis ch. 3.2; only ratios to m are identifiable from accelerations
V_EPS_GRID_M_PER_S = (2e-4, 5e-4, 1e-3, 3e-3)
GAP_QUANTILES = (0.3, 0.45, 0.6, 0.7, 0.8, 0.87, 0.93, 0.97, 0.99)
TONAL_MIN_HZ = 2.0
# A stop is stiff: k_stop below k/4 is a small stiffness correction, not play in a lock.
STOP_MIN_REL = 0.25


@dataclass
class Fit:
    """A fitted model: per-leaf linear SDOF plus (maybe) one effect on some leaves."""

    effect: str
    leaves_on: tuple[str, ...]
    b_z: dict[str, float]  # k/m, 1/s^2
    b_zd: dict[str, float]  # c/m, 1/s
    params: dict[str, float] = field(default_factory=dict)  # Effect params (sim units)
    n_params: int = 0
    feasible: bool = True
    train_rss: float = math.nan

    def leaf_params(self) -> dict[str, LeafParams]:
        out = {}
        for leaf in self.b_z:
            k = MASS_KG * max(self.b_z[leaf], 1e-6)
            out[leaf] = LeafParams(MASS_KG, k, MASS_KG * max(self.b_zd[leaf], 0.0))
        return out

    def sim_effects(self) -> tuple[Effect, ...]:
        if self.effect == "none" or not self.feasible:
            return ()
        return (Effect(self.effect, dict(self.params), self.leaves_on),)

    def to_json(self) -> dict:
        base = {
            leaf: {
                "f0_hz": math.sqrt(max(self.b_z[leaf], 0.0)) / (2 * math.pi),
                "zeta": self.b_zd[leaf] / (2 * math.sqrt(max(self.b_z[leaf], 1e-12))),
                "k_n_per_m": MASS_KG * self.b_z[leaf],
                "c_ns_per_m": MASS_KG * self.b_zd[leaf],
                "m_kg": MASS_KG,
            }
            for leaf in self.b_z
        }
        out = {"baseline": base, "mass_assumed_kg": MASS_KG}
        if self.effect != "none":
            out["effect"] = {"name": self.effect, "leaves": list(self.leaves_on),
                             "params": dict(self.params), "feasible": self.feasible}
        return out


def _stack(data: GapData, mask: np.ndarray):
    """Training rows of both leaves: target -a_f and the per-leaf state signals."""
    doors = data.doors
    rows = {}
    for i, leaf in enumerate(doors):
        other = doors[1 - i] if len(doors) == 2 else leaf
        rows[leaf] = dict(
            y=-data.a_f[leaf][mask],
            z=data.z_f[leaf][mask],
            zd=data.zd_f[leaf][mask],
            z_o=data.z_f[other][mask],
            zd_o=data.zd_f[other][mask],
            t=data.t_s[mask],
        )
    return rows


def _solve(rows, doors, effect_cols) -> tuple[np.ndarray, float]:
    """LS of the stacked leaves; effect_cols(leaf, row) -> (n, p) shared columns (or None)."""
    n_base = 2 * len(doors)
    blocks, ys = [], []
    p_shared = None
    for i, leaf in enumerate(doors):
        r = rows[leaf]
        n = r["y"].shape[0]
        shared = effect_cols(leaf, r)
        if shared is not None and p_shared is None:
            p_shared = shared.shape[1]
        x = np.zeros((n, n_base + (p_shared or 0)))
        x[:, 2 * i] = r["z"]
        x[:, 2 * i + 1] = r["zd"]
        if shared is not None:
            x[:, n_base:] = shared
        blocks.append(x)
        ys.append(r["y"])
    if p_shared is None:
        blocks = [b[:, :n_base] for b in blocks]
    x = np.vstack(blocks)
    y = np.concatenate(ys)
    scale = np.sqrt(np.mean(x * x, axis=0)) + 1e-300
    theta, *_ = np.linalg.lstsq(x / scale, y, rcond=None)
    theta = theta / scale
    rss = float(np.sum((y - x @ theta) ** 2))
    return theta, rss


def _base_dicts(theta, doors):
    return (
        {leaf: float(theta[2 * i]) for i, leaf in enumerate(doors)},
        {leaf: float(theta[2 * i + 1]) for i, leaf in enumerate(doors)},
    )


def _leaf_sets(doors) -> list[tuple[str, ...]]:
    return [tuple(doors)] + ([(d,) for d in doors] if len(doors) == 2 else [])


def fit_baseline(data: GapData, split: BlockSplit) -> Fit:
    rows = _stack(data, split.mask("train"))
    theta, rss = _solve(rows, data.doors, lambda leaf, r: None)
    b_z, b_zd = _base_dicts(theta, data.doors)
    return Fit("none", (), b_z, b_zd, {}, 2 * len(data.doors), True, rss)


def nonlinear_states(data: GapData, z_model: dict, zd_model: dict) -> dict:
    """Full-band state estimates for the nonlinear terms: below the fit band the door is
    quasi-static and the baseline model's z (driven by the measured portal, noise-free) is used,
    inside it the measured z: z_nl = z_model + H (z_meas - z_model) with H z_meas = z_f."""
    return {
        leaf: (
            z_model[leaf] + data.z_f[leaf] - data.fit_band(z_model[leaf]),
            zd_model[leaf] + data.zd_f[leaf] - data.fit_band(zd_model[leaf]),
        )
        for leaf in data.doors
    }


def fit_candidate(
    name: str, data: GapData, split: BlockSplit, base: Fit, states: dict | None = None
) -> Fit:
    """The best training fit of effect `name` over its leaf sets and knobs.

    states: nonlinear_states(...) for the nonlinear terms (default: the fit-band z_f, z'_f).
    """
    if name == "none":
        return base
    mask = split.mask("train")
    rows = _stack(data, mask)
    states = states or {leaf: (data.z_f[leaf], data.zd_f[leaf]) for leaf in data.doors}
    for leaf in data.doors:
        rows[leaf]["nl"] = (states[leaf], mask, data.fit_band)
    doors = data.doors
    n_base = 2 * len(doors)
    best: Fit | None = None
    for on, knob, cols, to_params, n_extra in _variants(name, data, rows, base):
        theta, rss = _solve(rows, doors, lambda leaf, r, on=on, cols=cols: (
            cols(r) if leaf in on else np.zeros((r["y"].shape[0], cols(r).shape[1]))))
        if best is not None and rss >= best.train_rss:
            continue
        b_z, b_zd = _base_dicts(theta, doors)
        params, feasible = to_params(theta[n_base:], knob)
        best = Fit(name, on, b_z, b_zd, params, n_base + n_extra, feasible, rss)
    if best is None:  # no variant applies (coupled_leaf with one door): not a candidate here
        return Fit(name, (), base.b_z, base.b_zd, {}, base.n_params, False, math.inf)
    return best


def _variants(name, data: GapData, rows, base: Fit):
    """(leaves_on, knob, columns(row), theta -> (params, feasible), n_extra_params) to try."""
    doors = data.doors
    m = MASS_KG
    if name == "coupled_leaf":
        if len(doors) != 2:
            return
        sign = {doors[0]: 1.0, doors[1]: -1.0}

        def cols(r):
            return np.column_stack([r["z"] - r["z_o"], r["zd"] - r["zd_o"]])

        def params(th, _):
            k_c, c_c = m * th[0], m * th[1]
            return {"k_c_n_per_m": float(k_c), "c_c_ns_per_m": float(max(c_c, 0.0))}, k_c > 0

        del sign
        yield tuple(doors), None, cols, params, 2
        return
    for on in _leaf_sets(doors):
        if name == "cubic_stiffness":
            yield on, None, lambda r: _nl(r, lambda z, zd: z**3), (
                lambda th, _: ({"k3_n_per_m3": float(m * th[0])}, True)), 1
        elif name == "coulomb_friction":
            for v_eps in V_EPS_GRID_M_PER_S:
                yield on, v_eps, (lambda r, v=v_eps: _nl(r, lambda z, zd: np.tanh(zd / v))), (
                    lambda th, v: ({"f_c_n": float(m * th[0]), "v_eps_m_per_s": v},
                                   th[0] > 0)), 2
        elif name == "impacts":
            z_abs = np.concatenate([np.abs(rows[leaf]["nl"][0][0][rows[leaf]["nl"][1]])
                                    for leaf in on])
            k_rel = float(np.mean([base.b_z[leaf] for leaf in on]))  # k/m of the leaves
            for gap in np.quantile(z_abs, GAP_QUANTILES):
                def stop(r, g=float(gap)):
                    return _nl(r, lambda z, zd: np.sign(z) * np.maximum(np.abs(z) - g, 0.0))

                yield on, float(gap), stop, (
                    lambda th, g, k_rel=k_rel: ({"k_stop_n_per_m": float(m * th[0]), "gap_m": g},
                                   th[0] > STOP_MIN_REL * k_rel)), 2
        elif name == "stiffness_drift":

            def drift(r, leaf_on=on, duration=data.duration_s):
                # k(t) = k (1 + dk_rel t / T): the term k dk_rel (t/T) z / m, k/m from the baseline
                b = np.mean([base.b_z[leaf] for leaf in leaf_on])
                return (b * r["t"] / duration * r["z"])[:, None]

            yield on, None, drift, (lambda th, _: ({"dk_rel": float(th[0])}, th[0] > -0.9)), 1
        elif name == "tonal_force":
            freq = _tonal_frequency(data, rows, base, on)
            if freq is None:
                continue
            w = 2 * math.pi * freq

            def tone(r, w=w):
                return np.column_stack([np.sin(w * r["t"]), np.cos(w * r["t"])])

            def params(th, f):
                # a = -(th_s sin + th_c cos) = (F/m) sin(w t + phi)
                amp = m * math.hypot(th[0], th[1])
                phase = math.atan2(-th[1], -th[0])
                return {"f_n": amp, "freq_hz": f, "phase_rad": phase % (2 * math.pi)}, True

            yield on, freq, tone, params, 3


def _nl(row, term) -> np.ndarray:
    """H term(z_nl, z'_nl) on the training rows: the regressor filtered like the target."""
    (z, zd), mask, band = row["nl"]
    return band(term(z, zd))[mask][:, None]


def _tonal_frequency(data: GapData, rows, base: Fit, on) -> float | None:
    """The strongest line in the baseline's equation-error residual, refined on the training
    samples by maximising the residual's projection on sin/cos (a non-uniform DFT)."""
    fs = data.fs_hz
    resid = {}
    for leaf in on:
        r = rows[leaf]
        resid[leaf] = r["y"] - base.b_z[leaf] * r["z"] - base.b_zd[leaf] * r["zd"]
    t = rows[on[0]]["t"]
    nper = int(4 * fs)
    psd = 0.0
    for leaf in on:
        f_hz, p = welch(resid[leaf], fs=fs, nperseg=nper)
        psd = psd + p
    band = (f_hz >= TONAL_MIN_HZ) & (f_hz <= 0.48 * fs)
    floor = np.convolve(psd, np.ones(31) / 31, mode="same") + 1e-300
    ratio = np.where(band, psd / floor, 0.0)
    f_peak = float(f_hz[int(np.argmax(ratio))])

    def power(freqs):
        ph = np.exp(-2j * np.pi * np.outer(freqs, t))
        return sum(np.abs(ph @ resid[leaf]) ** 2 for leaf in on)

    step = fs / nper
    grid = np.linspace(f_peak - step, f_peak + step, 81)
    f1 = grid[int(np.argmax(power(grid)))]
    grid = np.linspace(f1 - step / 40, f1 + step / 40, 41)
    return float(grid[int(np.argmax(power(grid)))])
