"""Fit and judge models on one recording: the baseline, each named effect, combinations.

`set_up(rec, settings)` prepares the recording once (a frozen `Problem`: the prepared data and
its block split), fits the baseline on the training blocks (a frozen `Baseline`) and opens the
`Memo` that fits of the same recording share; `single` and `combo` then fit and judge named
effects, each a plain function of those three:

- force effects add their registry regressors to the equation-error fit (fits.py); the
  nonlinear ones are refitted once on their own simulated states; coupled leaves by output
  error over a k_c grid (narrow-band excitation makes equation error confuse them with k, c);
- measurement effects are estimated from the training blocks (`EffectSpec.estimate`), then
  undone on the recording (`undo`: the baseline is refitted on what a correct sensor would
  have read) or applied to the prediction (`forward`: clipping); the leaves under a forward
  map are fitted by output error through it, and the readings it pins (`pinned`) are filled
  with that fit's prediction for the equation-error fits of force effects beside it;
- a combination keeps each member's estimate and variant from its single fit and refits the
  linear coefficients jointly.

Every model is SIMULATED over the whole record (simulate.py) driven by the measured portal; the
gap is measured on the held-out blocks only, against the raw recording's door energy
(candidate.score).
"""

from __future__ import annotations

import collections
import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from busdoor_ros.core.effects import REGISTRY, spec
from busdoor_ros.core.effects.force import MASS_KG
from busdoor_ros.core.gap import metrics
from busdoor_ros.core.gap.candidate import Candidate, infeasible, score
from busdoor_ros.core.gap.fits import (
    Fit,
    Term,
    fit_baseline,
    fit_joint,
    fit_single,
    nonlinear_states,
)
from busdoor_ros.core.gap.prepare import GapData, highpass, prepare
from busdoor_ros.core.gap.simulate import (
    WARM_S,
    ensemble,
    held_out_only,
    portal_spectrum,
    simulate_model,
    transmissibility,
    transmitted,
)
from busdoor_ros.core.gap.split import BlockSplit, split_blocks
from busdoor_ros.core.recording import Recording

# A force effect whose equation-error fit lowers the training residual by less than this share
# is not simulated (it cannot lower the held-out gap by the margin): it keeps the baseline's gap.
SCREEN_REL = 2e-3
# beside a clip its pinned readings are filled from the model itself (_refill): rounds until
# the training output error falls by less than REFILL_TOL_REL (a tone beside a clip: f_n 31 %,
# 8 % and 2 % low after 1, 3 and 10 rounds; EM of censored data converges linearly)
REFILL_ROUNDS = 10
REFILL_TOL_REL = 0.01
SIM_MEMO = 16  # whole-record responses kept (1.5 MB each: two doors, 120 s at 256 Hz)


@dataclass(frozen=True, eq=False)
class Problem:
    """One recording prepared for the gap, once: its sensors' arrays (m/s^2), the prepared
    y-axis data and the train / held-out blocks."""

    rec: Recording
    raw: dict[str, np.ndarray]
    data: GapData
    split: BlockSplit
    train: np.ndarray  # sample masks of split
    held: np.ndarray
    f_lo_hz: float
    base_prior: object = None  # set_up's base_prior, for the other fold's baseline too


@dataclass(frozen=True, eq=False)
class Baseline:
    """The linear SDOF per leaf fitted on the training blocks, its simulated response, the
    states the nonlinear regressors read, and its held-out judgement (`none`)."""

    fit: Fit
    sim: object  # DoorResponse
    states: dict
    none: Candidate


@dataclass(eq=False)
class Memo:
    """What fits of one recording share, owned by the caller: a second diagnosis of the same
    recording (the benchmark's with an effect withheld) passes it again. Every entry is a
    value computed once; none is changed after."""

    candidates: dict[tuple[str, ...], Candidate] = field(default_factory=dict)
    data: dict[tuple, GapData] = field(default_factory=dict)  # the recording under meas terms
    sims: collections.OrderedDict = field(default_factory=collections.OrderedDict)
    single_states: dict[str, dict] = field(default_factory=dict)  # force effect -> its states
    forward: dict[tuple, tuple] = field(default_factory=dict)  # forward baselines
    knob: dict[str, float] = field(default_factory=dict)  # effect -> its single fit's knob
    fold: tuple | None = None  # the other fold's (problem, baseline, memo): search.py
    refilled: dict[tuple, GapData] = field(default_factory=dict)  # combination -> _refill's data


