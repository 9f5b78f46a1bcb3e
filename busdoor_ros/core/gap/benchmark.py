"""Benchmark of the open-world diagnosis on simulated recordings whose effects it is not told.

Tables (each `n` recordings):
- linear: no effect; the verdict should be `adequate` (false alarm otherwise);
- single: one named effect each (the registry's effects cycled in shuffled order), strength
  drawn from its declared range; `effect` should name it;
- loo (leave one effect out): the single table's recordings diagnosed again with their own
  effect removed from the library; the verdict should be `unexplained` or `partly_explained`,
  never `explained` by a wrong effect;
- pairs: two distinct named effects at once (pairs drawn uniformly); `effects` should hold both.

An effect must be in the recording to be found: every drawn effect must leave an imprint on
the door y readings (the readings with it minus the same draw without it, same noise and
unmeasured force) of at least the energy of what no model of the measured input can predict
there (the sensor noise and the unmeasured force's response), SNR >= 0 dB. A clip
level above the door's peak, stops the door never reaches on a quiet floor excerpt, a coupling
whose difference mode stays below the noise hold no effect that any diagnosis could see; such a
case is drawn again from its own generator (the other cases keep their draws) and counted
(`redrawn`).

Every recording: random doors (f0 9.5-11.5 Hz, leaves detuned 0.5-2 %, zeta 0.04-0.09), road
class C or D at 30-50 km/h, 52.836 s at 256 Hz; with base_dir the portal motion is a random
52.836 s excerpt of a real bus floor recording (busdoor_ros.core.sim.read_floor_csv). With
`real` (the default) each recording is also what a real door and logger make (draw_real): an
unmeasured force on each leaf (5-20 % of its response), a sensor chain drawn from those of
real loggers (the sensor's own low-pass 35-80 Hz or none, 12-bit words at +-2 / 4 / 8 g or
16-bit at +-2 g, noise 0.001-0.004 g with axes 0.6-1.6 x apart, 200 / 256 / 500 Hz). The
diagnosis sees only the recording.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from busdoor_ros.core.effects import NAMED, REGISTRY
from busdoor_ros.core.errors import ParameterError, RecordingError
from busdoor_ros.core.gap.diagnose import Settings, diagnose, exclude_bad_sensors
from busdoor_ros.core.gap.models import set_up
from busdoor_ros.core.recording import Recording
from busdoor_ros.core.sim import (
    LEAVES,
    Effect,
    LeafParams,
    Scenario,
    read_floor_csv,
    resample_base,
    simulate,
)

DURATION_S = 52.836  # the thesis' record length
MIN_FLOOR_S = 60.0  # floor recordings shorter than this are not used
MIN_IMPRINT_SNR = 1.0  # an effect's imprint / the energy of the noise and the force
MAX_REDRAWS = 20
TABLES = ("linear", "single", "loo", "pairs")
HONEST = ("unexplained", "partly_explained")


@dataclass
class Case:
    table: str
    index: int
    truth: tuple[str, ...]
    params: dict
    verdict: str
    effect: str
    effects: tuple[str, ...]
    gap_before: float
    gap_after: float
    gap_floor: float
    unexplained_share: float
    elapsed_s: float
    source: str
    withheld: str = ""
    redrawn: int = 0  # draws rejected first: an effect's imprint below the floor's energy

    @property
    def shrink(self) -> float:
        return self.gap_after / self.gap_before if self.gap_before > 0 else math.nan


@dataclass
class BenchmarkResult:
    cases: list[Case]
    excitation: str = "simulated road"
    labels: tuple[str, ...] = NAMED

    def table(self, name: str) -> list[Case]:
        return [c for c in self.cases if c.table == name]

    # -- linear
    def adequate_rate(self) -> float:
        lin = self.table("linear")
        return sum(c.verdict == "adequate" for c in lin) / len(lin) if lin else math.nan

    # -- single
    def per_effect_accuracy(self) -> dict[str, float]:
        out = {}
        for label in self.labels:
            mine = [c for c in self.table("single") if c.truth == (label,)]
            out[label] = sum(c.effect == label for c in mine) / len(mine) if mine else math.nan
        return out

    def single_accuracy(self) -> float:
        s = self.table("single")
        return sum(c.effect == c.truth[0] for c in s) / len(s) if s else math.nan

    def single_exact(self) -> float:
        """Share whose `effects` is exactly the true effect (no extra effect named)."""
        s = self.table("single")
        return sum(c.effects == c.truth for c in s) / len(s) if s else math.nan

    def median_shrink(self) -> float:
        hits = [c.shrink for c in self.table("single") if c.effect == c.truth[0]]
        hits += [c.shrink for c in self.table("pairs") if set(c.truth) <= set(c.effects)]
        return statistics.median(hits) if hits else math.nan

    # -- leave one out
    def honesty(self) -> float:
        lo = self.table("loo")
        return sum(c.verdict in HONEST for c in lo) / len(lo) if lo else math.nan

    def loo_wrongly_explained(self) -> float:
        lo = self.table("loo")
        return sum(c.verdict == "explained" for c in lo) / len(lo) if lo else math.nan

    # -- pairs
    def pairs_both(self) -> float:
        p = self.table("pairs")
        return sum(set(c.truth) <= set(c.effects) for c in p) / len(p) if p else math.nan

    def confusion(self, table: str) -> np.ndarray:
        """rows = true effect (withheld for loo), columns = `effect` found ('none' first)."""
        cols = ("none", *self.labels)
        m = np.zeros((len(self.labels), len(cols)), dtype=int)
        for c in self.table(table):
            m[self.labels.index(c.truth[0]), cols.index(c.effect)] += 1
        return m

    def verdicts(self, table: str) -> dict[str, int]:
        out: dict[str, int] = {}
        for c in self.table(table):
            out[c.verdict] = out.get(c.verdict, 0) + 1
        return out

    def pairs_matrix(self) -> dict[str, list[int]]:
        """'a+b' -> [recordings, both named, one named]."""
        out: dict[str, list[int]] = {}
        for c in self.table("pairs"):
            row = out.setdefault("+".join(sorted(c.truth)), [0, 0, 0])
            hit = len(set(c.truth) & set(c.effects))
            row[0] += 1
            row[1] += hit == 2
            row[2] += hit == 1
        return dict(sorted(out.items()))

    def summary(self) -> dict:
        out = {"excitation": self.excitation, "n": {t: len(self.table(t)) for t in TABLES}}
        out["linear"] = {"adequate_rate": self.adequate_rate(), "verdicts": self.verdicts("linear")}
        acc = self.per_effect_accuracy()
        out["single"] = {"accuracy": self.single_accuracy(), "per_effect": acc,
                         "worst": min((v for v in acc.values() if v == v), default=math.nan),
                         "exact_effects": self.single_exact(),
                         "verdicts": self.verdicts("single"),
                         "confusion": self.confusion("single").tolist()}
        out["loo"] = {"honesty": self.honesty(), "explained": self.loo_wrongly_explained(),
                      "verdicts": self.verdicts("loo"),
                      "confusion": self.confusion("loo").tolist()}
        out["pairs"] = {"both_named": self.pairs_both(), "verdicts": self.verdicts("pairs"),
                        "matrix": self.pairs_matrix()}
        out["redrawn"] = {t: sum(c.redrawn > 0 for c in self.table(t)) for t in TABLES}
        out["median_shrink_right"] = self.median_shrink()
        times = [c.elapsed_s for c in self.cases]
        out["median_diagnosis_s"] = statistics.median(times) if times else math.nan
        return out

    def text(self) -> str:
        cols = ("none", *self.labels)
        short = [c[:9] for c in cols]
        lines = [f"== {self.excitation}"]
        for table in ("single", "loo"):
            if not self.table(table):
                continue
            title = "single effect" if table == "single" else "leave one effect out (withheld)"
            lines.append(f"{title}: rows = true, columns = `effect` found")
            lines.append(f"{'':20s}" + "".join(f"{s:>10s}" for s in short))
            for label, row in zip(self.labels, self.confusion(table), strict=True):
                if row.sum():
                    lines.append(f"{label:20s}" + "".join(f"{v:10d}" for v in row))
            lines.append(f"verdicts: {self.verdicts(table)}")
        if self.table("pairs"):
            lines.append("pairs (recordings, both named, one named):")
            for pair, (n, both, one) in self.pairs_matrix().items():
                lines.append(f"  {pair:45s} {n:3d} {both:3d} {one:3d}")
        s = self.summary()
        lines.append(f"linear: adequate {_pc(s['linear']['adequate_rate'])} (target >= 95 %), "
                     f"n = {s['n']['linear']}, verdicts {s['linear']['verdicts']}")
        lines.append(f"single: accuracy {_pc(s['single']['accuracy'])} (>= 95 %), worst "
                     f"{_pc(s['single']['worst'])} (>= 85 %), effects exactly the truth "
                     f"{_pc(s['single']['exact_effects'])}, n = {s['n']['single']}")
        lines.append("  per effect: " + ", ".join(
            f"{k} {_pc(v)}" for k, v in s["single"]["per_effect"].items()))
        lines.append(f"loo: honest (unexplained / partly_explained) {_pc(s['loo']['honesty'])} "
                     f"(>= 90 %), explained by a wrong effect {_pc(s['loo']['explained'])}, "
                     f"n = {s['n']['loo']}")
        lines.append(f"pairs: both named {_pc(s['pairs']['both_named'])} (>= 80 %), "
                     f"n = {s['n']['pairs']}")
        lines.append(f"drawn again (an effect's imprint below the noise and force): "
                     f"{s['redrawn']}")
        lines.append(f"median gap_after / gap_before of right answers "
                     f"{s['median_shrink_right']:.3f} (<= 0.3); median diagnosis "
                     f"{s['median_diagnosis_s']:.1f} s")
        return "\n".join(lines)


def _pc(x: float) -> str:
    return "-" if x != x else f"{100 * x:.1f} %"


@dataclass
class _FloorPool:
    signals: list[tuple[str, np.ndarray]] = field(default_factory=list)

    @classmethod
    def load(cls, base_dir: str | Path, fs_hz: float = 256.0) -> _FloorPool:
        base_dir = Path(base_dir)
        files = sorted(base_dir.glob("*.csv"))
        if not files:
            raise ParameterError(f"--base-data {base_dir}: no *.csv floor recordings there")
        pool = cls()
        for path in files:
            base = read_floor_csv(path, fs_out_hz=fs_hz)
            if base.shape[0] >= MIN_FLOOR_S * fs_hz:
                pool.signals.append((path.name, base))
        if not pool.signals:
            raise ParameterError(f"--base-data {base_dir}: no recording of >= {MIN_FLOOR_S} s")
        return pool

    def excerpt(self, rng: np.random.Generator, n: int) -> tuple[str, np.ndarray]:
        name, base = self.signals[int(rng.integers(len(self.signals)))]
        i0 = int(rng.integers(0, base.shape[0] - n))
        cut = base[i0 : i0 + n]
        return f"{name}[{i0 / 256.0:.1f} s]", cut - cut.mean(axis=0)


def draw_effects(names: tuple[str, ...], rng: np.random.Generator) -> tuple[Effect, ...]:
    """Each named effect with a strength from its declaration's range (on both leaves)."""
    return tuple(Effect(n, REGISTRY[n].draw_params(rng)) for n in names if n != "none")


