"""Least-squares fits of the linear base-excited SDOF of each leaf plus any force effects.

Everything is written per unit mass, a_leaf = -F/m (busdoor_ros.core.sim.door), and fitted by
linear least squares of the equation of motion on the training samples (equation error):

    -a_f = b_z z_f + b_zd z'_f + sum over the effects of theta_e * r_e(z_f, z'_f, t, other leaf)

per leaf, the two leaves stacked so an effect's coefficient is shared where the simulator's force
law shares it. The regressors r_e, their knobs and the physical-sign checks are the effect
registry's (`EffectSpec.variants`, busdoor_ros.core.effects): a single effect is fitted over all
its variants (leaf sets, knobs), the smallest training residual kept; a combination is fitted
jointly with each member's variant from its single fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from busdoor_ros.core.effects import REGISTRY, Variant, spec
from busdoor_ros.core.effects.force import MASS_KG
from busdoor_ros.core.gap.prepare import GapData
from busdoor_ros.core.sim import Effect, LeafParams


@dataclass
class Term:
    """One fitted effect: parameters in the simulator's units, the leaves it acts on."""

    name: str
    leaves_on: tuple[str, ...]
    params: dict[str, float]
    feasible: bool = True
    n_params: int = 0
    variant: Variant | None = field(default=None, repr=False)
    law: tuple[str, str] | None = None  # a discovered term's force text per leaf (N)

    def to_json(self) -> dict:
        return {"name": self.name, "leaves": list(self.leaves_on), "params": dict(self.params),
                "feasible": self.feasible}

    def __getstate__(self) -> dict:
        """Across processes (gap_node's worker) the fitted term goes, not its fitter: a
        variant holds the closures that built its regressors."""
        return {**self.__dict__, "variant": None}


@dataclass
class DiscoveredTerm(Term):
    """A library term the discovery added (core.gap.discover): in no registry, simulated by
    its force text `law`; `label` names it in the library."""

    label: str = ""


@dataclass
class Fit:
    """A fitted model: per-leaf linear SDOF plus (maybe) effects."""

    b_z: dict[str, float]  # k/m, 1/s^2
    b_zd: dict[str, float]  # c/m, 1/s
    terms: tuple[Term, ...] = ()
    train_rss: float = math.nan

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.terms)

    @property
    def feasible(self) -> bool:
        """Every term physical, and the leaves finite (a degenerate fit gives NaN)."""
        finite = all(math.isfinite(v) for v in (*self.b_z.values(), *self.b_zd.values()))
        return finite and all(t.feasible for t in self.terms)

    @property
    def n_params(self) -> int:
        return 2 * len(self.b_z) + sum(t.n_params for t in self.terms)

    def term(self, name: str) -> Term | None:
        return next((t for t in self.terms if t.name == name), None)

    def leaf_params(self) -> dict[str, LeafParams]:
        out = {}
        for leaf in self.b_z:
            k = MASS_KG * max(self.b_z[leaf], 1e-6)
            out[leaf] = LeafParams(MASS_KG, k, MASS_KG * max(self.b_zd[leaf], 0.0))
        return out

    def sim_effects(self) -> tuple[Effect, ...]:
        """The force effects as the simulator takes them (measurement terms act elsewhere)."""
        if not self.feasible:
            return ()
        return tuple(Effect(t.name, dict(t.params), t.leaves_on) for t in self.terms
                     if not isinstance(t, DiscoveredTerm) and spec(t.name).kind == "force")

    def extra_force(self) -> tuple[str, str] | tuple[()]:
        """The discovered terms' force texts per simulator leaf (left, right)."""
        laws = [t.law for t in self.terms if t.law is not None]
        if not laws:
            return ()
        return tuple(" + ".join(law[i] for law in laws) for i in range(2))

    def baseline_json(self) -> dict:
        return {
            leaf: {
                "f0_hz": math.sqrt(max(self.b_z[leaf], 0.0)) / (2 * math.pi),
                "zeta": self.b_zd[leaf] / (2 * math.sqrt(max(self.b_z[leaf], 1e-12))),
                "k_n_per_m": MASS_KG * self.b_z[leaf],
                "c_ns_per_m": MASS_KG * self.b_zd[leaf],
                "m_kg": MASS_KG,
            }
            for leaf in self.b_z
        }

    def to_json(self) -> dict:
        out = {"baseline": self.baseline_json(), "mass_assumed_kg": MASS_KG}
        if self.terms:
            out["effects"] = [t.to_json() for t in self.terms]
            out["effect"] = self.terms[0].to_json()
        return out