def set_up(rec: Recording, settings, base_prior=None) -> tuple[Problem, Baseline, Memo]:
    """The recording prepared and split, the baseline fitted and judged. base_prior:
    diagnose.analyzer_prior, (Fit, GapData, train mask) -> Fit, where the baseline fit fails."""
    data = prepare(rec, settings.f_lo_hz)
    split = split_blocks(data.n_samples, data.fs_hz, settings.n_blocks, settings.guard_s)
    p = Problem(rec, {s: rec.accel_ms2(s) for s in rec.sensors}, data, split,
                split.mask("train"), split.mask("held_out"), settings.f_lo_hz, base_prior)
    return (p, *_baseline(p))


def other_fold(p: Problem) -> tuple[Problem, Baseline, Memo]:
    """The same recording with the blocks' roles swapped, the baseline fitted on the blocks
    held out before (the second fold of a two-fold cross-fit): what a model saves there is
    evidence on the other half of the record."""
    s = p.split
    split = split_blocks(s.n_samples, s.fs_hz, len(s.train) + len(s.held_out), s.guard_s,
                         held_out_parity=0)
    q = dataclasses.replace(p, split=split, train=split.mask("train"),
                            held=split.mask("held_out"))
    return (q, *_baseline(q))


def _baseline(p: Problem) -> tuple[Baseline, Memo]:
    memo = Memo()
    base = fit_baseline(p.data, p.train)
    if p.base_prior is not None:
        base = p.base_prior(base, p.data, p.train)
    b = baseline_of(p, memo, base)
    memo.candidates[()] = b.none  # its reference: every model's
    return b, memo


def baseline_of(p: Problem, memo: Memo, fit: Fit) -> Baseline:
    """A linear door's fit as a Baseline: simulated, its states, judged on the held-out blocks."""
    sim = simulated(memo, fit, p.data)
    return Baseline(fit, sim, nonlinear_states(p.data, sim.z_m, sim.v_m_per_s),
                    score((), fit, (), sim.accel_ms2, p.data, p.split))


class MeasurementContext:
    """What a measurement effect's `estimate` sees (training blocks only)."""

    def __init__(self, p: Problem, b: Baseline, memo: Memo, model_ms2: dict | None = None):
        self.p, self.b, self.memo = p, b, memo
        self.model_ms2 = model_ms2 or b.sim.accel_ms2  # the model's door y
        self.doors = p.data.doors
        self.fs_hz = p.data.fs_hz
        self.n_samples = p.data.n_samples

    def train_rss(self, name: str, params: dict) -> float:
        """The baseline's training residual on the data as `name`'s undo at params leaves it."""
        data = data_for(self.p, self.b, self.memo, (Term(name, self.doors, params),),
                        other_axes=False)
        return fit_baseline(data, self.p.train).train_rss

    def raw_y(self, door: str) -> np.ndarray:
        return self.p.raw[door][:, 1]

    def quantum_ms2(self, door: str) -> float:
        steps = np.diff(np.unique(self.raw_y(door)))
        return float(steps.min()) if steps.size else 0.0

    def train_output_residual(self, door: str) -> np.ndarray:
        r = self.p.data.accel_ms2[door] - self.model_ms2[door]
        return highpass(r, self.fs_hz, metrics.BAND_LO_HZ)[self.p.train]

    def train_other_axes(self, door: str) -> np.ndarray:
        a = self.p.raw[door]
        cols = [highpass(a[:, i] - a[:, i].mean(), self.fs_hz, metrics.BAND_LO_HZ) for i in (0, 2)]
        return np.column_stack(cols)[self.p.train]


# -- the recording under measurement terms
def data_for(p: Problem, b: Baseline, memo: Memo, meas: tuple[Term, ...],
             other_axes: bool = True, filled: bool = True) -> GapData:
    """The recording as correct sensors would have read it: `undo` applied and, filled,
    readings a sensor pinned (`pinned`, e.g. saturation) replaced by the forward baseline's
    prediction, so equation-error fits see no flat tops. Judged unfilled: the held-out
    gap is against what the sensor read."""
    undo = tuple(t for t in meas if spec(t.name).undo is not None)
    fill = tuple(t for t in meas if filled and spec(t.name).pinned)
    if not undo and not fill:
        return p.data
    key = (tuple((t.name, tuple(sorted(t.params.items()))) for t in (*undo, *fill)), other_axes)
    if key not in memo.data:
        arrays = _undone(p, undo)
        if fill:
            arrays = _filled(p, b, memo, arrays, undo, fill)
        rec = Recording(p.rec.time_s, arrays, "m/s^2", p.rec.source)
        memo.data[key] = prepare(rec, p.f_lo_hz, other_axes)
    return memo.data[key]


