"""Fit and judge models on one recording: the baseline, each named effect, combinations.

`Engine(rec, settings)` prepares the recording once, fits the baseline on the training blocks
and then, on demand and cached, any named effect or combination of them:

- force effects add their registry regressors to the equation-error fit (candidates.py); the
  nonlinear ones are refitted once on their own simulated states; coupled leaves by output
  error over a k_c grid (narrow-band excitation makes equation error confuse them with k, c);
- measurement effects are estimated from the training blocks (`EffectSpec.estimate`), then
  undone on the recording (`undo`: the baseline is refitted on what a correct sensor would
  have read) or applied to the prediction (`forward`: clipping), with training samples they
  corrupt left out (`exclude`);
- a combination keeps each member's estimate and variant from its single fit and refits the
  linear coefficients jointly.

Every model is SIMULATED on the held-out blocks (busdoor_ros.core.sim.respond, from rest 2 s
before each block) driven by the measured portal; the gap is measured only there, against the
raw recording's door energy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from busdoor_ros.core.effects import spec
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
    significant: bool = False
    feasible: bool = True
    screened: bool = False  # not simulated: its training fit gained less than SCREEN_REL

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
            "improvement_rel": self.improvement_rel,
            "block_wins": self.block_wins,
            "significant": self.significant,
            "feasible": self.feasible,
            "screened": self.screened,
            "n_params": self.n_params,
            "leaves": sorted({leaf for t in self.terms for leaf in t.leaves_on}),
            "params": {k: v for t in self.terms for k, v in t.params.items()},
        }


class MeasurementContext:
    """What a measurement effect's `estimate` sees (training blocks only)."""

    def __init__(self, engine: Engine):
        self.e = engine
        self.doors = engine.data.doors
        self.fs_hz = engine.data.fs_hz
        self.n_samples = engine.data.n_samples

    def train_rss(self, params: dict) -> float:
        name = "sensor_delay"
        data = self.e.data_for((Term(name, self.doors, params),), other_axes=False)
        return fit_baseline(data, self.e.train).train_rss

    def raw_y(self, door: str) -> np.ndarray:
        return self.e.raw[door][:, 1]

    def quantum_ms2(self, door: str) -> float:
        steps = np.diff(np.unique(self.raw_y(door)))
        return float(steps.min()) if steps.size else 0.0

    def train_output_residual(self, door: str) -> np.ndarray:
        r = self.e.data.accel_ms2[door] - self.e.base_sim.accel_ms2[door]
        return highpass(r, self.fs_hz, metrics.BAND_LO_HZ)[self.e.train]

    def train_other_axes(self, door: str) -> np.ndarray:
        a = self.e.raw[door]
        cols = [highpass(a[:, i] - a[:, i].mean(), self.fs_hz, metrics.BAND_LO_HZ) for i in (0, 2)]
        return np.column_stack(cols)[self.e.train]


