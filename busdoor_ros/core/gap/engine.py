"""Fit and judge models on one recording: the baseline, each named effect, combinations.

`Engine(rec, settings)` prepares the recording once, fits the baseline on the training blocks
and then, on demand and cached, any named effect or combination of them:

- force effects add their registry regressors to the equation-error fit (candidates.py); the
  nonlinear ones are refitted once on their own simulated states; coupled leaves by output
  error over a k_c grid (narrow-band excitation makes equation error confuse them with k, c);
- measurement effects are estimated from the training blocks (`EffectSpec.estimate`), then
  undone on the recording (`undo`: the baseline is refitted on what a correct sensor would
  have read) or applied to the prediction (`forward`: clipping); the leaves under a forward
  map are fitted by output error through it, and the readings it pins (`pinned`) are filled
  with that fit's prediction for the equation-error fits of force effects beside it;
- a combination keeps each member's estimate and variant from its single fit and refits the
  linear coefficients jointly.

Every model is SIMULATED over the whole record (busdoor_ros.core.sim.respond, from rest at its
start) driven by the measured portal; the gap is measured on the held-out blocks only, against
the raw recording's door energy.
"""

from __future__ import annotations

import collections
import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.fft import irfft, next_fast_len, rfft
from scipy.optimize import least_squares

from busdoor_ros.core.effects import REGISTRY, spec
from busdoor_ros.core.effects.force import MASS_KG
from busdoor_ros.core.gap import metrics
from busdoor_ros.core.gap.candidates import (
    Fit,
    Term,
    fit_baseline,
    fit_joint,
    fit_single,
    nonlinear_states,
)
from busdoor_ros.core.gap.prepare import GapData, highpass, prepare
from busdoor_ros.core.gap.split import split_blocks
from busdoor_ros.core.recording import Recording
from busdoor_ros.core.sim import LEAVES, respond

WARM_S = 2.0
# A force effect whose equation-error fit lowers the training residual by less than this share
# is not simulated (it cannot lower the held-out gap by the margin): it keeps the baseline's gap.
SCREEN_REL = 2e-3
SIM_MEMO = 16  # whole-record responses kept (1.5 MB each: two doors, 120 s at 256 Hz)


@dataclass
class Candidate:
    """A model judged on the held-out blocks."""

    names: tuple[str, ...]
    fit: Fit
    meas: tuple[Term, ...]
    gap: float
    block_energy: np.ndarray
    residual: metrics.Residual | None = None
    improvement_rel: float = 0.0  # of the gap above the floor (baseline - floor)
    block_wins: int = 0
    block_losses: int = 0
    significant: bool = False
    feasible: bool = True
    screened: bool = False  # not simulated: its training fit gained less than SCREEN_REL
    gap_diff: float = math.nan  # the leaves' difference mode (metrics), NaN with one leaf
    diff_block_energy: np.ndarray | None = None
    improvement_diff_rel: float = 0.0  # of the difference mode's gap above its floor

    @classmethod
    def judged(cls, key, fit: Fit, meas, res: metrics.Residual, split) -> Candidate:
        return cls(tuple(key), fit, tuple(meas), res.gap(), res.block_energies(split), res,
                   gap_diff=res.diff_gap(), diff_block_energy=res.diff_block_energies(split))

    @property
    def name(self) -> str:
        return "+".join(self.names) if self.names else "none"

    @property
    def terms(self) -> tuple[Term, ...]:
        order = {n: i for i, n in enumerate(self.names)}
        return tuple(sorted((*self.fit.terms, *self.meas), key=lambda t: order.get(t.name, 99)))

    @property
    def n_params(self) -> int:
        return self.fit.n_params + sum(t.n_params for t in self.meas)

    def to_json(self) -> dict:
        return {
            "effect": self.name,
            "effects": list(self.names),
            "gap": self.gap,
            "gap_diff": self.gap_diff,
            "improvement_rel": self.improvement_rel,
            "improvement_diff_rel": self.improvement_diff_rel,
            "block_wins": self.block_wins,
            "block_losses": self.block_losses,
            "significant": self.significant,
            "feasible": self.feasible,
            "screened": self.screened,
            "n_params": self.n_params,
            "leaves": sorted({leaf for t in self.terms for leaf in t.leaves_on}),
            "params": {k: v for t in self.terms for k, v in t.params.items()},
        }