def _undone(p: Problem, undo: tuple[Term, ...]) -> dict[str, np.ndarray]:
    """The raw arrays with the measurement terms' `undo` applied."""
    arrays = p.raw
    for t in undo:
        arrays = spec(t.name).undo(arrays, t.params, p.data.fs_hz, p.data.doors)
    return arrays


def _filled(p: Problem, b: Baseline, memo: Memo, arrays: dict, undo, fill) -> dict:
    data = data_for(p, b, memo, undo, other_axes=False)
    fit, fill = _forward_baseline(p, memo, fit_baseline(data, p.train), data, fill)
    return _pinned_set(p, b, memo, arrays, fill, transmitted(data, fit))


def _refilled(p: Problem, b: Baseline, memo: Memo, fit: Fit, meas: tuple[Term, ...]) -> GapData:
    """The recording under `meas` with the pinned readings filled with `fit`'s own simulated
    door y instead of the linear forward baseline's (the next round of _refill)."""
    arrays = _undone(p, tuple(t for t in meas if spec(t.name).undo is not None))
    fill = tuple(t for t in meas if spec(t.name).pinned)
    pred = simulated(memo, fit, data_for(p, b, memo, meas)).accel_ms2
    rec = Recording(p.rec.time_s, _pinned_set(p, b, memo, arrays, fill, pred), "m/s^2",
                    p.rec.source)
    return prepare(rec, p.f_lo_hz)


def _pinned_set(p: Problem, b: Baseline, memo: Memo, arrays: dict, fill, pred: dict) -> dict:
    """arrays with each door's pinned y readings set to pred plus the reading's offset (not
    bounded by the reading, though a pinned reading says the truth is at or past the rail:
    bounded, the fill kept flat tops where the model stays inside, which smear the filtered
    signals, and a hardening beside a clip fitted 0.18 instead of 0.004)."""
    ctx = MeasurementContext(p, b, memo)
    out = {s: a.copy() for s, a in arrays.items()}
    for t in fill:
        for door, at in spec(t.name).pinned(ctx, t.params).items():
            offset = t.params.get(f"{door}_offset_ms2", float(np.mean(arrays[door][:, 1])))
            out[door][at, 1] = pred[door][at] + offset
    return out


def fit_data(p: Problem, b: Baseline, memo: Memo, cand: Candidate) -> GapData:
    """The data cand's force terms were fitted on: beside a clip its own fill of the pinned
    readings (_refill), else the recording under its measurement terms."""
    refilled = memo.refilled.get(cand.names)
    return data_for(p, b, memo, cand.meas) if refilled is None else refilled


# -- models
def single(p: Problem, b: Baseline, memo: Memo, name: str) -> Candidate:
    """Effect `name` alone, fitted on the training blocks and judged on the held-out ones."""
    key = (name,)
    if key in memo.candidates:
        return memo.candidates[key]
    s = spec(name)
    if s.kind == "measurement":
        params, ok = s.estimate(MeasurementContext(p, b, memo))
        term = Term(name, tuple(p.data.doors), params, bool(ok), len(params))
        cand = _measurement_model(p, b, memo, (term,), key)
    else:
        fit, states, screened = _force_fit(p, b, memo, name, p.data, b.fit, b.states,
                                           screen_rss=b.fit.train_rss)
        memo.single_states[name] = states
        if screened:
            cand = infeasible(key, b.none, fit, screened=True)
        else:
            cand = evaluate(p, b, memo, key, fit, (), p.data)
    memo.candidates[key] = cand
    return cand


