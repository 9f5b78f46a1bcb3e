"""Term discovery: which force term, outside the named effects, lowers the held-out gap.

A broad library of candidate terms F_term(z, z', t, other leaf) (N per unit coefficient):
polynomial and non-smooth functions of the leaf's displacement and velocity, one-sided terms,
time-modulated stiffness, the other leaf's motion. Sparse regression by forward selection
(orthogonal-matching style) on the training blocks' equation error, on top of the chosen model
(the named effects stay, their coefficients refitted jointly): the TOP_K terms that lower the
training residual most are each simulated (the simulator's force law with the term added, RK4)
on the held-out blocks; the best is kept only when it lowers the held-out gap of the model
without it by combo_margin_rel of its gap above the floor on the search's block rule
(search.judge); then one more term the same way (MAX_TERMS). Beside the force terms, in the
first round, the reading term (READING: the door y as read holds shares of its x / z, what the
floor's flexible model counts as model error), judged by the same rule. Each kept term is
reported with a readable expression, its coefficient with units (m = 80 kg assumed, as for the
named effects) and the held-out gap with it. PySINDy's STLSQ on the same library is compared in
bench/bench_discovery.py.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from busdoor_ros.core.effects import Variant
from busdoor_ros.core.effects.force import MASS_KG
from busdoor_ros.core.gap.candidate import Candidate
from busdoor_ros.core.gap.fits import (
    DiscoveredTerm,
    Term,
    fit_baseline,
    fit_joint,
    nonlinear_states,
)
from busdoor_ros.core.gap.models import combo, evaluate, fit_data, single, train_output_error
from busdoor_ros.core.gap.search import block_noise, judge
from busdoor_ros.core.gap.simulate import simulate_model

TOP_K = 2
# a term's equation-error coefficient scaled by these, the simulated training residual picks:
# measured states carry the sensors' noise and the unmeasured force's response, which bias a
# nonlinear term's equation-error fit (a hardening seal's z^3, fitted so, raised the held-out
# gap it lowers when fitted by output error, as the named effects are)
OE_SCALES = (0.5, 1.0, 1.5, 2.0)
MAX_TERMS = 2
# the reading's own error: the door y as read holds a share of its x and z readings (the
# measured signals the floor's flexible model already counts as model error, disturbance.py),
# estimated and undone as that effect does; tried beside the force terms in the first round
READING = "sensor_misalignment"
READING_LABEL = "door y reads its x / z"


@dataclass(frozen=True)
class LibraryTerm:
    label: str
    unit: str  # of the coefficient (force per unit of the term)
    text: str  # in {z}, {v}, {zo}, {vo}, t; numbers as literals


def library(z_abs_q: dict[float, float], duration_s: float) -> list[LibraryTerm]:
    q80, q95 = z_abs_q[0.8], z_abs_q[0.95]
    lib = [
        LibraryTerm("z^2", "N/m^2", "{z} * {z}"),
        LibraryTerm("z^3", "N/m^3", "{z} * {z} * {z}"),
        LibraryTerm("z|z|", "N/m^2", "{z} * abs({z})"),
        LibraryTerm("|z|", "N/m", "abs({z})"),
        LibraryTerm("z'|z'|", "N s^2/m^2", "{v} * abs({v})"),
        LibraryTerm("z'^3", "N s^3/m^3", "{v} * {v} * {v}"),
        LibraryTerm("z z'", "N s/m^2", "{z} * {v}"),
        LibraryTerm("sign(z') (smooth, 0.5 mm/s)", "N", "tanh({v} * 2000.0)"),
        LibraryTerm("sign(z) (smooth, 10 um)", "N", "tanh({z} * 100000.0)"),
        LibraryTerm("z'^2 sign(z)", "N s^2/m^2", "{v} * {v} * tanh({z} * 100000.0)"),
        LibraryTerm("t/T z", "N/m", f"t * {{z}} / {duration_s!r}"),
        LibraryTerm("t/T z'", "N s/m", f"t * {{v}} / {duration_s!r}"),
        LibraryTerm("z_other", "N/m", "{zo}"),
        LibraryTerm("z'_other", "N s/m", "{vo}"),
    ]
    for q, name in ((q80, "q80"), (q95, "q95")):
        lib.append(LibraryTerm(f"max(z - {name}, 0) ({name} = {1e3 * q:.3g} mm)", "N/m",
                               f"0.5 * (({{z}} - {q!r}) + abs({{z}} - {q!r}))"))
        lib.append(LibraryTerm(f"min(z + {name}, 0) ({name} = {1e3 * q:.3g} mm)", "N/m",
                               f"0.5 * (({{z}} + {q!r}) - abs({{z}} + {q!r}))"))
    for frac in (0.25, 0.5, 0.75):
        ts = frac * duration_s
        lib.append(LibraryTerm(f"[t >= {ts:.3g} s] z", "N/m", f"(t >= {ts!r}) * {{z}}"))
    return lib


_SYMBOLS = ({"z": "zl", "v": "vl", "zo": "zr", "vo": "vr"},
            {"z": "zr", "v": "vr", "zo": "zl", "vo": "vl"})


def _columns(term: LibraryTerm, data, states, doors, mask) -> dict[str, np.ndarray]:
    """H term on the training rows per door (full-band states, filtered like the target)."""
    out = {}
    for i, d in enumerate(doors):
        o = doors[1 - i] if len(doors) == 2 else d
        names = {"z": states[d][0], "v": states[d][1], "zo": states[o][0], "vo": states[o][1],
                 "abs": np.abs, "tanh": np.tanh, "t": data.t_s}
        expr = term.text.format(z="z", v="v", zo="zo", vo="vo")
        out[d] = data.fit_band(np.asarray(eval(expr, names), dtype=float))[mask]  # noqa: S307
    return out


def _variant(term: LibraryTerm, cols: dict[str, np.ndarray], doors) -> Variant:
    def to_params(th, _):
        return {f"coef_{term.unit}": float(MASS_KG * th[0])}, True

    return Variant(tuple(doors), term.text, lambda r: cols[r["leaf"]][:, None], to_params, 1)


def _term(term: LibraryTerm, cols: dict[str, np.ndarray], doors) -> DiscoveredTerm:
    return DiscoveredTerm(f"discovered:{term.label}", tuple(doors), {}, True, 1,
                          _variant(term, cols, doors), label=term.label)


def _set_laws(fit) -> None:
    """Each discovered term's force text per leaf with its (re)fitted coefficient."""
    for t in fit.terms:
        if isinstance(t, DiscoveredTerm):
            coef = next(iter(t.params.values()))
            t.law = tuple(f"{coef!r} * ({t.variant.knob.format(**_SYMBOLS[i])})"
                          for i in range(2))
            t.feasible = True