class MeasurementContext:
    """What a measurement effect's `estimate` sees (training blocks only)."""

    def __init__(self, engine: Engine, model_ms2: dict | None = None):
        self.e = engine
        self.model_ms2 = model_ms2 or engine.base_sim.accel_ms2  # the model's door y
        self.doors = engine.data.doors
        self.fs_hz = engine.data.fs_hz
        self.n_samples = engine.data.n_samples

    def train_rss(self, name: str, params: dict) -> float:
        """The baseline's training residual on the data as `name`'s undo at params leaves it."""
        data = self.e.data_for((Term(name, self.doors, params),), other_axes=False)
        return fit_baseline(data, self.e.train).train_rss

    def raw_y(self, door: str) -> np.ndarray:
        return self.e.raw[door][:, 1]

    def quantum_ms2(self, door: str) -> float:
        steps = np.diff(np.unique(self.raw_y(door)))
        return float(steps.min()) if steps.size else 0.0

    def train_output_residual(self, door: str) -> np.ndarray:
        r = self.e.data.accel_ms2[door] - self.model_ms2[door]
        return highpass(r, self.fs_hz, metrics.BAND_LO_HZ)[self.e.train]

    def train_other_axes(self, door: str) -> np.ndarray:
        a = self.e.raw[door]
        cols = [highpass(a[:, i] - a[:, i].mean(), self.fs_hz, metrics.BAND_LO_HZ) for i in (0, 2)]
        return np.column_stack(cols)[self.e.train]


