"""Force effects: a term in the door's force law F(z, z', t, other leaf), N.

Each declaration gives the term as text (the simulator compiles it into its integrators) and its
equation-error fit: per unit mass, -a_f = b_z z_f + b_zd z'_f + theta * r, where r are the
`Variant.cols` (filtered like the target). Ranges: "noticeable but realistic" on the default
drive (z_rms ~ 0.14 mm, z' rms ~ 8 mm/s, k ~ 3.4e5 N/m), see docs/sim.md.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import welch

from busdoor_ros.core.effects import CouplingScan, EffectSpec, OutputErrorScan, Param, Variant
from busdoor_ros.core.thesis import LEAF_MASS_KG

MASS_KG = LEAF_MASS_KG  # only ratios to m are identifiable from accelerations
V_EPS_GRID_M_PER_S = (2e-4, 5e-4, 1e-3, 3e-3)
# clearances to try: 3-4 % of the peak apart near the peaks, where the stops of the benchmark
# sit (9 quantiles put it 20 % off beside friction and the pair lost to a cubic stand-in)
GAP_QUANTILES = (0.3, 0.45, 0.6, 0.7, 0.76, 0.8, 0.84, 0.87, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99)
STOP_MIN_REL = 0.25  # a stop is stiff: k_stop below k/4 is a stiffness correction, not play
TONAL_MIN_HZ = 2.0
STEP_GRID_S = 0.25
STEP_MIN_SIDE = 0.05  # a step needs >= 5 % of the training samples on either side
STEP_ENSEMBLE = 5  # step times averaged over a span no training sample resolves


def leaf_sets(doors) -> list[tuple[str, ...]]:
    """Both leaves, then each alone."""
    return [tuple(doors)] + ([(d,) for d in doors] if len(doors) == 2 else [])


def _r(x: float) -> str:
    return repr(float(x))


# ------------------------------------------------------------------ coupled_leaf
def _coupled_variants(ctx):
    if len(ctx.doors) != 2:
        return

    def cols(r):
        return np.column_stack([r["z"] - r["z_o"], r["zd"] - r["zd_o"]])

    def params(th, _):
        k_c, c_c = MASS_KG * th[0], MASS_KG * th[1]
        return {"k_c_n_per_m": float(k_c), "c_c_ns_per_m": float(max(c_c, 0.0))}, k_c > 0

    yield Variant(tuple(ctx.doors), None, cols, params, 2)


COUPLED = EffectSpec(
    "coupled_leaf", "force", True,
    {"k_c_n_per_m": Param(None, 5.0e4, 1.5e5, "N/m", "central seal stiffness between leaves"),
     "c_c_ns_per_m": Param(0.0, 0.0, 150.0, "N s/m", "central seal damping")},
    "+/- [k_c (z_l - z_r) + c_c (z_l' - z_r')], equal and opposite",
    "equation error, then k_c / k scanned 0.05-0.5 by output error on the training blocks",
    between_leaves=True,
    check=lambda p: None if p["k_c_n_per_m"] >= 0 and p["c_c_ns_per_m"] >= 0
    else "k_c_n_per_m, c_c_ns_per_m >= 0",
    force_text=lambda p, leaf: (f"{leaf.sign}({_r(p['k_c_n_per_m'])} * (zl - zr) + "
                                f"{_r(p['c_c_ns_per_m'])} * (vl - vr))"),
    rate=lambda p, k, c: (2 * p["k_c_n_per_m"], 2 * p["c_c_ns_per_m"]),
    lti=lambda p: (p["k_c_n_per_m"] * np.array([[1.0, -1.0], [-1.0, 1.0]]),
                   p["c_c_ns_per_m"] * np.array([[1.0, -1.0], [-1.0, 1.0]])),
    variants=_coupled_variants,
    coupling=CouplingScan((0.05, 0.1, 0.2, 0.35, 0.5),
                          lambda k_c: {"k_c_n_per_m": k_c, "c_c_ns_per_m": 0.0}),
)


# ------------------------------------------------------------------ cubic_stiffness
def _cubic_variants(ctx):
    for on in leaf_sets(ctx.doors):
        yield Variant(on, None, lambda r: ctx.nl(r, lambda z, zd: z**3),
                      lambda th, _: ({"k3_n_per_m3": float(MASS_KG * th[0])}, True), 1)


def _k3_grid(fit, data) -> list[float]:
    """k3 at which the cubic force is 1/32 .. 1 of the linear one at the door's peak
    displacement (99 % quantile of |z|): a grid of the door's own scale."""
    k = MASS_KG * float(np.mean([fit.b_z[d] for d in data.doors]))
    z_peak = float(np.quantile(np.abs(np.concatenate([data.z_f[d] for d in data.doors])), 0.99))
    return [share * k / z_peak**2 for share in 2.0 ** -np.arange(6)] if z_peak > 0 else []