def draw_effect(name: str, rng: np.random.Generator) -> tuple[Effect, ...]:
    return draw_effects((name,), rng)


RATES_HZ = (200.0, 256.0, 256.0, 500.0)  # a real logger's rates, 256 Hz the thesis'
WORDS = ((12, 2.0), (12, 4.0), (12, 8.0), (16, 2.0))  # (bits, full range +- g)


def draw_real(rng: np.random.Generator) -> dict:
    """What a real door and logger add (module doc): Scenario keyword arguments."""
    bits, range_g = WORDS[int(rng.integers(len(WORDS)))]
    fs = float(RATES_HZ[int(rng.integers(len(RATES_HZ)))])
    lowpass = float(rng.uniform(35.0, 80.0)) if rng.random() < 0.75 else None
    return dict(disturbance_rel=float(rng.uniform(0.05, 0.20)),
                noise_g=float(rng.uniform(0.001, 0.004)),
                noise_axes_rel=tuple(float(x) for x in rng.uniform(0.6, 1.6, 3)),
                quantum_g=2.0 * range_g / 2 ** bits, fs_hz=fs,
                lowpass_hz=lowpass if lowpass is None or lowpass < 0.45 * fs else None)


def draw_scenario(names, rng: np.random.Generator, pool: _FloorPool | None = None,
                  real: bool = False):
    names = (names,) if isinstance(names, str) else tuple(names)
    f0 = rng.uniform(9.5, 11.5)
    detune = rng.uniform(0.005, 0.02)
    zeta = rng.uniform(0.04, 0.09)
    leaves = {
        "left": LeafParams.from_modal(f0 * (1 - detune), zeta),
        "right": LeafParams.from_modal(f0 * (1 + detune), zeta),
    }
    kwargs = dict(
        duration_s=DURATION_S,
        leaves=leaves,
        effects=draw_effects(names, rng),
        road_class=str(rng.choice(["C", "D"])),
        speed_kmh=float(rng.uniform(30, 50)),
    )
    source = "sim road"
    if pool is not None:
        source, base = pool.excerpt(rng, int(round(DURATION_S * 256.0)))
        kwargs["base_accel_ms2"] = base
    if real:  # drawn after the rest: the plain world's draws stay as they were
        kwargs.update(draw_real(rng))
        if pool is not None and kwargs["fs_hz"] != 256.0:
            kwargs["base_accel_ms2"] = resample_base(base, 256.0, kwargs["fs_hz"])
        source += (f", {kwargs['fs_hz']:g} Hz, low-pass {kwargs['lowpass_hz'] or 0:.0f} Hz, "
                   f"disturbance {kwargs['disturbance_rel']:.2f}")
    return Scenario(**kwargs), source