class Engine:
    def __init__(self, rec: Recording, settings, base_prior=None):
        self.settings = settings
        self.rec = rec
        self._sims: collections.OrderedDict = collections.OrderedDict()  # see _simulated
        self.raw = {s: rec.accel_ms2(s) for s in rec.sensors}
        self.data = prepare(rec, settings.f_lo_hz)
        self.split = split_blocks(self.data.n_samples, self.data.fs_hz, settings.n_blocks,
                                  settings.guard_s)
        self.train = self.split.mask("train")
        self.held = self.split.mask("held_out")
        self.base = fit_baseline(self.data, self.train)
        if base_prior is not None:  # diagnose.analyzer_prior: where the fit above failed
            self.base = base_prior(self.base, self.data, self.train)
        self.base_sim = self._simulated(self.base, self.data)
        self.states = nonlinear_states(self.data, self.base_sim.z_m, self.base_sim.v_m_per_s)
        self.base_res = metrics.residual(self.data, self.base_sim.accel_ms2, self.split)
        none = Candidate.judged((), self.base, (), self.base_res, self.split)
        self.cache: dict[tuple[str, ...], Candidate] = {(): none}
        self._data: dict[tuple, GapData] = {}
        self._single_states: dict[str, dict] = {}
        self._forward: dict[tuple, Fit] = {}
        self._knob: dict[str, float] = {}  # effect -> the knob its single fit chose

    @property
    def none(self) -> Candidate:
        return self.cache[()]

    # -- data under measurement terms
    def data_for(self, meas: tuple[Term, ...], other_axes: bool = True,
                 filled: bool = True) -> GapData:
        """The recording as correct sensors would have read it: `undo` applied and, filled,
        readings a sensor pinned (`pinned`, e.g. saturation) replaced by the forward baseline's
        prediction, so equation-error fits see no flat tops. Judged unfilled: the held-out
        gap is against what the sensor read."""
        undo = tuple(t for t in meas if spec(t.name).undo is not None)
        fill = tuple(t for t in meas if filled and spec(t.name).pinned)
        if not undo and not fill:
            return self.data
        key = (tuple((t.name, tuple(sorted(t.params.items()))) for t in (*undo, *fill)),
               other_axes)
        if key not in self._data:
            arrays = self.raw
            for t in undo:
                arrays = spec(t.name).undo(arrays, t.params, self.data.fs_hz, self.data.doors)
            if fill:
                arrays = self._filled(arrays, undo, fill)
            rec = Recording(self.rec.time_s, arrays, "m/s^2", self.rec.source)
            self._data[key] = prepare(rec, self.settings.f_lo_hz, other_axes)
        return self._data[key]

    def _filled(self, arrays: dict, undo, fill) -> dict:
        data = self.data_for(undo, other_axes=False)
        fit, fill = self._forward_baseline(fit_baseline(data, self.train), data, fill)
        pred = _transmitted(data, fit)
        ctx = MeasurementContext(self)
        out = {s: a.copy() for s, a in arrays.items()}
        for t in fill:
            for door, at in spec(t.name).pinned(ctx, t.params).items():
                offset = t.params.get(f"{door}_offset_ms2", float(np.mean(arrays[door][:, 1])))
                out[door][at, 1] = pred[door][at] + offset
        return out

    # -- models
    def single(self, name: str) -> Candidate:
        key = (name,)
        if key in self.cache:
            return self.cache[key]
        s = spec(name)
        if s.kind == "measurement":
            params, ok = s.estimate(MeasurementContext(self))
            term = Term(name, tuple(self.data.doors), params, bool(ok), len(params))
            cand = self._measurement_model((term,), key)
        else:
            fit, states, screened = self._force_fit(name, self.data, self.train, self.base,
                                                    self.states, screen_rss=self.base.train_rss)
            self._single_states[name] = states
            if screened:
                cand = self._infeasible(key)
                cand.fit, cand.feasible, cand.screened = fit, fit.feasible, True
            else:
                cand = self.evaluate(key, fit, (), self.data)
        self.cache[key] = cand
        return cand

    def _force_fit(self, name, data, mask, base, states, extra=(), fixed=(), meas=(),
                   screen_rss=None, refine=True):
        """Force effect `name` fitted over its variants, with `extra` members refitted jointly
        and `fixed` ones kept: (fit, states, screened). Screened: its training fit gains less
        than SCREEN_REL over screen_rss (not simulated). Nonlinear: refitted on its own
        simulated states (refine). Coupled leaves: by output error over a k_c grid."""
        s = spec(name)
        coupling = s.coupling if len(data.doors) == 2 else None
        grid = coupling.grid_rel if coupling else None
        knobs = (self._knob[name],) if name in self._knob else None
        fit = fit_single(name, data, mask, base, states, extra, fixed, knobs)
        if grid and (extra or fixed) and (name,) in self.cache:
            grid = _near(grid, self.cache[(name,)], base)
        if grid:
            return self._coupled_by_output_error(fit, name, grid, data, mask, base, states,
                                                 extra, fixed, meas), states, False
        scan = s.output_error
        if scan and scan.beside_clip_only and not any(spec(t.name).pinned for t in meas):
            scan = None  # beside a clip the pinned samples hold the linear prediction
        beside_clip = scan is not None and scan.beside_clip_only
        if (screen_rss is not None and fit.train_rss > (1 - SCREEN_REL) * screen_rss
                and not beside_clip):
            return fit, states, True
        if s.knob_grid and knobs is None and fit.feasible and not (extra or fixed or meas):
            fit = self._knob_by_output_error(name, s.knob_grid, fit, data, mask, base, states)
            knobs = (self._knob[name],)
        if refine and fit.feasible and not all(spec(t.name).linear for t in fit.terms
                                               if t.name in REGISTRY):
            refined = self._refined_states(fit, data)
            if refined is not None:
                states = refined
                fit = fit_single(name, data, mask, base, refined, extra, fixed, knobs)
        if scan and fit.feasible:
            own = fit.term(name).params[scan.param]
            fit = self._by_output_error(fit, name, scan.param, scan.values(fit, data, own), meas)
        return fit, states, False

    def _knob_by_output_error(self, name, grid, fit, data, mask, base, states) -> Fit:
        """The single fit's knob (friction's v_eps) by the simulated training residual, each
        knob's equation-error fit competing; combinations keep it. The filtered states smooth
        a sharp law, and equation error preferred the smoother one (v_eps 0.5 for 0.2 mm/s)."""
        options = [fit_single(name, data, mask, base, states, knobs=(k,)) for k in grid]
        best = min((f for f in options if f.feasible), key=self._train_output_error,
                   default=fit)  # the equation-error fit is one of them
        self._knob[name] = best.term(name).variant.knob
        return best

    def _by_output_error(self, fit: Fit, name: str, param: str, values, meas) -> Fit:
        """`param` of term `name` set to each of `values` (> 0) and then to the vertex of the
        parabola in log value through the best and its neighbours; the fitted value competes:
        the simulated training residual picks."""
        term = fit.term(name)

        def valued(v: float) -> Fit:
            return dataclasses.replace(fit, terms=tuple(
                dataclasses.replace(t, params={**t.params, param: v}) if t is term else t
                for t in fit.terms))

        own = term.params[param]
        values = sorted({float(v) for v in values if v > 0} | ({own} if own > 0 else set()))
        if not values:  # nothing to scan (a door that does not move)
            return fit
        errors = [self._train_output_error(valued(v), meas) for v in values]
        best = int(np.argmin(errors))
        if 0 < best < len(values) - 1 and all(np.isfinite(errors[best - 1:best + 2])):
            a, b, _ = np.polyfit(np.log(values[best - 1:best + 2]), errors[best - 1:best + 2], 2)
            if a > 0:
                values.append(float(np.exp(-b / (2 * a))))
                errors.append(self._train_output_error(valued(values[-1]), meas))
        if own <= 0:
            values.append(own)
            errors.append(self._train_output_error(fit, meas))
        v = values[int(np.argmin(errors))]
        return fit if v == own else valued(v)

    def combo(self, names: tuple[str, ...]) -> Candidate:
        """names[:-1] a combination already judged (or one effect), names[-1] the one added: the
        added force effect's variants are searched again with the others fitted jointly (an
        effect masked by a stronger one is fitted wrongly alone); a nonlinear added effect uses
        the states of its own single fit (refitting on the combination's simulated states cost
        a third of a pair search). Measurement members were estimated against the baseline's
        residual, which the force members' effects contaminate: once the force terms are
        fitted they are estimated again against the combination's model and the force terms
        refitted (`_realign`)."""
        key = tuple(names)
        if key in self.cache:
            return self.cache[key]
        prev = self.combo(key[:-1]) if len(key) > 2 else self.single(key[0])
        new = self.single(key[-1])
        s = spec(key[-1])
        meas = prev.meas + (new.meas if s.kind == "measurement" else ())
        if not (prev.feasible and (new.feasible or s.kind == "force")):
            cand = self._infeasible(key)
        else:
            fit, screened = self._combo_fit(key, prev, meas)
            if screened:
                cand = self._infeasible(key)  # the added term gains nothing on training data
                cand.screened = True
            else:
                if meas and fit.terms:
                    fit, meas = self._realign(key, fit, meas)
                cand = self.evaluate(key, fit, meas, self.data_for(meas))
        self.cache[key] = cand
        if len(key) == 2 and not cand.feasible and prev.feasible and new.feasible:
            # the added member's variants are searched beside the first one's single choice;
            # what the first already covers in equation error can screen the second out or fit
            # it infeasible (a cubic spring beside stops): the other order may fit both
            other = self.combo(key[::-1])
            if other.feasible:
                cand = self.cache[key] = dataclasses.replace(other, names=key)
        return cand

    def _combo_fit(self, key, prev: Candidate, meas) -> tuple[Fit, bool]:
        s = spec(key[-1])
        data, mask = self.data_for(meas), self.train
        base = fit_baseline(data, mask)
        force = prev.fit.terms
        fixed = tuple(t for t in force if t.variant is None)
        free = tuple(t for t in force if t.variant is not None)
        # a nonlinear member's regressors first on the states of its own single simulation
        # (or, under measurement corrections, the corrected baseline's), then refitted on the
        # combination's: a stiffness change or a clip beside a stop changes its penetrations
        nonlinear = [n for n in key if not spec(n).linear and n in self._single_states]
        if not nonlinear:
            states = None
        elif data is self.data:
            states = self._single_states[nonlinear[-1]]
        else:
            sim = self._simulated(base, data)
            states = nonlinear_states(data, sim.z_m, sim.v_m_per_s)
        if s.kind != "force":
            fit = fit_joint(free, data, mask, base, states, fixed)
            refined = self._refined_states(fit, data) if nonlinear and fit.feasible else None
            return (fit_joint(free, data, mask, base, refined, fixed) if refined else fit), False
        fit, _, screened = self._force_fit(key[-1], data, mask, base, states, free, fixed, meas,
                                           screen_rss=prev.fit.train_rss,
                                           refine=bool(nonlinear))
        return fit, screened

    def _realign(self, key, fit: Fit, meas: tuple[Term, ...]):
        """Measurement terms re-estimated against this model's simulated door response and the
        force terms refitted on the data so corrected; kept when the training output error
        falls (training blocks only: the held-out blocks stay the judge)."""
        if not any(spec(t.name).against_model for t in meas):
            return fit, meas
        ctx = MeasurementContext(self, self._simulated(fit, self.data_for(meas)).accel_ms2)
        new_meas = []
        for t in meas:
            if spec(t.name).against_model:
                params, ok = spec(t.name).estimate(ctx)
                t = Term(t.name, t.leaves_on, params, bool(ok), len(params))
            new_meas.append(t)
        new_meas = tuple(new_meas)
        if not all(t.feasible for t in new_meas):
            return fit, meas
        data, mask = self.data_for(new_meas), self.train
        base = fit_baseline(data, mask)
        fixed = tuple(t for t in fit.terms if t.variant is None)
        free = tuple(t for t in fit.terms if t.variant is not None)
        if len(free) == 1 and not fixed:  # one force member: its variants searched again
            new_fit = self._force_fit(free[0].name, data, mask, base, None, meas=new_meas)[0]
        else:
            new_fit = fit_joint(free, data, mask, base, None, fixed)
        if not new_fit.feasible:
            return fit, meas
        old_err = self._train_output_error(fit, meas)
        new_err = self._train_output_error(new_fit, new_meas)
        return (new_fit, new_meas) if new_err < old_err else (fit, meas)

    def _measurement_model(self, meas, key) -> Candidate:
        """The baseline refitted on what correct sensors would have read (or, under a forward
        map that pins readings, by output error through it)."""
        if any(not t.feasible for t in meas):
            return self._infeasible(key)
        data = self.data_for(meas)
        base = fit_baseline(data, self.train)
        if any(spec(t.name).pinned for t in meas):
            raw = self.data_for(meas, filled=False)
            base, meas = self._forward_baseline(fit_baseline(raw, self.train), raw, meas)
        return self.evaluate(key, base, meas, data)

    def _forward_baseline(self, base: Fit, data: GapData, meas) -> tuple[Fit, tuple[Term, ...]]:
        """Per leaf k/m, c/m and the reading's offset by output error through the forward
        sensor maps (equation error cannot: a saturated reading corrupts every filtered signal
        near it): the door y the transmissibility (c s + k) / (m s^2 + c s + k) makes of the
        measured portal (FFT), plus the offset (a tilted sensor reads gravity; under a clip the
        mean is not the offset), mapped, against the reading on the training samples; a grid
        over f0 and zeta, then least squares. The forward terms come back with the offsets
        (`<door>_offset_ms2`)."""
        n, fs = data.n_samples, data.fs_hz
        key = ("forward", id(data), tuple((t.name, tuple(sorted(t.params.items())))
                                          for t in meas))
        if key in self._forward:
            return self._forward[key]
        portal, s_j = _portal_spectrum(data)
        means = {d: float(np.mean(self.raw[d][:, 1])) for d in data.doors}
        train = self.train
        b_z, b_zd, offsets = dict(base.b_z), dict(base.b_zd), {}
        for d in data.doors:
            def residual(x, d=d):
                out = {d: _transmissibility(portal, s_j, *np.exp(x[:2]), n)}
                for t in meas:
                    fwd = spec(t.name).forward
                    if fwd is not None:
                        out = fwd(out, {**t.params, f"{d}_offset_ms2": x[2]}, means)
                return (out[d] - data.accel_ms2[d])[train]

            grid = [(w * w, 2 * zeta * w) for w in 2 * np.pi * np.geomspace(2.0, 0.3 * fs, 40)
                    for zeta in (0.03, 0.07, 0.15)]
            if b_z[d] > 0 and b_zd[d] > 0:
                grid.append((b_z[d], b_zd[d]))
            start = min(grid, key=lambda b: float(np.sum(residual([*np.log(b), means[d]]) ** 2)))
            sol = least_squares(residual, [*np.log(start), means[d]], method="lm", max_nfev=300)
            b_z[d], b_zd[d] = (float(v) for v in np.exp(sol.x[:2]))
            offsets[f"{d}_offset_ms2"] = float(sol.x[2])
        meas = tuple(Term(t.name, t.leaves_on, {**t.params, **offsets}, t.feasible, t.n_params)
                     if spec(t.name).forward is not None else t for t in meas)
        self._forward[key] = Fit(b_z, b_zd, (), float("nan")), meas
        return self._forward[key]

    def _infeasible(self, key) -> Candidate:
        none = self.none
        return Candidate(tuple(key), none.fit, (), none.gap, none.block_energy, None,
                         feasible=False, gap_diff=none.gap_diff,
                         diff_block_energy=none.diff_block_energy)

    def evaluate(self, key, fit: Fit, meas: tuple[Term, ...], data: GapData) -> Candidate:
        if not (fit.feasible and all(t.feasible for t in meas)):
            return self._infeasible(key)
        pred = self.predict(fit, data, meas)
        if not all(np.all(np.isfinite(p[self.held])) for p in pred.values()):
            return self._infeasible(key)  # the fitted law diverges (e.g. softening)
        # the raw door energy: one denominator for every model
        judge = self.data_for(meas, filled=False)  # what the sensors read
        res = metrics.residual(judge, pred, self.split, ref=self.base_res.ref)
        return Candidate.judged(key, fit, meas, res, self.split)

    def predict(self, fit: Fit, data: GapData, meas: tuple[Term, ...] = ()) -> dict:
        """Door y the model gives for the (undone) portal, passed through the forward sensor
        maps, on each held-out block and the WARM_S before it (the span its residual is
        filtered over); NaN elsewhere. Simulated over the whole record: the portal is input,
        not held-out data, and a door with stops does not forget where it was within seconds
        (from rest 2 s before a block, the true impact model itself left a gap of 0.45). A
        term whose parameters the training blocks leave open (`EffectSpec.ensemble`) is
        predicted as the mean response over them."""
        reads = [self._read(f, data, meas) for f in _ensemble(fit)]
        return held_out_only({d: np.mean([r[d] for r in reads], axis=0) for d in data.doors},
                             self.split, data.fs_hz)

    def _read(self, fit: Fit, data: GapData, meas) -> dict:
        """Door y the sensors would read of the model's simulation over the record: the
        simulator's response through the forward sensor maps."""
        acc = dict(self._simulated(fit, data).accel_ms2)
        offsets = {d: float(np.mean(self.raw[d][:, 1])) for d in data.doors}
        for t in meas:
            fwd = spec(t.name).forward
            if fwd is not None:
                acc = fwd(acc, t.params, offsets)
        return acc

    def states_of(self, cand: Candidate):
        """(data, measured, simulated) of a judged model over the whole record, for the floor's
        residual analysis: the data its sensors' corrections make, and per door (z, z', door y)
        as measured (the model's below the fit band) and as the model gives them (its
        reading)."""
        data = self.data_for(cand.meas)
        sim = self._simulated(cand.fit, data)
        read = self._read(cand.fit, data, cand.meas)
        states = nonlinear_states(data, sim.z_m, sim.v_m_per_s)
        raw = self.data_for(cand.meas, filled=False)
        return (data, {d: (*states[d], raw.accel_ms2[d]) for d in data.doors},
                {d: (sim.z_m[d], sim.v_m_per_s[d], read[d]) for d in data.doors})

    def _simulated(self, fit: Fit, data: GapData):
        """simulate_model, the last SIM_MEMO responses kept (read-only): an output-error scan's
        pick is simulated again by the held-out judge, a refit can land on the same law (12 of
        97 whole-record simulations saved on an impacts recording)."""
        key = (id(data), repr((sorted(fit.leaf_params().items()),
                               [(e.name, sorted(e.params.items()), e.leaves)
                                for e in fit.sim_effects()], fit.extra_force())))
        if key in self._sims:
            self._sims.move_to_end(key)
            return self._sims[key][1]
        resp = simulate_model(fit, data)
        self._sims[key] = (data, resp)  # data kept with it: its id names no other object
        if len(self._sims) > SIM_MEMO:
            self._sims.popitem(last=False)
        return resp

    def _refined_states(self, fit: Fit, data: GapData):
        """nonlinear_states with the candidate's simulated z, v: a strong nonlinearity changes
        even the quasi-static motion."""
        resp = self._simulated(fit, data)
        if not all(np.all(np.isfinite(x)) for x in (*resp.z_m.values(),
                                                     *resp.v_m_per_s.values())):
            return None  # the first fit diverges: keep it, the held-out simulation will judge
        return nonlinear_states(data, resp.z_m, resp.v_m_per_s)

    def _train_output_error(self, fit: Fit, meas=()) -> float:
        """Simulated training residual energy (0.5 Hz high-passed over each block and the
        WARM_S before it) through the forward maps, against what the sensors read."""
        data, judge = self.data_for(meas), self.data_for(meas, filled=False)
        warm = int(round(WARM_S * data.fs_hz))
        acc = self._read(fit, data, meas)
        total = 0.0
        for i0, i1 in self.split.train:
            start = max(0, i0 - warm)
            for d in data.doors:
                e = judge.accel_ms2[d][start:i1] - acc[d][start:i1]
                if not np.all(np.isfinite(e)):
                    return np.inf
                hp = metrics.highpass(e, data.fs_hz, metrics.BAND_LO_HZ)[i0 - start:]
                total += float(np.sum(hp**2))
        return total

    def _coupled_by_output_error(self, fit0: Fit, name: str, grid_rel, data, mask, base, states,
                                 extra=(), fixed=(), meas=()) -> Fit:
        """Coupled leaves by output error on the training blocks over a k_c / k grid: for each
        k_c the per-leaf k, c (and the `extra` members) are refitted with the coupling force
        taken out; the simulated training residual picks (the equation-error fit competes
        too, if feasible)."""
        doors = data.doors
        k_m = max(float(np.mean([base.b_z[d] for d in doors])), 0.0)  # k / m
        options = [fit0] if fit0.feasible else []
        for rel in grid_rel:
            params = spec(name).coupling.params(MASS_KG * rel * k_m)
            term = Term(name, tuple(doors), params, True, len(params), None)
            options.append(fit_joint(extra, data, mask, base, states, (*fixed, term)))
        scored = [(self._train_output_error(f, meas), i, f) for i, f in enumerate(options)
                  if f.feasible]
        return min(scored)[2] if scored else fit0