CUBIC = EffectSpec(
    "cubic_stiffness", "force", False,
    {"k3_n_per_m3": Param(None, 4.0e11, 1.5e12, "N/m^3", "hardening seal")},
    "k3 z^3", "equation error on full-band z (model below 3 Hz), refitted on its own simulation;"
    " beside a clip by output error over k3 z_peak^2 / k = 1/32 .. 1",
    force_text=lambda p, leaf: f"{_r(p['k3_n_per_m3'])} * {leaf.z} * {leaf.z} * {leaf.z}",
    variants=_cubic_variants,
    # the clip pins the peaks where a hardening shows and the fit sees them filled with the
    # linear prediction: the equation error put k3 100 x low (floor pair 44)
    output_error=OutputErrorScan("k3_n_per_m3", lambda fit, data, own: _k3_grid(fit, data),
                                 beside_clip_only=True),
)


# ------------------------------------------------------------------ coulomb_friction
def _friction_variants(ctx):
    for on in leaf_sets(ctx.doors):
        for v_eps in V_EPS_GRID_M_PER_S:
            yield Variant(on, v_eps, lambda r, v=v_eps: ctx.nl(r, lambda z, zd: np.tanh(zd / v)),
                          lambda th, v: ({"f_c_n": float(MASS_KG * th[0]), "v_eps_m_per_s": v},
                                         th[0] > 0), 2)


FRICTION = EffectSpec(
    "coulomb_friction", "force", False,
    {"f_c_n": Param(None, 5.0, 15.0, "N", "dry friction force"),
     "v_eps_m_per_s": Param(2e-4, None, None, "m/s", "smoothing velocity (1/40 of z' rms)")},
    "f_c tanh(z' / v_eps)", "equation error, v_eps 0.2, 0.5, 1, 3 mm/s each; f_c > 0; "
    "v_eps picked by output error on the training blocks (combinations keep it)",
    check=lambda p: None if p["f_c_n"] >= 0 and p["v_eps_m_per_s"] > 0
    else "f_c_n >= 0 and v_eps_m_per_s > 0",
    force_text=lambda p, leaf: f"{_r(p['f_c_n'])} * tanh({leaf.v} * {_r(1 / p['v_eps_m_per_s'])})",
    rate=lambda p, k, c: (0.0, p["f_c_n"] / p["v_eps_m_per_s"]),
    variants=_friction_variants,
    # the filtered states smooth the tanh: equation error put v_eps 2.5 x high (floor pair 2)
    knob_grid=V_EPS_GRID_M_PER_S,
)


# ------------------------------------------------------------------ impacts
def _impact_variants(ctx):
    for on in leaf_sets(ctx.doors):
        z_abs = np.concatenate([np.abs(ctx.nl_state(leaf)) for leaf in on])
        k_rel = float(np.mean([ctx.b_z[leaf] for leaf in on]))
        for gap in np.quantile(z_abs, GAP_QUANTILES):
            def stop(r, g=float(gap)):
                return ctx.nl(r, lambda z, zd: np.sign(z) * np.maximum(np.abs(z) - g, 0.0))

            yield Variant(on, float(gap), stop, lambda th, g, k_rel=k_rel: (
                {"k_stop_n_per_m": float(MASS_KG * th[0]), "gap_m": g},
                th[0] > STOP_MIN_REL * k_rel), 2)


def _impact_text(p, leaf):
    pen = f"(abs({leaf.z}) - {_r(p['gap_m'])})"
    return f"{_r(0.5 * p['k_stop_n_per_m'])} * copysign({pen} + abs({pen}), {leaf.z})"


IMPACTS = EffectSpec(
    "impacts", "force", False,
    {"k_stop_n_per_m": Param(None, 1.0e6, 4.0e6, "N/m", "stop stiffness"),
     "gap_m": Param(None, 2.0e-4, 3.0e-4, "m", "clearance to the stop")},
    "k_stop (|z| - gap) sign(z) when |z| > gap",
    "equation error, gap at 14 quantiles of |z|; k_stop > k/4; refitted on its own simulation;"
    " k_stop then rescaled 0.84-2 x by output error on the training blocks",
    check=lambda p: None if p["k_stop_n_per_m"] >= 0 and p["gap_m"] > 0
    else "k_stop_n_per_m >= 0 and gap_m > 0",
    force_text=_impact_text,
    rate=lambda p, k, c: (p["k_stop_n_per_m"], 0.0),
    variants=_impact_variants,
    # the filtered states dilute the stop force: the equation error puts k_stop low (up to 5 x)
    output_error=OutputErrorScan("k_stop_n_per_m", lambda fit, data, own: [
        2 ** (k / 4) * own for k in (-1, 1, 2, 3, 4)]),
)