class FitContext:
    """What an effect's `variants` see: the training rows of both leaves, the baseline's k/m
    and c/m, and the full-band states for nonlinear terms."""

    def __init__(self, data: GapData, mask: np.ndarray, base: Fit | None, states=None):
        self.data = data
        self.doors = data.doors
        self.fs_hz = data.fs_hz
        self.duration_s = data.duration_s
        self.mask = mask
        self.b_z = dict(base.b_z) if base else {}
        self.b_zd = dict(base.b_zd) if base else {}
        states = states or {d: (data.z_f[d], data.zd_f[d]) for d in data.doors}
        self.rows = {}
        self._cols: dict = {}
        self.joined: dict[str, np.ndarray] | None = None  # see residual()
        for i, leaf in enumerate(self.doors):
            other = self.doors[1 - i] if len(self.doors) == 2 else leaf
            self.rows[leaf] = dict(
                y=-data.a_f[leaf][mask], z=data.z_f[leaf][mask], zd=data.zd_f[leaf][mask],
                z_o=data.z_f[other][mask], zd_o=data.zd_f[other][mask], t=data.t_s[mask],
                nl=(states[leaf], mask, data.fit_band), leaf=leaf,
            )

    def residual(self, leaf: str) -> np.ndarray:
        """The training equation-error residual of the model an effect joins: the baseline's,
        or, in a combination, that of the members fitted so far (a tone's line is read there:
        beside impacts the baseline's residual put it on a sidelobe of the gapped blocks)."""
        if self.joined is not None:
            return self.joined[leaf]
        r = self.rows[leaf]
        return r["y"] - self.b_z[leaf] * r["z"] - self.b_zd[leaf] * r["zd"]

    def columns(self, v: Variant, leaf: str) -> np.ndarray:
        """v.cols on this leaf's rows, computed once per context."""
        key = (id(v), leaf)
        if key not in self._cols:
            self._cols[key] = (v, v.cols(self.rows[leaf]))
        return self._cols[key][1]

    @staticmethod
    def nl(row, term) -> np.ndarray:
        """H term(z_nl, z'_nl) on the training rows: the regressor filtered like the target."""
        (z, zd), mask, band = row["nl"]
        return band(term(z, zd))[mask][:, None]

    def nl_state(self, leaf: str) -> np.ndarray:
        (z, _), mask, _ = self.rows[leaf]["nl"]
        return z[mask]


def _design(ctx: FitContext, variants: list[Variant], offsets=None):
    """The stacked regressors, target, each variant's width and each leaf's row count."""
    doors = ctx.doors
    n_base = 2 * len(doors)
    blocks, ys, widths = [], [], []
    for i, leaf in enumerate(doors):
        r = ctx.rows[leaf]
        n = r["y"].shape[0]
        cols = [np.zeros((n, n_base))]
        cols[0][:, 2 * i] = r["z"]
        cols[0][:, 2 * i + 1] = r["zd"]
        for v in variants:
            c = ctx.columns(v, leaf)
            if i == 0:
                widths.append(c.shape[1])
            cols.append(c if leaf in v.on else np.zeros_like(c))
        blocks.append(np.hstack(cols))
        ys.append(r["y"] - (offsets(leaf, r) if offsets else 0.0))
    return np.vstack(blocks), np.concatenate(ys), widths, [b.shape[0] for b in blocks]


def _joined_residual(ctx: FitContext, variants: list[Variant], offsets=None) -> dict:
    """Per leaf the training residual of the members' joint fit (FitContext.residual)."""
    x, y, _, sizes = _design(ctx, variants, offsets)
    e = y - x @ _lstsq(x, y)
    bounds = np.cumsum([0, *sizes])
    return {leaf: e[bounds[i]:bounds[i + 1]] for i, leaf in enumerate(ctx.doors)}


def _solve(ctx: FitContext, variants: list[Variant], offsets=None):
    """LS of the stacked leaves: per-leaf (z, z') columns, then every variant's shared columns
    (zero on the leaves it does not act on). offsets(leaf, row): known force per unit mass
    subtracted from the target (a member fixed from its single fit)."""
    x, y, widths, _ = _design(ctx, variants, offsets)
    theta = _lstsq(x, y)
    rss = float(np.sum((y - x @ theta) ** 2))
    return theta, rss, widths