def combo(p: Problem, b: Baseline, memo: Memo, names: tuple[str, ...]) -> Candidate:
    """names[:-1] a combination already judged (or one effect), names[-1] the one added: the
    added force effect's variants are searched again with the others fitted jointly (an
    effect masked by a stronger one is fitted wrongly alone); a nonlinear added effect uses
    the states of its own single fit (refitting on the combination's simulated states cost
    a third of a pair search). Measurement members were estimated against the baseline's
    residual, which the force members' effects contaminate: once the force terms are
    fitted they are estimated again against the combination's model and the force terms
    refitted (`_realign`)."""
    key = tuple(names)
    if key in memo.candidates:
        return memo.candidates[key]
    prev = combo(p, b, memo, key[:-1]) if len(key) > 2 else single(p, b, memo, key[0])
    new = single(p, b, memo, key[-1])
    s = spec(key[-1])
    meas = prev.meas + (new.meas if s.kind == "measurement" else ())
    if not (prev.feasible and (new.feasible or s.kind == "force")):
        cand = infeasible(key, b.none)
    elif s.kind == "measurement" and not prev.fit.terms:  # measurement members only
        cand = _measurement_combo(p, b, memo, key, prev, new)
    else:
        fit, screened = _combo_fit(p, b, memo, key, prev, meas)
        if screened:  # the added term gains nothing on training data
            cand = infeasible(key, b.none, screened=True)
        else:
            if meas:  # beside force terms, or a second measurement member
                fit, meas = _realign(p, b, memo, fit, meas)
                fit, refilled = _refill(p, b, memo, fit, meas)
                if refilled is not None:
                    memo.refilled[key] = refilled
            cand = evaluate(p, b, memo, key, fit, meas, data_for(p, b, memo, meas))
    memo.candidates[key] = cand
    if len(key) == 2 and not cand.feasible and prev.feasible and new.feasible:
        # the added member's variants are searched beside the first one's single choice; what
        # the first already covers in equation error can screen the second out or fit it
        # infeasible (a cubic spring beside stops): the other order may fit both
        other = combo(p, b, memo, key[::-1])
        if other.feasible:
            cand = memo.candidates[key] = dataclasses.replace(other, names=key)
    return cand


def evaluate(p: Problem, b: Baseline, memo: Memo, key, fit: Fit, meas: tuple[Term, ...],
             data: GapData) -> Candidate:
    """A fitted model simulated and scored on the held-out blocks (infeasible when a fit or
    term is, or its law diverges there)."""
    if not (fit.feasible and all(t.feasible for t in meas)):
        return infeasible(key, b.none)
    pred = predict(p, memo, fit, data, meas)
    if not all(np.all(np.isfinite(x[p.held])) for x in pred.values()):
        return infeasible(key, b.none)  # the fitted law diverges (e.g. softening)
    judge = data_for(p, b, memo, meas, filled=False)  # what the sensors read
    return score(key, fit, meas, pred, judge, p.split, ref=b.none.residual.ref)


def predict(p: Problem, memo: Memo, fit: Fit, data: GapData, meas: tuple[Term, ...] = ()) -> dict:
    """Door y the model gives for the (undone) portal, passed through the forward sensor maps,
    on each held-out block and the WARM_S before it; NaN elsewhere. A term whose parameters
    the training blocks leave open (`EffectSpec.ensemble`) is predicted as the mean response
    over them."""
    reads = [read(p, memo, f, data, meas) for f in ensemble(fit)]
    return held_out_only({d: np.mean([r[d] for r in reads], axis=0) for d in data.doors},
                         p.split, data.fs_hz)


def read(p: Problem, memo: Memo, fit: Fit, data: GapData, meas) -> dict:
    """Door y the sensors would read of the model's simulation over the record: the
    simulator's response through the forward sensor maps."""
    acc = dict(simulated(memo, fit, data).accel_ms2)
    offsets = {d: float(np.mean(p.raw[d][:, 1])) for d in data.doors}
    for t in meas:
        fwd = spec(t.name).forward
        if fwd is not None:
            acc = fwd(acc, t.params, offsets)
    return acc


def states_of(p: Problem, b: Baseline, memo: Memo, cand: Candidate):
    """(data, measured, simulated) of a judged model over the whole record, for the floor's
    residual analysis: the data its sensors' corrections make, and per door (z, z', door y)
    as measured (the model's below the fit band) and as the model gives them (its reading)."""
    data = data_for(p, b, memo, cand.meas)
    sim = simulated(memo, cand.fit, data)
    seen = read(p, memo, cand.fit, data, cand.meas)
    states = nonlinear_states(data, sim.z_m, sim.v_m_per_s)
    raw = data_for(p, b, memo, cand.meas, filled=False)
    return (data, {d: (*states[d], raw.accel_ms2[d]) for d in data.doors},
            {d: (sim.z_m[d], sim.v_m_per_s[d], seen[d]) for d in data.doors})