def _relative_to_own_k(on, b_base: float):
    """The regressor b_base dk t z fits the change of k/m; the law is dk_rel of the leaf's own
    fitted k: dk_rel = dk b_base / b_fit (else a step fitted 0.26 came out 0.33)."""
    def rescale(p, b_fit):
        b = float(np.mean([b_fit[leaf] for leaf in on]))
        return {**p, "dk_rel": p["dk_rel"] * b_base / b} if b > 0 else p

    return rescale


# ------------------------------------------------------------------ stiffness_drift
def _drift_variants(ctx):
    for on in leaf_sets(ctx.doors):
        b = float(np.mean([ctx.b_z[leaf] for leaf in on]))

        def drift(r, b=b):  # k (1 + dk_rel t / T): the term (k/m) dk_rel (t / T) z
            return (b * r["t"] / ctx.duration_s * r["z"])[:, None]

        yield Variant(on, None, drift, lambda th, _: ({"dk_rel": float(th[0])}, th[0] > -0.9), 1,
                      _relative_to_own_k(on, b))


DRIFT = EffectSpec(
    "stiffness_drift", "force", True,
    {"dk_rel": Param(None, -0.25, -0.12, "1", "relative stiffness change over the record")},
    "k dk_rel (t / T) z: f0 ends at f0 sqrt(1 + dk_rel)", "equation error",
    check=lambda p: None if p["dk_rel"] > -1 else "dk_rel > -1 (stiffness stays positive)",
    force_text=lambda p, leaf: f"{_r(leaf.k * p['dk_rel'] / leaf.T)} * t * {leaf.z}",
    rate=lambda p, k, c: (k * max(0.0, p["dk_rel"]), 0.0),
    variants=_drift_variants,
    weak={"dk_rel": -0.12},
)


# ------------------------------------------------------------------ stiffness_step
def _step_variants(ctx):
    t_all = np.concatenate([ctx.rows[d]["t"] for d in ctx.doors[:1]])
    t_sorted = np.sort(t_all)
    grid = np.arange(t_sorted[0], t_sorted[-1], STEP_GRID_S)
    counts = np.searchsorted(t_sorted, grid)
    # steps with the same training samples on each side give the same columns: one knob each,
    # at the middle of its span (a step inside a held-out block is timed to its middle)
    knobs = []
    for c in np.unique(counts):
        if not STEP_MIN_SIDE <= c / t_sorted.size <= 1 - STEP_MIN_SIDE:
            continue
        ts = grid[counts == c]
        knobs.append((0.5 * (ts[0] + ts[-1]), ts[-1] - ts[0] + STEP_GRID_S))
    for on in leaf_sets(ctx.doors):
        b = float(np.mean([ctx.b_z[leaf] for leaf in on]))
        for ts, span in knobs:
            def step(r, b=b, ts=float(ts)):
                return (b * (r["t"] >= ts) * r["z"])[:, None]

            yield Variant(on, float(ts), step, lambda th, ts, span=float(span): (
                {"dk_rel": float(th[0]), "t_step_s": ts, "t_step_span_s": span},
                th[0] > -0.9), 2, _relative_to_own_k(on, b))


def _step_ensemble(p) -> list[dict]:
    """The step times the training blocks cannot tell apart (t_step_s +- span / 2): a held-out
    prediction is their mean, the expected response when the time is only known to lie
    there (a step at the span's middle would be a confident guess)."""
    if p.get("t_step_span_s", 0.0) <= 2 * STEP_GRID_S:
        return [p]
    offsets = (np.arange(STEP_ENSEMBLE) + 0.5) / STEP_ENSEMBLE - 0.5
    return [{**p, "t_step_s": p["t_step_s"] + u * p["t_step_span_s"], "t_step_span_s": 0.0}
            for u in offsets]


STEP = EffectSpec(
    "stiffness_step", "force", True,
    {"dk_rel": Param(None, -0.3, -0.12, "1", "relative stiffness change at the step"),
     "t_step_s": Param(None, 12.0, 40.0, "s", "time of the step from the record's start"),
     "t_step_span_s": Param(0.0, None, None, "s", "a fitted step's time is known to lie "
                            "within t_step_s +- t_step_span_s / 2 (no training data between)")},
    "k dk_rel [t >= t_step] z (a loosened bolt or hinge)",
    f"equation error, t_step scanned every {STEP_GRID_S} s of the training blocks; where no "
    "training sample tells the time, the held-out prediction is the mean over that span",
    check=lambda p: None if p["dk_rel"] > -1 else "dk_rel > -1 (stiffness stays positive)",
    force_text=lambda p, leaf: (f"{_r(leaf.k * p['dk_rel'])} * (t >= {_r(p['t_step_s'])}) * "
                                f"{leaf.z}"),
    rate=lambda p, k, c: (k * max(0.0, p["dk_rel"]), 0.0),
    variants=_step_variants,
    ensemble=_step_ensemble,
    weak={"dk_rel": -0.12, "t_step_s": 40.0},
)