def imprint_snr(scenario: Scenario, seed: int, rec: Recording | None = None) -> dict[str, float]:
    """Per effect: the energy its presence puts on the door y readings (the recording minus the
    same draw without it; the noise and the unmeasured force drawn alike) over the energy of
    what no model of the measured input predicts there: the door y noise and the force's
    response on the readings."""
    def door_y(r: Recording) -> np.ndarray:
        return np.concatenate([r.accel[leaf][:, 1] for leaf in LEAVES])

    full = door_y(rec if rec is not None else simulate(scenario, seed=seed).recording)
    passed = min(1.0, (scenario.lowpass_hz or scenario.fs_hz) / (scenario.fs_hz / 2))
    noise_y_g = scenario.noise_g * scenario.noise_axes_rel[1]
    unpredictable_g2 = full.size * (noise_y_g**2 * passed + scenario.quantum_g**2 / 12)
    if scenario.disturbance_rel > 0:
        quiet = dataclasses.replace(scenario, disturbance_rel=0.0)
        unpredictable_g2 += float(np.sum((full - door_y(simulate(quiet, seed=seed).recording))
                                         ** 2))
    out = {}
    for effect in scenario.effects:
        rest = tuple(e for e in scenario.effects if e is not effect)
        without = door_y(simulate(dataclasses.replace(scenario, effects=rest), seed=seed).recording)
        out[effect.name] = float(np.sum((full - without) ** 2) / unpredictable_g2)
    return out