@dataclass
class Setup:
    """The library on the chosen model's data: columns per term and door (training rows)."""

    data: object
    mask: np.ndarray
    doors: tuple[str, ...]
    lib: list[LibraryTerm]
    columns: dict[str, dict[str, np.ndarray]]
    free: tuple[Term, ...]
    fixed: tuple[Term, ...]

    def term(self, term: LibraryTerm) -> DiscoveredTerm:
        return _term(term, self.columns[term.label], self.doors)

    def evaluate(self, p, b, memo, chosen: Candidate, terms: list[LibraryTerm]):
        """The chosen model plus `terms`, fitted jointly on the training rows, simulated."""
        fit = fit_joint((*self.free, *(self.term(t) for t in terms)), self.data, self.mask,
                        chosen.fit, None, self.fixed)
        _set_laws(fit)
        return evaluate(p, b, memo, ("discovered", *[t.name for t in fit.terms]), fit,
                        chosen.meas, self.data), fit


def setup(p, b, memo, chosen: Candidate) -> Setup:
    data = fit_data(p, b, memo, chosen)  # what the chosen model's force terms were fitted on
    mask = p.train
    doors = data.doors
    states = b.states if data is p.data else None
    if states is None:
        sim = simulate_model(fit_baseline(data, mask), data)
        states = nonlinear_states(data, sim.z_m, sim.v_m_per_s)
    z_all = np.concatenate([np.abs(states[d][0][mask]) for d in doors])
    lib = library({q: float(np.quantile(z_all, q)) for q in (0.8, 0.95)}, data.duration_s)
    free = tuple(t for t in chosen.fit.terms
                 if t.variant is not None and not isinstance(t, DiscoveredTerm))
    fixed = tuple(t for t in chosen.fit.terms if t.variant is None)
    columns = {term.label: _columns(term, data, states, doors, mask) for term in lib}
    return Setup(data, mask, doors, lib, columns, free, fixed)