# ------------------------------------------------------------------ tonal_force
def tonal_frequencies(ctx, on) -> list[float]:
    """The strongest line in the equation-error residual of the model the tone joins and, if
    elsewhere, the strongest line of the door's relative motion over the portal's (Welch,
    2 Hz - 0.48 fs; a line the door holds and the portal does not): a tone strong enough to
    dominate the door's motion pulls the baseline's k to it (f0 at the tone, the residual's
    line gone). Each refined on the training samples by maximising the projection on sin/cos."""
    fs = ctx.fs_hz
    t = ctx.rows[on[0]]["t"]
    nper = int(4 * fs)
    f_hz, portal = welch(ctx.data.portal_ms2[ctx.mask], fs=fs, nperseg=nper)
    # over the portal's PSD where it has content, its median level where it has none (a low-
    # pass's or the road's roll-off: a ratio there peaks at noise, 59-119 Hz on linear doors)
    band = (f_hz >= TONAL_MIN_HZ) & (f_hz <= 0.48 * fs)
    portal = portal + float(np.median(portal[band])) + 1e-300
    out: list[float] = []
    for signals, over in (({leaf: ctx.residual(leaf) for leaf in on}, 1.0),
                          ({leaf: ctx.rows[leaf]["y"] for leaf in on}, portal)):
        freq = _strongest_line(signals, t, fs, nper, over)
        if all(abs(freq - f) > fs / nper for f in out):
            out.append(freq)
    return out


def _strongest_line(signals, t, fs, nper, over) -> float:
    psd = 0.0
    for x in signals.values():
        f_hz, p = welch(x, fs=fs, nperseg=nper)
        psd = psd + p
    psd = psd / over
    band = (f_hz >= TONAL_MIN_HZ) & (f_hz <= 0.48 * fs)
    floor = np.convolve(psd, np.ones(31) / 31, mode="same") + 1e-300
    f_peak = float(f_hz[int(np.argmax(np.where(band, psd / floor, 0.0)))])

    def power(freqs):
        ph = np.exp(-2j * np.pi * np.outer(freqs, t))
        return sum(np.abs(ph @ x) ** 2 for x in signals.values())

    step = fs / nper
    grid = np.linspace(f_peak - step, f_peak + step, 41)
    f1 = grid[int(np.argmax(power(grid)))]
    grid = np.linspace(f1 - step / 20, f1 + step / 20, 41)
    return float(grid[int(np.argmax(power(grid)))])


def _tonal_variants(ctx):
    for on in leaf_sets(ctx.doors):
        for freq in tonal_frequencies(ctx, on):
            yield from _tone_variant(on, freq)


def _tone_variant(on, freq):
    w = 2 * math.pi * freq

    def tone(r):
        return np.column_stack([np.sin(w * r["t"]), np.cos(w * r["t"])])

    def params(th, f):  # a = -(th_s sin + th_c cos) = (F/m) sin(w t + phi)
        amp = MASS_KG * math.hypot(th[0], th[1])
        phase = math.atan2(-th[1], -th[0])
        return {"f_n": amp, "freq_hz": f, "phase_rad": phase % (2 * math.pi)}, True

    yield Variant(on, freq, tone, params, 3)


def _tone(p) -> str:
    return f"{_r(p['f_n'])} * sin({_r(2 * math.pi * p['freq_hz'])} * t + {_r(p['phase_rad'])})"


TONAL = EffectSpec(
    "tonal_force", "force", True,
    {"f_n": Param(None, 25.0, 50.0, "N", "amplitude of the applied force"),
     "freq_hz": Param(None, 15.0, 35.0, "Hz", "its frequency"),
     "phase_rad": Param(0.0, 0.0, 2 * math.pi, "rad", "its phase")},
    "-f_n sin(2 pi freq_hz t + phase): an applied force the portal does not see",
    "frequency of the strongest line in the residual of the model it joins and in the door's "
    "motion over the portal's (each refined to 1e-3 Hz, each a variant), then equation error",
    exact=True,
    check=lambda p: None if p["freq_hz"] > 0 else "freq_hz > 0",
    force_text=lambda p, leaf: f"-({_tone(p)})",
    applied_text=_tone,
    variants=_tonal_variants,
    weak={"freq_hz": 35.0},  # farthest from resonance: the weakest response
)

SPECS = [COUPLED, CUBIC, FRICTION, IMPACTS, DRIFT, TONAL, STEP]