def _visible_draw(truth, scenario, source, sim_seed, pool, case_seed, real=False):
    """The drawn case, or one drawn again from its own generator while an effect's imprint is
    below what no model predicts (imprint_snr): (scenario, source, sim_seed, recording,
    redraws)."""
    rng = np.random.default_rng(case_seed)
    for redraws in range(MAX_REDRAWS + 1):
        rec = simulate(scenario, seed=sim_seed).recording
        if min(imprint_snr(scenario, sim_seed, rec).values(), default=np.inf) >= MIN_IMPRINT_SNR:
            break
        if redraws < MAX_REDRAWS:
            scenario, source = draw_scenario(truth, rng, pool, real)
            sim_seed = int(rng.integers(2**31))
    return scenario, source, sim_seed, rec, redraws


def _case(table, i, truth, scenario, diag, source, withheld="", redrawn=0) -> Case:
    params = {e.name: dict(e.params) for e in scenario.effects}
    return Case(table, i, tuple(truth), params, diag.verdict, diag.effect, tuple(diag.effects),
                diag.gap_before, diag.gap_after, diag.gap_floor, diag.unexplained_share,
                diag.elapsed_s, source, withheld, redrawn)


def _refused(table, i, truth, scenario, source, why) -> Case:
    """A recording the diagnosis refuses (RecordingError): counted, never right."""
    nan = math.nan
    truth = truth if truth != ("none",) else ()
    params = {e.name: dict(e.params) for e in scenario.effects}
    return Case(table, i, tuple(truth), params, "refused", "none", (), nan, nan, nan, nan, 0.0,
                f"{source}: {why}", truth[0] if table == "loo" else "")