def simulated(memo: Memo, fit: Fit, data: GapData):
    """simulate_model, the last SIM_MEMO responses kept (read-only): an output-error scan's
    pick is simulated again by the held-out judge, a refit can land on the same law (12 of
    97 whole-record simulations saved on an impacts recording)."""
    key = (id(data), repr((sorted(fit.leaf_params().items()),
                           [(e.name, sorted(e.params.items()), e.leaves)
                            for e in fit.sim_effects()], fit.extra_force())))
    if key in memo.sims:
        memo.sims.move_to_end(key)
        return memo.sims[key][1]
    resp = simulate_model(fit, data)
    memo.sims[key] = (data, resp)  # data kept with it: its id names no other object
    if len(memo.sims) > SIM_MEMO:
        memo.sims.popitem(last=False)
    return resp


# -- how each kind of effect is fitted
def _force_fit(p: Problem, b: Baseline, memo: Memo, name, data, base, states, extra=(),
               fixed=(), meas=(), screen_rss=None, refine=True):
    """Force effect `name` fitted over its variants, with `extra` members refitted jointly
    and `fixed` ones kept: (fit, states, screened). Screened: its training fit gains less
    than SCREEN_REL over screen_rss (not simulated). Nonlinear: refitted on its own
    simulated states (refine). Coupled leaves: by output error over a k_c grid."""
    s = spec(name)
    mask = p.train
    coupling = s.coupling if len(data.doors) == 2 else None
    grid = coupling.grid_rel if coupling else None
    knobs = (memo.knob[name],) if name in memo.knob else None
    fit = fit_single(name, data, mask, base, states, extra, fixed, knobs)
    if grid and (extra or fixed) and (name,) in memo.candidates:
        grid = _near(grid, memo.candidates[(name,)], base)
    if grid:
        return _coupled_by_output_error(p, b, memo, fit, name, grid, data, base, states,
                                        extra, fixed, meas), states, False
    scan = s.output_error
    if scan and scan.beside_clip_only and not any(spec(t.name).pinned for t in meas):
        scan = None  # beside a clip the pinned samples hold the linear prediction
    beside_clip = scan is not None and scan.beside_clip_only
    if (screen_rss is not None and fit.train_rss > (1 - SCREEN_REL) * screen_rss
            and not beside_clip):
        return fit, states, True
    if s.knob_grid and knobs is None and fit.feasible and not (extra or fixed or meas):
        fit = _knob_by_output_error(p, b, memo, name, s.knob_grid, fit, data, base, states)
        knobs = (memo.knob[name],)
    if refine and fit.feasible and not all(spec(t.name).linear for t in fit.terms
                                           if t.name in REGISTRY):
        refined = _refined_states(memo, fit, data)
        if refined is not None:
            states = refined
            fit = fit_single(name, data, mask, base, refined, extra, fixed, knobs)
    if scan and fit.feasible:
        own = fit.term(name).params[scan.param]
        fit = _by_output_error(p, b, memo, fit, name, scan.param, scan.values(fit, data, own),
                               meas)
    return fit, states, False


def _knob_by_output_error(p, b, memo, name, grid, fit, data, base, states) -> Fit:
    """The single fit's knob (friction's v_eps) by the simulated training residual, each
    knob's equation-error fit competing; combinations keep it. The filtered states smooth
    a sharp law, and equation error preferred the smoother one (v_eps 0.5 for 0.2 mm/s)."""
    options = [fit_single(name, data, p.train, base, states, knobs=(k,)) for k in grid]
    best = min((f for f in options if f.feasible),
               key=lambda f: train_output_error(p, b, memo, f), default=fit)
    memo.knob[name] = best.term(name).variant.knob  # the equation-error fit is one of them
    return best