def held_out_only(accel: dict, split, fs_hz: float) -> dict:
    """A whole-record prediction kept on each held-out block and the WARM_S before it (the span
    its residual is filtered over), NaN elsewhere: what metrics.residual judges."""
    warm = int(round(WARM_S * fs_hz))
    n = next(iter(accel.values())).shape[0]
    span = np.zeros(n, dtype=bool)
    for i0, i1 in split.held_out:
        span[max(0, i0 - warm):i1] = True
    return {d: np.where(span, a, np.nan) for d, a in accel.items()}


def _near(grid_rel, single: Candidate, base: Fit) -> tuple[float, ...]:
    """A combination's coupling grid: the points within a factor 2 of the single's choice (each
    point is a simulation; beside a nonlinear member, six of them were a third of the search),
    else the nearest one; the whole grid when the single has no coupling."""
    term = single.fit.term(single.names[0]) if single.feasible else None
    k_m = float(np.mean(list(base.b_z.values())))
    if term is None or not term.params or k_m <= 0:
        return tuple(grid_rel)
    rel = term.params["k_c_n_per_m"] / (MASS_KG * k_m)
    near = tuple(g for g in grid_rel if rel / 2 <= g <= 2 * rel)
    return near or (min(grid_rel, key=lambda g: abs(math.log(g / max(rel, 1e-9)))),)


