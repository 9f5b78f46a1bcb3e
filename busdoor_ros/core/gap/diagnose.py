"""Diagnose the sim-to-real gap of one recording: fit, measure on held-out blocks, rank, decide.

1. Baseline: the linear base-excited SDOF per leaf, fitted on the training blocks (or, with
   baseline='thesis', the thesis' forced SDOF of ch. 5: F = 25 N at 10.73 rad/s, no portal input,
   only its phase fitted).
2. Each candidate effect is fitted on the same training blocks (candidates.py).
3. Every model is SIMULATED over the whole recording driven by the measured portal acceleration
   (the simulator's own integrator, busdoor_ros.core.sim.respond) and its gap measured on the
   held-out blocks only (output error).
4. Decision by a cross-validated margin: a candidate is significant when it lowers the held-out
   gap by at least margin_rel of the baseline gap AND lowers the residual energy in all but at
   most one held-out block. Of the significant ones the lowest held-out gap wins, except that a
   candidate with fewer parameters within parsimony_rel of it is preferred. Otherwise `none`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from busdoor_ros.core.errors import ParameterError, RecordingError
from busdoor_ros.core.gap import metrics
from busdoor_ros.core.gap.candidates import (
    EFFECTS,
    MASS_KG,
    Fit,
    fit_baseline,
    fit_candidate,
    nonlinear_states,
)
from busdoor_ros.core.gap.prepare import PORTAL, GapData, prepare
from busdoor_ros.core.gap.split import BlockSplit, split_blocks
from busdoor_ros.core.quality import sensor_problems
from busdoor_ros.core.recording import Recording
from busdoor_ros.core.sim import LEAVES, respond

THESIS_F_N = 25.0  # ch. 5.2
THESIS_OMEGA_RAD_S = 10.73  # ch. 5.1
THESIS_LEAF = dict(m_kg=80.0, k_n_per_m=344531.52, c_ns_per_m=670.0)
BASELINES = ("base", "thesis")
NONLINEAR = ("cubic_stiffness", "coulomb_friction", "impacts")
COUPLING_GRID_REL = (0.05, 0.1, 0.2, 0.35, 0.5)  # k_c / k scanned by output error


@dataclass
class Settings:
    n_blocks: int = 8
    guard_s: float = 1.0
    margin_rel: float = 0.05
    parsimony_rel: float = 0.0
    band_hz: float = 1.0
    window_s: float = 2.0
    f_lo_hz: float = 3.0
    candidates: tuple[str, ...] = EFFECTS[1:]

    def validate(self) -> None:
        if not 0.0 <= self.margin_rel < 1.0:
            raise ParameterError(f"margin_rel must be in [0, 1), got {self.margin_rel}")
        bad = [c for c in self.candidates if c not in EFFECTS[1:]]
        if bad:
            raise ParameterError(f"unknown candidate effect(s) {bad}; choose from {EFFECTS[1:]}")


@dataclass
class Candidate:
    name: str
    fit: Fit
    gap: float
    block_energy: np.ndarray
    improvement_rel: float = 0.0
    block_wins: int = 0
    significant: bool = False

    def to_json(self) -> dict:
        return {
            "effect": self.name,
            "gap": self.gap,
            "improvement_rel": self.improvement_rel,
            "block_wins": self.block_wins,
            "significant": self.significant,
            "feasible": self.fit.feasible,
            "n_params": self.fit.n_params,
            "leaves": list(self.fit.leaves_on),
            "params": dict(self.fit.params),
        }


@dataclass
class Diagnosis:
    effect: str
    gap_before: float
    gap_after: float
    baseline: str
    gap_base: float  # the base-excited SDOF's held-out gap (= gap_before for baseline 'base')
    ranking: list[Candidate]
    where: list[dict]
    splits: dict[str, list[dict]]
    splits_after: dict[str, list[dict]]
    chosen: Fit
    base: Fit
    split: BlockSplit
    axes: dict[str, float]
    settings: Settings
    source: str = ""
    elapsed_s: float = 0.0
    thesis_phase_rad: float | None = None
    signals: dict = field(default_factory=dict, repr=False)  # for plots: residuals, predictions
    excluded: dict[str, str] = field(default_factory=dict)  # door sensor -> why it was left out

    @property
    def shrink(self) -> float:
        return self.gap_after / self.gap_before if self.gap_before > 0 else math.nan

    def to_json(self) -> dict:
        params = self.chosen.to_json()
        if self.baseline == "thesis":
            params["thesis"] = dict(THESIS_LEAF, f_n=THESIS_F_N, omega_rad_s=THESIS_OMEGA_RAD_S,
                                    phase_rad=self.thesis_phase_rad)
        return {
            "effect": self.effect,
            "gap_before": self.gap_before,
            "gap_after": self.gap_after,
            "shrink": self.shrink,
            "baseline": self.baseline,
            "gap_base": self.gap_base,
            "ranking": [c.to_json() for c in self.ranking],
            "where": self.where,
            "splits": self.splits,
            "params": params,
            "units": {"gap": "held-out residual energy / door y energy (0.5 Hz - Nyquist)",
                      "params": "SI, names carry units; mass assumed"},
            "held_out_s": [list(b) for b in self.split.held_out_s()],
            "train_s": [[i0 / self.split.fs_hz, i1 / self.split.fs_hz]
                        for i0, i1 in self.split.train],
            "unmodelled_axes": self.axes,
            "decision": {"rule": "cross-validated margin", "margin_rel": self.settings.margin_rel,
                         "min_block_wins": _min_wins(self.split),
                         "parsimony_rel": self.settings.parsimony_rel},
            "source": self.source,
            "excluded_sensors": self.excluded,
            "elapsed_s": self.elapsed_s,
        }


def exclude_bad_sensors(rec: Recording) -> tuple[Recording, dict[str, str]]:
    """Drop dead, stuck or spiking door sensors (named); refuse when the portal or every door
    is bad: a diagnosis of a dead sensor would be a perfect fit of nothing."""
    if PORTAL not in rec.sensors or rec.n_samples < 2 or rec.n_samples < int(15 * rec.fs_hz):
        return rec, {}  # prepare() refuses these with its own message
    problems = sensor_problems(rec)
    where = rec.source or "recording"
    if PORTAL in problems:
        raise RecordingError(f"{where}: sensor portal is {problems[PORTAL]}; the gap needs it")
    doors = [s for s in rec.sensors if s != PORTAL]
    good = [s for s in doors if s not in problems]
    if doors and not good:
        what = "; ".join(f"{s} is {problems[s]}" for s in doors)
        raise RecordingError(f"{where}: no usable door sensor: {what}")
    excluded = {s: problems[s] for s in doors if s in problems}
    if not excluded:
        return rec, {}
    accel = {s: v for s, v in rec.accel.items() if s not in excluded}
    return Recording(rec.time_s, accel, rec.units, rec.source, dict(rec.skipped_rows)), excluded


def _min_wins(split: BlockSplit) -> int:
    return max(1, len(split.held_out) - 1)


def predict(fit: Fit, data: GapData, split: BlockSplit, warm_s: float = 2.0) -> dict:
    """Door y accelerations the fitted model gives for the measured portal motion on each
    held-out block, simulated from rest warm_s before the block (the door forgets its initial
    state in ~0.25 s); NaN elsewhere."""
    warm = int(round(warm_s * data.fs_hz))
    out = {d: np.full(data.n_samples, np.nan) for d in data.doors}
    for i0, i1 in split.held_out:
        start = max(0, i0 - warm)
        resp = simulate_model(fit, data, start, i1)
        for d in data.doors:
            out[d][start:i1] = resp.accel_ms2[d]
    return out


def _refined_states(fit: Fit, data: GapData, split: BlockSplit, warm_s: float = 2.0):
    """nonlinear_states with the candidate's simulated z on the training blocks (+-1 s for the
    fit filter's memory): a strong nonlinearity changes even the quasi-static motion the
    baseline model supplied below the fit band."""
    warm = int(round(warm_s * data.fs_hz))
    pad = int(round(1.0 * data.fs_hz))
    z = {d: data.z_f[d] * 0.0 for d in data.doors}
    v = {d: data.z_f[d] * 0.0 for d in data.doors}
    for i0, i1 in split.train:
        start, stop = max(0, i0 - pad - warm), min(data.n_samples, i1 + pad)
        resp = simulate_model(fit, data, start, stop)
        for d in data.doors:
            z[d][start + warm:stop] = resp.z_m[d][warm:] if start + warm < stop else 0.0
            v[d][start + warm:stop] = resp.v_m_per_s[d][warm:] if start + warm < stop else 0.0
    if not all(np.all(np.isfinite(x)) for x in (*z.values(), *v.values())):
        return None  # the first fit diverges: keep it, the held-out simulation will judge
    return nonlinear_states(data, z, v)


def _train_output_error(fit: Fit, data: GapData, split: BlockSplit, warm_s: float = 2.0):
    """Residual energy of the simulated model on the training blocks (the held-out metric's
    twin on training data)."""
    warm = int(round(warm_s * data.fs_hz))
    total = 0.0
    for i0, i1 in split.train:
        start = max(0, i0 - warm)
        resp = simulate_model(fit, data, start, i1)
        for d in data.doors:
            e = data.accel_ms2[d][start:i1] - resp.accel_ms2[d]
            if not np.all(np.isfinite(e)):
                return np.inf
            total += float(np.sum(metrics.highpass(e, data.fs_hz, metrics.BAND_LO_HZ)[i0 - start:]
                                  ** 2))
    return total


def _coupled_by_output_error(data: GapData, split: BlockSplit, fit0: Fit) -> Fit:
    """Coupled leaves by output error on the training blocks over a k_c grid.

    Under narrow-band excitation (a bus floor's axle hop near f0) z_left - z_right is nearly a
    combination of each leaf's own z and z', so the equation-error fit cannot tell the coupling
    from per-leaf stiffness and damping (it even turns k_c negative). For each k_c on the grid the
    per-leaf k, c are refitted with the coupling force taken out, and the simulated training
    residual picks the best (the equation-error fit competes too, if feasible)."""
    train = split.mask("train")
    doors = data.doors
    k_m = float(np.mean([fit0.b_z[d] for d in doors])) if fit0.b_z else 1.0
    options = [fit0] if fit0.feasible else []
    for rel in COUPLING_GRID_REL:
        kc_m = rel * k_m
        b_z, b_zd = {}, {}
        for i, d in enumerate(doors):
            o = doors[1 - i]
            y = -data.a_f[d][train] - kc_m * (data.z_f[d] - data.z_f[o])[train]
            x = np.column_stack([data.z_f[d][train], data.zd_f[d][train]])
            (b_z[d], b_zd[d]), *_ = np.linalg.lstsq(x, y, rcond=None)
        options.append(Fit("coupled_leaf", tuple(doors), {d: float(v) for d, v in b_z.items()},
                           {d: float(v) for d, v in b_zd.items()},
                           {"k_c_n_per_m": MASS_KG * kc_m, "c_c_ns_per_m": 0.0},
                           fit0.n_params, True, math.nan))
    scored = [(_train_output_error(f, data, split), i, f) for i, f in enumerate(options)]
    return min(scored)[2]


def simulate_model(fit: Fit, data: GapData, i0: int = 0, i1: int | None = None):
    """The simulator's door integrator (respond) with the fitted leaves and effect; door names
    mapped onto the simulator's leaves. Returns the DoorResponse keyed by door name."""
    names = dict(zip(data.doors, LEAVES, strict=False))
    leaf_params = fit.leaf_params()
    sim_leaves = {names[d]: p for d, p in leaf_params.items()}
    for leaf in LEAVES:  # a single-door recording: the other leaf is a silent copy
        sim_leaves.setdefault(leaf, next(iter(sim_leaves.values())))
    effects = []
    for e in fit.sim_effects():
        effects.append(type(e)(e.name, dict(e.params), tuple(names[d] for d in e.leaves)))
    with np.errstate(all="ignore"):  # a diverging fitted law gives inf/NaN, judged by callers
        resp = respond(data.portal_ms2[i0:i1], data.fs_hz, sim_leaves, tuple(effects),
                       t0_s=i0 / data.fs_hz, duration_s=data.duration_s)
    for table in (resp.z_m, resp.v_m_per_s, resp.accel_ms2):
        for d in data.doors:
            table[d] = table.pop(names[d]) if d != names[d] else table[d]
    return resp


def thesis_prediction(data: GapData, split: BlockSplit) -> tuple[dict[str, np.ndarray], float]:
    """Thesis ch. 5 forced SDOF, steady state; its phase (not given) fitted on training blocks."""
    m, k, c = THESIS_LEAF["m_kg"], THESIS_LEAF["k_n_per_m"], THESIS_LEAF["c_ns_per_m"]
    w = THESIS_OMEGA_RAD_S
    amp = THESIS_F_N / m * w**2 / math.hypot(k / m - w**2, c / m * w)  # |z''|, m/s^2
    train = split.mask("train")
    t = data.t_s[train]
    s, co = np.sin(w * t), np.cos(w * t)
    y = sum(data.accel_ms2[d][train] for d in data.doors)
    phase = math.atan2(float(co @ y), float(s @ y))  # y ~ amp sin(w t + phase)
    pred = amp * np.sin(w * data.t_s + phase)
    return {d: pred for d in data.doors}, phase


def diagnose(rec: Recording, baseline: str = "base", settings: Settings | None = None) -> Diagnosis:
    started = time.perf_counter()
    settings = settings or Settings()
    settings.validate()
    if baseline not in BASELINES:
        raise ParameterError(f"baseline must be one of {BASELINES}, got {baseline!r}")
    rec, excluded = exclude_bad_sensors(rec)
    data = prepare(rec, settings.f_lo_hz)
    split = split_blocks(data.n_samples, data.fs_hz, settings.n_blocks, settings.guard_s)
    base = fit_baseline(data, split)
    base_sim = simulate_model(base, data)
    states = nonlinear_states(data, base_sim.z_m, base_sim.v_m_per_s)
    base_res = metrics.residual(data, base_sim.accel_ms2, split)
    base_gap = base_res.gap()
    base_blocks = base_res.block_energies(split)
    ranking = [Candidate("none", base, base_gap, base_blocks)]
    residuals = {"none": base_res}
    for name in settings.candidates:
        fit = fit_candidate(name, data, split, base, states)
        if fit.feasible and name in NONLINEAR:
            # once more with the states this candidate's own model gives on the training spans
            refined = _refined_states(fit, data, split)
            if refined is not None:
                fit = fit_candidate(name, data, split, base, refined)
        if name == "coupled_leaf" and len(data.doors) == 2:
            fit = _coupled_by_output_error(data, split, fit)
        pred = predict(fit, data, split) if fit.feasible else None
        if pred is not None and not all(np.all(np.isfinite(p[split.mask("held_out")]))
                                        for p in pred.values()):
            fit.feasible = False  # the fitted law diverges (e.g. softening): no model
        if fit.feasible:
            res = metrics.residual(data, pred, split)
            gap, blocks = res.gap(), res.block_energies(split)
            residuals[name] = res
        else:
            gap, blocks = base_gap, base_blocks
        cand = Candidate(name, fit, gap, blocks)
        cand.improvement_rel = 1.0 - gap / base_gap if base_gap > 0 else 0.0
        cand.block_wins = int(np.sum(blocks < base_blocks))
        cand.significant = bool(
            fit.feasible
            and cand.improvement_rel >= settings.margin_rel
            and cand.block_wins >= _min_wins(split)
        )
        ranking.append(cand)
    ranking.sort(key=lambda c: c.gap)
    chosen = _decide(ranking, settings)
    after_res = residuals[chosen.name]

    thesis_phase = None
    if baseline == "thesis":
        pred, thesis_phase = thesis_prediction(data, split)
        before_res = metrics.residual(data, pred, split)
    else:
        before_res = base_res
    gap_before = before_res.gap()
    parts = metrics.splits(data, before_res, split, settings.band_hz, settings.window_s)
    parts_after = metrics.splits(data, after_res, split, settings.band_hz, settings.window_s)
    diag = Diagnosis(
        effect=chosen.name,
        gap_before=gap_before,
        gap_after=chosen.gap,
        baseline=baseline,
        gap_base=base_gap,
        ranking=ranking,
        where=metrics.where(parts),
        splits=parts,
        splits_after=parts_after,
        chosen=chosen.fit,
        base=base,
        split=split,
        axes=metrics.unmodelled_axes(data, split),
        settings=settings,
        source=rec.source,
        thesis_phase_rad=thesis_phase,
        signals={"data": data, "before": before_res, "after": after_res, "base": base_res},
        excluded=excluded,
    )
    diag.elapsed_s = time.perf_counter() - started
    return diag


def _decide(ranking: list[Candidate], settings: Settings) -> Candidate:
    none = next(c for c in ranking if c.name == "none")
    sig = [c for c in ranking if c.significant]
    if not sig:
        return none
    best = min(sig, key=lambda c: c.gap)
    simpler = [c for c in sig if c.fit.n_params < best.fit.n_params
               and c.gap <= best.gap + settings.parsimony_rel * none.gap]
    return min(simpler, key=lambda c: (c.fit.n_params, c.gap)) if simpler else best


__all__ = ["Diagnosis", "Settings", "diagnose", "predict", "MASS_KG"]
