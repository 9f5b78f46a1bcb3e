"""The registry of unmodelled effects: ONE declaration per effect, read by everyone.

An effect is an `EffectSpec`: its parameters (units, defaults, the "noticeable but realistic"
range the benchmark draws from), the term it adds (a force-law text for `force` effects, a
measurement map for `measurement` effects), how it is fitted, and whether it is linear in the
door state. The simulator (busdoor_ros.core.sim: force law, sensor model, validation), the gap
fitter and diagnosis (busdoor_ros.core.gap), the CLI (`busdoor simulate --effect`, `busdoor gap`)
and the docs table (`effects_table()`) all read `REGISTRY`; adding an effect is one declaration
in `force.py` or `measurement.py` plus its tests.

Pure numpy/scipy, no import of sim or gap (both import this).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from busdoor_ros.core.errors import ParameterError

KINDS = ("none", "force", "measurement")


@dataclass(frozen=True)
class Param:
    """One effect parameter: default (None = required), draw range, unit and meaning."""

    default: float | None
    lo: float | None = None  # the benchmark's draw range [lo, hi] ("noticeable but realistic")
    hi: float | None = None
    unit: str = ""
    doc: str = ""

    @property
    def drawn(self) -> bool:
        return self.lo is not None and self.hi is not None


@dataclass(frozen=True)
class Variant:
    """One equation-error variant of a force effect: the columns it adds to the per-unit-mass
    equation of motion on the leaves `on`, and how its coefficients map back to parameters."""

    on: tuple[str, ...]
    knob: float | None
    cols: Callable  # row dict -> (n, p) regressors (already in the fit band)
    to_params: Callable  # (theta[p], knob) -> (params dict, feasible bool)
    n_extra: int
    # (params, fitted k/m per leaf) -> params: a law relative to the leaf's own k whose
    # regressor was scaled by the baseline's (the fitted k differs from it)
    rescale: Callable | None = None


@dataclass(frozen=True)
class OutputErrorScan:
    """A force parameter the equation error sets poorly, set by the simulated training
    residual over `values(fit, data, fitted_value)`; beside_clip_only: only when a measurement
    term pins readings (a clip hides where that law shows), and then never screened out."""

    param: str
    values: Callable
    beside_clip_only: bool = False


@dataclass(frozen=True)
class CouplingScan:
    """A force between the leaves set by output error over its stiffness, `grid_rel` shares of
    the leaves' mean k; `params(k_c_n_per_m)` the effect's parameters at one grid point."""

    grid_rel: tuple[float, ...]
    params: Callable


@dataclass(frozen=True)
class EffectSpec:
    """The one declaration of an effect.

    force effects: `force_text(params, leaf)` is the term added to F_i (N) of one leaf in the
    symbols zl, vl, zr, vr (m, m/s), t (s) and the leaf's own k (N/m) and T (record length, s),
    given as `leaf` = LeafTerm; `applied_text` (linear external forces only) the same force as
    an input the exact integrator can take; `rate(params, k, c)` its linearised stiffness and
    damping (N/m, N s/m) for sizing RK4 steps; `variants(ctx)` its equation-error fits.
    measurement effects: `measure(channels_g, params, fs_hz, leaves)` the sensor-side map the
    simulator applies; `estimate` / `undo` / `forward` how the gap fitter finds and models it.

    How the gap fitter treats it beyond its equation-error variants, one typed field each:
    `stage` where the simulator applies a measurement ('clean' motion in m/s^2 before the
    sensor's noise, or the 'reading' in g); `pinned(ctx, params)` -> door -> readings the sensor
    pinned (filled with the model's prediction for equation-error fits); `against_model`
    re-estimated against each model's simulated response; `knob_grid` the variants' knob by
    output error; `output_error` / `coupling` scans by output error (OutputErrorScan,
    CouplingScan).
    """

    name: str
    kind: str
    linear: bool  # linear in the door state (z, z'): no nonlinear-state refit needed
    params: dict[str, Param]
    term: str  # readable law, for the CLI and the docs
    fitted: str  # how the gap fitter finds it, for the CLI and the docs
    exact: bool = False  # the exact (LTI) integrator applies
    between_leaves: bool = False  # acts between both leaves (always on both)
    check: Callable[[dict], str | None] = lambda p: None
    draw: Callable | None = None  # rng -> params, when a plain uniform draw does not fit
    lti: Callable | None = None  # params -> (dK, dC) 2 x 2 (N/m, N s/m): exact integrator
    force_text: Callable | None = None
    applied_text: Callable | None = None
    rate: Callable = lambda p, k, c: (0.0, 0.0)
    variants: Callable | None = None
    measure: Callable | None = None
    estimate: Callable | None = None
    undo: Callable | None = None
    forward: Callable | None = None
    # params -> the parameter sets a fit cannot tell apart; a prediction is their mean response
    ensemble: Callable | None = None
    stage: str = ""
    pinned: Callable | None = None
    against_model: bool = False
    knob_grid: tuple[float, ...] = ()
    output_error: OutputErrorScan | None = None
    coupling: CouplingScan | None = None
    weak: dict = field(default_factory=dict)  # the range's weak end where it is not every `lo`

    @property
    def ranges(self) -> dict[str, tuple[float, float]]:
        return {k: (p.lo, p.hi) for k, p in self.params.items() if p.drawn}

    def defaults(self) -> dict[str, float | None]:
        return {k: p.default for k, p in self.params.items()}

    def complete(self, given: dict[str, float]) -> dict[str, float]:
        """Parameters with defaults filled in, validated; ParameterError names what is wrong."""
        extra = sorted(set(given) - set(self.params))
        if extra:
            raise ParameterError(
                f"effect {self.name!r}: unknown parameter(s) {extra}; "
                f"it takes {sorted(self.params)}"
            )
        full = {}
        for key, spec in self.params.items():
            value = given.get(key, spec.default)
            if value is None:
                raise ParameterError(f"effect {self.name!r}: parameter {key!r} is required")
            if not math.isfinite(float(value)):
                raise ParameterError(
                    f"effect {self.name!r}: parameter {key!r} = {value} is not finite"
                )
            full[key] = float(value)
        reason = self.check(full)
        if reason:
            raise ParameterError(f"effect {self.name!r}: {reason} (got {full})")
        return full

    def weak_params(self) -> dict[str, float]:
        """The weakest strength of the declared ranges (still noticeable: tested)."""
        return {**{k: lo for k, (lo, hi) in self.ranges.items()}, **self.weak}

    def draw_params(self, rng) -> dict[str, float]:
        """A random strength from the declared ranges (or the effect's own draw)."""
        if self.draw is not None:
            return dict(self.draw(rng))
        return {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in self.ranges.items()}


@dataclass(frozen=True)
class LeafTerm:
    """Symbols of one leaf for force_text: own and other leaf's state names, the sign of the
    between-leaves force on it, its stiffness k (N/m) and the record length T (s)."""

    z: str
    v: str
    z_other: str
    v_other: str
    sign: str  # "" (left) or "-" (right)
    k: float
    T: float


def _build() -> dict[str, EffectSpec]:
    # cycle: force and measurement declare their effects with EffectSpec from this module
    from busdoor_ros.core.effects import force, measurement

    specs = [EffectSpec("none", "none", True, {}, "-", "-", exact=True)]
    specs += force.SPECS + measurement.SPECS
    return {s.name: s for s in specs}


REGISTRY: dict[str, EffectSpec] = _build()
EFFECT_NAMES: tuple[str, ...] = tuple(REGISTRY)
NAMED: tuple[str, ...] = EFFECT_NAMES[1:]  # the effects a diagnosis can name


def spec(name: str) -> EffectSpec:
    try:
        return REGISTRY[name]
    except KeyError:
        raise ParameterError(f"effect {name!r} unknown; choose one of {EFFECT_NAMES}") from None


def of_kind(kind: str) -> Iterator[EffectSpec]:
    return (s for s in REGISTRY.values() if s.kind == kind)


def effects_table() -> str:
    """The Markdown table of every effect (docs/effects.md is generated from it)."""
    lines = ["| effect | kind | linear | parameters (unit, draw range) | term | fitted by |",
             "| --- | --- | --- | --- | --- | --- |"]
    for s in REGISTRY.values():
        if s.name == "none":
            continue
        params = "; ".join(
            f"`{k}` ({p.unit or '-'}{f', {p.lo:g}..{p.hi:g}' if p.drawn else ''}"
            f"{f', default {p.default:g}' if p.default is not None else ''})"
            for k, p in s.params.items()
        )
        lines.append(f"| `{s.name}` | {s.kind} | {'yes' if s.linear else 'no'} | {params} | "
                     f"{s.term} | {s.fitted} |")
    return "\n".join(lines)


__all__ = ["EFFECT_NAMES", "NAMED", "REGISTRY", "CouplingScan", "EffectSpec", "LeafTerm",
           "OutputErrorScan", "Param", "Variant",
           "effects_table", "of_kind", "spec"]