def _by_output_error(p, b, memo, fit: Fit, name: str, param: str, values, meas) -> Fit:
    """`param` of term `name` set to each of `values` (> 0) and then to the vertex of the
    parabola in log value through the best and its neighbours; the fitted value competes:
    the simulated training residual picks."""
    term = fit.term(name)

    def valued(v: float) -> Fit:
        return dataclasses.replace(fit, terms=tuple(
            dataclasses.replace(t, params={**t.params, param: v}) if t is term else t
            for t in fit.terms))

    def error(f: Fit) -> float:
        return train_output_error(p, b, memo, f, meas)

    own = term.params[param]
    values = sorted({float(v) for v in values if v > 0} | ({own} if own > 0 else set()))
    if not values:  # nothing to scan (a door that does not move)
        return fit
    errors = [error(valued(v)) for v in values]
    best = int(np.argmin(errors))
    if 0 < best < len(values) - 1 and all(np.isfinite(errors[best - 1:best + 2])):
        a, b_, _ = np.polyfit(np.log(values[best - 1:best + 2]), errors[best - 1:best + 2], 2)
        if a > 0:
            values.append(float(np.exp(-b_ / (2 * a))))
            errors.append(error(valued(values[-1])))
    if own <= 0:
        values.append(own)
        errors.append(error(fit))
    v = values[int(np.argmin(errors))]
    return fit if v == own else valued(v)


def _combo_fit(p: Problem, b: Baseline, memo: Memo, key, prev: Candidate,
               meas) -> tuple[Fit, bool]:
    s = spec(key[-1])
    # a force member joins on the data the others were fitted on (beside a clip their own
    # fill: on the linear one it was screened against a residual of other data)
    data = fit_data(p, b, memo, prev) if s.kind == "force" else data_for(p, b, memo, meas)
    mask = p.train
    base = fit_baseline(data, mask)
    force = prev.fit.terms
    fixed = tuple(t for t in force if t.variant is None)
    free = tuple(t for t in force if t.variant is not None)
    # a nonlinear member's regressors first on the states of its own single simulation (or,
    # under measurement corrections, the corrected baseline's), then refitted on the
    # combination's: a stiffness change or a clip beside a stop changes its penetrations
    nonlinear = [n for n in key if not spec(n).linear and n in memo.single_states]
    if not nonlinear:
        states = None
    elif data is p.data:
        states = memo.single_states[nonlinear[-1]]
    else:
        sim = simulated(memo, base, data)
        states = nonlinear_states(data, sim.z_m, sim.v_m_per_s)
    if s.kind != "force":
        fit = fit_joint(free, data, mask, base, states, fixed)
        refined = _refined_states(memo, fit, data) if nonlinear and fit.feasible else None
        return (fit_joint(free, data, mask, base, refined, fixed) if refined else fit), False
    fit, _, screened = _force_fit(p, b, memo, key[-1], data, base, states, free, fixed, meas,
                                  screen_rss=prev.fit.train_rss, refine=bool(nonlinear))
    return fit, screened


def _realign(p: Problem, b: Baseline, memo: Memo, fit: Fit, meas: tuple[Term, ...]):
    """Measurement terms re-estimated against this model's simulated door response and the
    force terms refitted on the data so corrected; kept when the training output error
    falls (training blocks only: the held-out blocks stay the judge)."""
    if not any(spec(t.name).against_model for t in meas):
        return fit, meas
    # as the sensors would read the model (a clip's rails on it): a tilt read against the
    # unclipped model took the clipped tops' misfit for the door's x / z
    model_ms2 = read(p, memo, fit, data_for(p, b, memo, meas), meas)
    ctx = MeasurementContext(p, b, memo, model_ms2)
    new_meas = []
    for t in meas:
        if spec(t.name).against_model:
            params, ok = spec(t.name).estimate(ctx)
            t = Term(t.name, t.leaves_on, params, bool(ok), len(params))
        new_meas.append(t)
    new_meas = tuple(new_meas)
    if not all(t.feasible for t in new_meas):
        return fit, meas
    new_fit = _force_refit(p, b, memo, fit, data_for(p, b, memo, new_meas), new_meas)
    if not new_fit.feasible:
        return fit, meas
    old_err = train_output_error(p, b, memo, fit, meas)
    new_err = train_output_error(p, b, memo, new_fit, new_meas)
    return (new_fit, new_meas) if new_err < old_err else (fit, meas)