class Engine:
    def __init__(self, rec: Recording, settings):
        self.settings = settings
        self.rec = rec
        self.raw = {s: rec.accel_ms2(s) for s in rec.sensors}
        self.data = prepare(rec, settings.f_lo_hz)
        self.split = split_blocks(self.data.n_samples, self.data.fs_hz, settings.n_blocks,
                                  settings.guard_s)
        self.train = self.split.mask("train")
        self.held = self.split.mask("held_out")
        self.base = fit_baseline(self.data, self.train)
        self.base_sim = simulate_model(self.base, self.data)
        self.states = nonlinear_states(self.data, self.base_sim.z_m, self.base_sim.v_m_per_s)
        self.base_res = metrics.residual(self.data, self.base_sim.accel_ms2, self.split)
        none = Candidate((), self.base, (), self.base_res.gap(),
                         self.base_res.block_energies(self.split), self.base_res)
        self.cache: dict[tuple[str, ...], Candidate] = {(): none}
        self._data: dict[tuple, GapData] = {}
        self._single_states: dict[str, dict] = {}

    @property
    def none(self) -> Candidate:
        return self.cache[()]

    # -- data under measurement terms
    def data_for(self, meas: tuple[Term, ...], other_axes: bool = True) -> GapData:
        undo = [t for t in meas if spec(t.name).undo is not None]
        if not undo:
            return self.data
        key = (tuple((t.name, tuple(sorted(t.params.items()))) for t in undo), other_axes)
        if key not in self._data:
            arrays = self.raw
            for t in undo:
                arrays = spec(t.name).undo(arrays, t.params, self.data.fs_hz, self.data.doors)
            rec = Recording(self.rec.time_s, arrays, "m/s^2", self.rec.source)
            self._data[key] = prepare(rec, self.settings.f_lo_hz, other_axes)
        return self._data[key]

    def mask_for(self, meas: tuple[Term, ...]) -> np.ndarray:
        mask = self.train.copy()
        ctx = MeasurementContext(self)
        for t in meas:
            exclude = spec(t.name).fit_extra.get("exclude")
            if exclude is not None:
                drop = exclude(ctx, t.params)
                if np.mean(mask & ~drop) > 0.5 * np.mean(mask):  # keep >= half of the rows
                    mask &= ~drop
        return mask

    # -- models
    def single(self, name: str) -> Candidate:
        key = (name,)
        if key in self.cache:
            return self.cache[key]
        s = spec(name)
        if s.kind == "measurement":
            params, ok = s.estimate(MeasurementContext(self))
            term = Term(name, tuple(self.data.doors), params, bool(ok), len(params))
            cand = self._measurement_model((term,), (), key)
        else:
            fit = fit_single(name, self.data, self.train, self.base, self.states)
            states = self.states
            if (not s.fit_extra.get("coupling_grid_rel")
                    and fit.train_rss > (1 - SCREEN_REL) * self.base.train_rss):
                cand = self._infeasible(key)
                cand.fit, cand.feasible = fit, fit.feasible
                cand.screened = True
                self._single_states[name] = states
                self.cache[key] = cand
                return cand
            if fit.feasible and not s.linear:
                refined = self._refined_states(fit, self.data, self.train)
                if refined is not None:
                    states = refined
                    fit = fit_single(name, self.data, self.train, self.base, refined)
            if s.fit_extra.get("coupling_grid_rel") and len(self.data.doors) == 2:
                fit = self._coupled_by_output_error(fit, s.fit_extra["coupling_grid_rel"])
            self._single_states[name] = states
            cand = self.evaluate(key, fit, (), self.data)
        self.cache[key] = cand
        return cand

    def combo(self, names: tuple[str, ...]) -> Candidate:
        """names[:-1] a combination already judged (or one effect), names[-1] the one added: the
        added force effect's variants are searched again with the others fitted jointly (an
        effect masked by a stronger one is fitted wrongly alone), a measurement effect keeps
        its single estimate; a nonlinear added effect uses the states of its own single fit
        (refitting on the combination's simulated states cost a third of a pair search)."""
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
            data, mask = self.data_for(meas), self.mask_for(meas)
            base = fit_baseline(data, mask)
            force = prev.fit.terms
            fixed = tuple(t for t in force if t.variant is None)
            free = tuple(t for t in force if t.variant is not None)
            states = self._single_states.get(key[-1]) if data is self.data else None

            def fit_with(states):
                if s.kind == "force":
                    return fit_single(key[-1], data, mask, base, states, free, fixed)
                return fit_joint(free, data, mask, base, states, fixed)

            fit = fit_with(states)
            if s.kind == "force" and fit.train_rss > (1 - SCREEN_REL) * prev.fit.train_rss:
                cand = self._infeasible(key)  # the added term gains nothing on training data
                cand.screened = True
                self.cache[key] = cand
                return cand
            cand = self.evaluate(key, fit, meas, data)
        self.cache[key] = cand
        return cand

    def _measurement_model(self, meas, force: tuple[Term, ...], key) -> Candidate:
        if any(not t.feasible for t in meas):
            return self._infeasible(key)
        data = self.data_for(meas)
        mask = self.mask_for(meas)
        base = fit_baseline(data, mask)
        if not force:
            return self.evaluate(key, base, meas, data)
        fixed = tuple(t for t in force if t.variant is None)
        free = tuple(t for t in force if t not in fixed)
        fit = fit_joint(free, data, mask, base, None, fixed)
        return self.evaluate(key, fit, meas, data)

    def _infeasible(self, key) -> Candidate:
        none = self.none
        return Candidate(key, none.fit, (), none.gap, none.block_energy, None, feasible=False)

    def evaluate(self, key, fit: Fit, meas: tuple[Term, ...], data: GapData) -> Candidate:
        if not (fit.feasible and all(t.feasible for t in meas)):
            return self._infeasible(key)
        pred = self.predict(fit, data, meas)
        if not all(np.all(np.isfinite(p[self.held])) for p in pred.values()):
            return self._infeasible(key)  # the fitted law diverges (e.g. softening)
        # the raw door energy: one denominator for every model
        res = metrics.residual(data, pred, self.split, ref=self.base_res.ref)
        return Candidate(key, fit, meas, res.gap(), res.block_energies(self.split), res)

    def predict(self, fit: Fit, data: GapData, meas: tuple[Term, ...] = ()) -> dict:
        """Door y the model gives for the (undone) portal on each held-out block, simulated from
        rest WARM_S before it, passed through the forward sensor maps; NaN elsewhere."""
        warm = int(round(WARM_S * data.fs_hz))
        out = {d: np.full(data.n_samples, np.nan) for d in data.doors}
        offsets = {d: float(np.mean(self.raw[d][:, 1])) for d in data.doors}
        for i0, i1 in self.split.held_out:
            start = max(0, i0 - warm)
            resp = simulate_model(fit, data, start, i1)
            acc = dict(resp.accel_ms2)
            for t in meas:
                fwd = spec(t.name).forward
                if fwd is not None:
                    acc = fwd(acc, t.params, offsets)
            for d in data.doors:
                out[d][start:i1] = acc[d]
        return out

    def _refined_states(self, fit: Fit, data: GapData, mask: np.ndarray):
        """nonlinear_states with the candidate's simulated z on the training blocks (+-1 s for
        the fit filter's memory): a strong nonlinearity changes even the quasi-static motion."""
        warm = int(round(WARM_S * data.fs_hz))
        pad = int(round(1.0 * data.fs_hz))
        z = {d: data.z_f[d] * 0.0 for d in data.doors}
        v = {d: data.z_f[d] * 0.0 for d in data.doors}
        for i0, i1 in self.split.train:
            start, stop = max(0, i0 - pad - warm), min(data.n_samples, i1 + pad)
            resp = simulate_model(fit, data, start, stop)
            for d in data.doors:
                z[d][start + warm:stop] = resp.z_m[d][warm:] if start + warm < stop else 0.0
                v[d][start + warm:stop] = resp.v_m_per_s[d][warm:] if start + warm < stop else 0.0
        if not all(np.all(np.isfinite(x)) for x in (*z.values(), *v.values())):
            return None  # the first fit diverges: keep it, the held-out simulation will judge
        return nonlinear_states(data, z, v)

    def _train_output_error(self, fit: Fit) -> float:
        data, warm = self.data, int(round(WARM_S * self.data.fs_hz))
        total = 0.0
        for i0, i1 in self.split.train:
            start = max(0, i0 - warm)
            resp = simulate_model(fit, data, start, i1)
            for d in data.doors:
                e = data.accel_ms2[d][start:i1] - resp.accel_ms2[d]
                if not np.all(np.isfinite(e)):
                    return np.inf
                hp = metrics.highpass(e, data.fs_hz, metrics.BAND_LO_HZ)[i0 - start:]
                total += float(np.sum(hp**2))
        return total

    def _coupled_by_output_error(self, fit0: Fit, grid_rel) -> Fit:
        """Coupled leaves by output error on the training blocks over a k_c / k grid: for each
        k_c the per-leaf k, c are refitted with the coupling force taken out; the simulated
        training residual picks (the equation-error fit competes too, if feasible)."""
        data, train, doors = self.data, self.train, self.data.doors
        k_m = float(np.mean([fit0.b_z[d] for d in doors]))
        options = [fit0] if fit0.feasible else []
        for rel in grid_rel:
            kc_m = rel * k_m
            b_z, b_zd = {}, {}
            for i, d in enumerate(doors):
                o = doors[1 - i]
                y = -data.a_f[d][train] - kc_m * (data.z_f[d] - data.z_f[o])[train]
                x = np.column_stack([data.z_f[d][train], data.zd_f[d][train]])
                (b_z[d], b_zd[d]), *_ = np.linalg.lstsq(x, y, rcond=None)
            term = Term("coupled_leaf", tuple(doors),
                        {"k_c_n_per_m": MASS_KG * kc_m, "c_c_ns_per_m": 0.0}, True, 2, None)
            options.append(Fit({d: float(v) for d, v in b_z.items()},
                               {d: float(v) for d, v in b_zd.items()}, (term,), math.nan))
        scored = [(self._train_output_error(f), i, f) for i, f in enumerate(options)]
        return min(scored)[2]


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