def _ensemble(fit: Fit) -> list[Fit]:
    """fit with each term's parameters replaced by every combination of its alternatives."""
    specs = [REGISTRY.get(t.name) for t in fit.terms]  # discovered terms are in no registry
    options = [s.ensemble(t.params) if s is not None and s.ensemble and t.feasible
               else [t.params] for s, t in zip(specs, fit.terms, strict=True)]
    if all(len(o) == 1 for o in options):
        return [fit]
    return [dataclasses.replace(fit, terms=tuple(dataclasses.replace(t, params=p)
                                                 for t, p in zip(fit.terms, combo, strict=True)))
            for combo in itertools.product(*options)]


def _portal_spectrum(data: GapData):
    """rfft of the portal zero-padded by 4 s to a fast length (a linear convolution from rest)
    and s = j w of its bins."""
    length = next_fast_len(data.n_samples + int(4 * data.fs_hz), real=True)
    return rfft(data.portal_ms2, length), 2j * np.pi * np.fft.rfftfreq(length, 1.0 / data.fs_hz)


def _transmitted(data: GapData, fit: Fit) -> dict[str, np.ndarray]:
    """Door y of the linear leaves for the measured portal: the transmissibility
    (c s + k) / (m s^2 + c s + k), by FFT."""
    portal, s_j = _portal_spectrum(data)
    return {d: _transmissibility(portal, s_j, fit.b_z[d], fit.b_zd[d], data.n_samples)
            for d in data.doors}


def _transmissibility(portal_spec, s_j, b_z, b_zd, n) -> np.ndarray:
    return irfft(portal_spec * (b_zd * s_j + b_z) / (s_j**2 + b_zd * s_j + b_z))[:n]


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