def discover(p, b, memo, chosen: Candidate, floor, settings=None) -> list[dict]:
    margin = getattr(settings, "combo_margin_rel", 0.2)
    su = setup(p, b, memo, chosen)
    data, mask, doors, lib, columns = su.data, su.mask, su.doors, su.lib, su.columns
    free, fixed = su.free, su.fixed
    current, found, ref = free, [], chosen
    base = chosen.fit
    noise = block_noise(p, b, floor)
    wins_needed = max(1, len(p.split.held_out) - 1)
    for round_ in range(MAX_TERMS):
        scored = []
        for term in lib:
            if any(isinstance(t, DiscoveredTerm) and t.label == term.label for t in current):
                continue
            t_new = _term(term, columns[term.label], doors)
            fit = fit_joint((*current, t_new), data, mask, base, None, fixed)
            if fit.feasible:  # a term the chosen model's own makes degenerate is no candidate
                scored.append((fit.train_rss, term.label, term, fit))
        scored.sort(key=lambda s: s[0])
        best = None
        for _, label, term, fit in scored[:TOP_K]:
            _set_laws(fit)
            fit = _by_output_error(p, b, memo, fit, f"discovered:{label}", ref.meas)
            cand = evaluate(p, b, memo, ("discovered", *[t.name for t in fit.terms]), fit,
                            ref.meas, data)
            cand = judge(cand, ref, floor, margin, wins_needed, noise)  # a combination's rule
            ok, wins = cand.significant, cand.block_wins
            row = {"term": label, "expression": _expression(fit, label, term),
                   "coefficient": next(iter(fit.term(f"discovered:{label}").params.values())),
                   "unit": term.unit, "gap": cand.gap, "gap_without": ref.gap,
                   "block_wins": wins, "kept": bool(ok)}
            if ok and (best is None or cand.gap < best[0].gap):
                best = (cand, row, fit)
        reading = _reading(p, b, memo, ref, floor, margin, wins_needed, noise) \
            if round_ == 0 else None
        if reading is not None and (best is None or reading[0].gap < best[0].gap):
            best = reading
        if best is None:
            break
        cand, row, fit = best
        found.append(row)
        if row["term"] == READING_LABEL:  # the corrected reading's data and terms from here
            su = setup(p, b, memo, cand)
            data, mask, lib, columns, fixed = su.data, su.mask, su.lib, su.columns, su.fixed
        current = tuple(t for t in fit.terms if t.variant is not None)
        ref, base = cand, fit
    return found


def _reading(p, b, memo, ref: Candidate, floor, margin, wins_needed, noise):
    """The reading term on top of ref, judged by the same rule: (candidate, row, fit) when
    kept, else None (ref has it already, or a y-only file: no other axes)."""
    if READING in ref.names or any(t.name.startswith("discovered:") for t in ref.fit.terms):
        return None
    cand = combo(p, b, memo, (*ref.names, READING)) if ref.names else single(p, b, memo, READING)
    if not cand.feasible:
        return None
    cand = judge(cand, ref, floor, margin, wins_needed, noise)
    if not cand.significant:
        return None
    shares = {k: float(np.sin(v)) for t in cand.meas if t.name == READING
              for k, v in t.params.items()}
    big = max(shares, key=lambda k: abs(shares[k]))
    text = ", ".join(f"{k.replace('_tilt_', ' ').replace('_rad', '')} {v:+.3f}"
                     for k, v in shares.items())
    row = {"term": READING_LABEL, "expression": f"a_y,read += s a_x,z ({text})",
           "coefficient": shares[big], "unit": "1", "gap": cand.gap, "gap_without": ref.gap,
           "block_wins": cand.block_wins, "kept": True}
    return cand, row, cand.fit


def _by_output_error(p, b, memo, fit, name: str, meas):
    """fit with term `name`'s coefficient scaled by the OE_SCALES factor whose simulated
    training residual is least (the other terms as fitted jointly)."""
    term = fit.term(name)
    (param, value), = term.params.items()
    options = []
    for scale in OE_SCALES:
        scaled = dataclasses.replace(fit, terms=tuple(
            dataclasses.replace(t, params={param: scale * value}) if t is term else t
            for t in fit.terms))
        _set_laws(scaled)
        options.append((train_output_error(p, b, memo, scaled, meas), scale, scaled))
    return min(options, key=lambda o: (o[0], abs(o[1] - 1.0)))[2]


def _expression(fit, label: str, term: LibraryTerm) -> str:
    coef = next(iter(fit.term(f"discovered:{label}").params.values()))
    return f"F += {coef:.4g} {term.unit} * {label}"