def _refill(p: Problem, b: Baseline, memo: Memo, fit: Fit,
            meas: tuple[Term, ...]) -> tuple[Fit, GapData | None]:
    """Beside a term that pins readings (a clip) the force terms were fitted on the pinned
    samples filled with the LINEAR forward prediction, which pulls them towards the linear
    model (a tone beside a clip 11 % weak, and the pair lost to the tone alone). The pinned
    readings are missing data: filled with the model's own prediction and the force terms
    refitted, round after round while the training output error (against what the sensors
    read) falls by REFILL_TOL_REL at least: an expectation-maximisation of censored readings.
    Returns the fit and the data it was fitted on (None: not refilled), which a third member
    is fitted and screened on (fit_data)."""
    if not (fit.terms and any(spec(t.name).pinned for t in meas)):
        return fit, None
    err, data = train_output_error(p, b, memo, fit, meas), None
    for _ in range(REFILL_ROUNDS):
        filled = _refilled(p, b, memo, fit, meas)
        new = _force_refit(p, b, memo, fit, filled, meas)
        new_err = train_output_error(p, b, memo, new, meas) if new.feasible else np.inf
        if not new_err < err:
            break
        fit, err, gain, data = new, new_err, 1.0 - new_err / err, filled
        if gain < REFILL_TOL_REL:
            break
    return fit, data


def _force_refit(p: Problem, b: Baseline, memo: Memo, fit: Fit, data: GapData, meas) -> Fit:
    """fit's force terms fitted again on `data` (their variants kept, a lone member's searched
    again)."""
    base = fit_baseline(data, p.train)
    fixed = tuple(t for t in fit.terms if t.variant is None)
    free = tuple(t for t in fit.terms if t.variant is not None)
    if len(free) == 1 and not fixed:  # one force member: its variants searched again
        return _force_fit(p, b, memo, free[0].name, data, base, None, meas=meas)[0]
    return fit_joint(free, data, p.train, base, None, fixed)


def _measurement_combo(p: Problem, b: Baseline, memo: Memo, key, prev: Candidate,
                       new: Candidate) -> Candidate:
    """Measurement members only: the added one estimated again against what the sensors would
    read of the others' model (a tilt estimated against the baseline beside a clip took the
    clipped tops' misfit: 0.025 rad for 0.14), then all of them as one measurement model (a
    clip's forward baseline with them: fitted on the filled data alone the pair was worse than
    the clip, 1.29 against 0.48)."""
    added = []
    for t in new.meas:
        if spec(t.name).against_model:
            model_ms2 = read(p, memo, prev.fit, data_for(p, b, memo, prev.meas), prev.meas)
            params, ok = spec(t.name).estimate(MeasurementContext(p, b, memo, model_ms2))
            t = Term(t.name, t.leaves_on, params, bool(ok), len(params))
        added.append(t)
    return _measurement_model(p, b, memo, prev.meas + tuple(added), key)


def _measurement_model(p: Problem, b: Baseline, memo: Memo, meas, key) -> Candidate:
    """The baseline refitted on what correct sensors would have read (or, under a forward map
    that pins readings, by output error through it)."""
    if any(not t.feasible for t in meas):
        return infeasible(key, b.none)
    data = data_for(p, b, memo, meas)
    base = fit_baseline(data, p.train)
    if any(spec(t.name).pinned for t in meas):
        raw = data_for(p, b, memo, meas, filled=False)
        base, meas = _forward_baseline(p, memo, fit_baseline(raw, p.train), raw, meas)
    return evaluate(p, b, memo, key, base, meas, data)


def _forward_baseline(p: Problem, memo: Memo, base: Fit, data: GapData,
                      meas) -> tuple[Fit, tuple[Term, ...]]:
    """Per leaf k/m, c/m and the reading's offset by output error through the forward sensor
    maps (equation error cannot: a saturated reading corrupts every filtered signal near it):
    the door y the transmissibility (c s + k) / (m s^2 + c s + k) makes of the measured portal
    (FFT), plus the offset (a tilted sensor reads gravity; under a clip the mean is not the
    offset), mapped, against the reading on the training samples; a grid over f0 and zeta,
    then least squares. The forward terms come back with the offsets (`<door>_offset_ms2`)."""
    n, fs = data.n_samples, data.fs_hz
    key = ("forward", id(data), tuple((t.name, tuple(sorted(t.params.items()))) for t in meas))
    if key in memo.forward:
        return memo.forward[key]
    portal, s_j = portal_spectrum(data)
    means = {d: float(np.mean(p.raw[d][:, 1])) for d in data.doors}
    train = p.train
    b_z, b_zd, offsets = dict(base.b_z), dict(base.b_zd), {}
    for d in data.doors:
        def residual(x, d=d):
            out = {d: transmissibility(portal, s_j, *np.exp(x[:2]), n)}
            for t in meas:
                fwd = spec(t.name).forward
                if fwd is not None:
                    out = fwd(out, {**t.params, f"{d}_offset_ms2": x[2]}, means)
            return (out[d] - data.accel_ms2[d])[train]

        grid = [(w * w, 2 * zeta * w) for w in 2 * np.pi * np.geomspace(2.0, 0.3 * fs, 40)
                for zeta in (0.03, 0.07, 0.15)]
        if b_z[d] > 0 and b_zd[d] > 0:
            grid.append((b_z[d], b_zd[d]))
        start = min(grid, key=lambda bb: float(np.sum(residual([*np.log(bb), means[d]]) ** 2)))
        sol = least_squares(residual, [*np.log(start), means[d]], method="lm", max_nfev=300)
        b_z[d], b_zd[d] = (float(v) for v in np.exp(sol.x[:2]))
        offsets[f"{d}_offset_ms2"] = float(sol.x[2])
    meas = tuple(Term(t.name, t.leaves_on, {**t.params, **offsets}, t.feasible, t.n_params)
                 if spec(t.name).forward is not None else t for t in meas)
    memo.forward[key] = Fit(b_z, b_zd, (), float("nan")), meas
    return memo.forward[key]