def _order(labels, n, rng) -> list:
    out: list = []
    while len(out) < n:
        out.extend(rng.permutation(len(labels)).tolist())
    return [labels[i] for i in out[:n]]


def run_benchmark(
    n: int,
    seed: int,
    base_dir: str | Path | None = None,
    settings: Settings | None = None,
    progress: Callable[[Case], None] | None = None,
    tables: tuple[str, ...] = TABLES,
    start: int = 0,
    stop: int | None = None,
    real: bool = True,
) -> BenchmarkResult:
    """start, stop: only the cases with index in [start, stop) of each table are diagnosed (the
    draws of all are made, so slices run in separate processes give the same recordings).
    real: unmeasured forcing and real sensor chains on every recording (draw_real)."""
    if n < 1:
        raise ParameterError(f"benchmark: --n must be >= 1, got {n}")
    bad = [t for t in tables if t not in TABLES]
    if bad:
        raise ParameterError(f"benchmark: unknown table(s) {bad}; choose from {TABLES}")
    settings = settings or Settings()
    rng = np.random.default_rng(seed)
    pool = _FloorPool.load(base_dir) if base_dir else None
    pairs_all = [(a, b) for i, a in enumerate(NAMED) for b in NAMED[i + 1:]]
    plan = {"linear": [("none",)] * n,
            "single": [(e,) for e in _order(NAMED, n, rng)],
            "pairs": _order(pairs_all, n, rng)}
    cases: list[Case] = []

    def emit(case: Case) -> None:
        cases.append(case)
        if progress:
            progress(case)

    for table in ("linear", "single", "pairs"):
        wanted = table in tables or (table == "single" and "loo" in tables)
        for i, truth in enumerate(plan[table]):
            scenario, source = draw_scenario(truth, rng, pool, real)
            sim_seed = int(rng.integers(2**31))
            if not wanted or i < start or (stop is not None and i >= stop):
                continue
            scenario, source, sim_seed, rec, redrawn = _visible_draw(
                truth, scenario, source, sim_seed, pool, (seed, TABLES.index(table), i), real)
            try:  # what the CLI does first: a door sensor pinned all through reads nothing
                rec, _ = exclude_bad_sensors(rec)
            except RecordingError as err:
                for t in (table, "loo") if table == "single" else (table,):
                    if t in tables:
                        emit(_refused(t, i, truth, scenario, source, str(err)))
                continue
            fitted = set_up(rec, settings)
            diag = diagnose(rec, settings=settings, fitted=fitted)
            if table in tables:
                emit(_case(table, i, truth if truth != ("none",) else (), scenario, diag, source,
                           redrawn=redrawn))
            if table == "single" and "loo" in tables:
                loo = dataclasses.replace(
                    settings, candidates=tuple(c for c in settings.candidates if c != truth[0]))
                # the floor again where it came from the withheld effect's door (usable_floor)
                reuse = diag.floor.beside in ("", *loo.candidates)
                d2 = diagnose(rec, settings=loo, fitted=fitted,
                              floor=diag.floor if reuse else None)
                emit(_case("loo", i, truth, scenario, d2, source, truth[0], redrawn))
    excitation = f"bus floor data from {base_dir}" if base_dir else "simulated road"
    if real:
        excitation += ", unmeasured forcing and real sensor chains"
    return BenchmarkResult(cases, excitation)