def _lstsq(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Normal equations on RMS-scaled columns (a handful of columns, well conditioned after
    scaling)."""
    scale = np.sqrt(np.mean(x * x, axis=0)) + 1e-300
    xs = x / scale
    gram = xs.T @ xs
    rhs = xs.T @ y
    try:
        theta = np.linalg.solve(gram + 1e-12 * np.trace(gram) * np.eye(gram.shape[0]), rhs)
    except np.linalg.LinAlgError:
        theta, *_ = np.linalg.lstsq(xs, y, rcond=None)
    return theta / scale


def _base_dicts(theta, doors):
    return (
        {leaf: float(theta[2 * i]) for i, leaf in enumerate(doors)},
        {leaf: float(theta[2 * i + 1]) for i, leaf in enumerate(doors)},
    )


def fit_baseline(data: GapData, mask: np.ndarray) -> Fit:
    ctx = FitContext(data, mask, None)
    theta, rss, _ = _solve(ctx, [])
    b_z, b_zd = _base_dicts(theta, data.doors)
    return Fit(b_z, b_zd, (), rss)


def nonlinear_states(data: GapData, z_model: dict, zd_model: dict) -> dict:
    """Full-band state estimates for the nonlinear terms: below the fit band the door is
    quasi-static and the model's z (driven by the measured portal, noise-free) is used, inside
    it the measured z: z_nl = z_model + H (z_meas - z_model) with H z_meas = z_f."""
    return {
        leaf: (
            z_model[leaf] + data.z_f[leaf] - data.fit_band(z_model[leaf]),
            zd_model[leaf] + data.zd_f[leaf] - data.fit_band(zd_model[leaf]),
        )
        for leaf in data.doors
    }


def fit_single(name: str, data: GapData, mask: np.ndarray, base: Fit, states=None,
               extra: tuple[Term, ...] = (), fixed: tuple[Term, ...] = (),
               knobs: tuple | None = None) -> Fit:
    """The best training fit of force effect `name` over its variants (those with a knob in
    `knobs`, if given); `extra` fitted members (of a combination) keep their variants and are
    refitted jointly, `fixed` ones keep their parameters (their force is subtracted from the
    target: the output-error coupling)."""
    ctx = FitContext(data, mask, base, states)
    n_base = 2 * len(data.doors)
    best: Fit | None = None
    free = [t.variant for t in extra]
    offsets = _offsets(fixed) if fixed else None
    if free or fixed:
        ctx.joined = _joined_residual(ctx, free, offsets)
    for v in spec(name).variants(ctx):
        if knobs is not None and v.knob not in knobs:
            continue
        theta, rss, widths = _solve(ctx, [*free, v], offsets)
        if best is not None and rss >= best.train_rss:
            continue
        b_z, b_zd = _base_dicts(theta, data.doors)
        terms = _terms_from(theta[n_base:], [*extra, Term(name, v.on, {}, variant=v)], widths,
                            b_z)
        best = Fit(b_z, b_zd, (*terms, *fixed), rss)
    if best is None:  # no variant applies (e.g. coupling with one door)
        return Fit(dict(base.b_z), dict(base.b_zd), (*extra, *fixed, Term(name, (), {}, False)),
                   base.train_rss)
    return best


def _offsets(fixed: tuple[Term, ...]):
    def offsets(leaf, r):
        out = 0.0
        for t in fixed:
            p = t.params
            out = out + (p["k_c_n_per_m"] * (r["z"] - r["z_o"])
                         + p["c_c_ns_per_m"] * (r["zd"] - r["zd_o"])) / MASS_KG
        return out

    return offsets


def fit_joint(members: tuple[Term, ...], data: GapData, mask: np.ndarray, base: Fit,
              states=None, fixed: tuple[Term, ...] = ()) -> Fit:
    """The members' variants fitted jointly; `fixed` members keep their fitted parameters."""
    ctx = FitContext(data, mask, base, states)
    n_base = 2 * len(data.doors)
    theta, rss, widths = _solve(ctx, [t.variant for t in members],
                                _offsets(fixed) if fixed else None)
    b_z, b_zd = _base_dicts(theta, data.doors)
    terms = _terms_from(theta[n_base:], [replace(t, params={}, feasible=True, n_params=0,
                                                 law=None) for t in members], widths, b_z)
    return Fit(b_z, b_zd, (*terms, *fixed), rss)


def _terms_from(theta: np.ndarray, terms: list[Term], widths: list[int],
                b_z: dict[str, float]) -> list[Term]:
    out, j = [], 0
    for t, width in zip(terms, widths, strict=True):
        v = t.variant
        params, ok = v.to_params(theta[j:j + width], v.knob)
        if v.rescale is not None:
            params = v.rescale(params, b_z)
        known = REGISTRY.get(t.name)  # a discovered term is in no registry
        ok = ok and (known is None or known.check(params) is None)  # the simulator's refusal
        out.append(replace(t, leaves_on=v.on, params=params, feasible=bool(ok),
                           n_params=v.n_extra, variant=v))
        j += width
    return out