def _refined_states(memo: Memo, fit: Fit, data: GapData):
    """nonlinear_states with the candidate's simulated z, v: a strong nonlinearity changes even
    the quasi-static motion."""
    resp = simulated(memo, fit, data)
    if not all(np.all(np.isfinite(x)) for x in (*resp.z_m.values(), *resp.v_m_per_s.values())):
        return None  # the first fit diverges: keep it, the held-out simulation will judge
    return nonlinear_states(data, resp.z_m, resp.v_m_per_s)


def train_output_error(p: Problem, b: Baseline, memo: Memo, fit: Fit, meas=()) -> float:
    """Simulated training residual energy (0.5 Hz high-passed over each block and the WARM_S
    before it) through the forward maps, against what the sensors read."""
    data = data_for(p, b, memo, meas)
    judge = data_for(p, b, memo, meas, filled=False)
    warm = int(round(WARM_S * data.fs_hz))
    acc = read(p, memo, fit, data, meas)
    total = 0.0
    for i0, i1 in p.split.train:
        start = max(0, i0 - warm)
        for d in data.doors:
            e = judge.accel_ms2[d][start:i1] - acc[d][start:i1]
            if not np.all(np.isfinite(e)):
                return np.inf
            hp = metrics.highpass(e, data.fs_hz, metrics.BAND_LO_HZ)[i0 - start:]
            total += float(np.sum(hp**2))
    return total


def _coupled_by_output_error(p, b, memo, fit0: Fit, name: str, grid_rel, data, base, states,
                             extra=(), fixed=(), meas=()) -> Fit:
    """Coupled leaves by output error on the training blocks over a k_c / k grid: for each k_c
    the per-leaf k, c (and the `extra` members) are refitted with the coupling force taken
    out; the simulated training residual picks (the equation-error fit competes too, if
    feasible)."""
    doors = data.doors
    k_m = max(float(np.mean([base.b_z[d] for d in doors])), 0.0)  # k / m
    options = [fit0] if fit0.feasible else []
    for rel in grid_rel:
        params = spec(name).coupling.params(MASS_KG * rel * k_m)
        term = Term(name, tuple(doors), params, True, len(params), None)
        options.append(fit_joint(extra, data, p.train, base, states, (*fixed, term)))
    scored = [(train_output_error(p, b, memo, f, meas), i, f) for i, f in enumerate(options)
              if f.feasible]
    return min(scored)[2] if scored else fit0


def _near(grid_rel, single_cand: Candidate, base: Fit) -> tuple[float, ...]:
    """A combination's coupling grid: the points within a factor 2 of the single's choice (each
    point is a simulation; beside a nonlinear member, six of them were a third of the search),
    else the nearest one; the whole grid when the single has no coupling."""
    term = single_cand.fit.term(single_cand.names[0]) if single_cand.feasible else None
    k_m = float(np.mean(list(base.b_z.values())))
    if term is None or not term.params or k_m <= 0:
        return tuple(grid_rel)
    rel = term.params["k_c_n_per_m"] / (MASS_KG * k_m)
    near = tuple(g for g in grid_rel if rel / 2 <= g <= 2 * rel)
    return near or (min(grid_rel, key=lambda g: abs(math.log(g / max(rel, 1e-9)))),)
