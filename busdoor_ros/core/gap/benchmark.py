"""Withheld-effect benchmark: simulate recordings with one hidden effect each, diagnose, score.

Each case draws one effect (the names cycle through EFFECTS in a shuffled order, so every effect
gets n // 7 or n // 7 + 1 cases), its strength uniformly from the simulator's EFFECT_RANGES, and
random door parameters (f0 9.5-11.5 Hz with the leaves detuned by 0.5-2 %, zeta 0.04-0.09), road
class C or D at 30-50 km/h. With base_dir, the portal motion is instead a random 52.836 s excerpt
of a real bus floor recording (busdoor_ros.core.sim.read_floor_csv: resampled to 256 Hz, its
horizontal y axis as portal y). The diagnosis sees only the recording.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.gap.candidates import EFFECTS
from busdoor_ros.core.gap.diagnose import Settings, diagnose
from busdoor_ros.core.sim import (
    EFFECT_RANGES,
    Effect,
    LeafParams,
    Scenario,
    read_floor_csv,
    simulate,
)

DURATION_S = 52.836  # the thesis' record length
MIN_FLOOR_S = 60.0  # floor recordings shorter than this are not used


@dataclass
class Case:
    index: int
    truth: str
    params: dict[str, float]
    found: str
    gap_before: float
    gap_after: float
    shrink: float
    elapsed_s: float
    source: str
    in_sample: str = ""  # the peer: the same fits judged on their training residual only


@dataclass
class BenchmarkResult:
    cases: list[Case]
    labels: tuple[str, ...] = EFFECTS
    excitation: str = "simulated road"

    def confusion(self) -> np.ndarray:
        """rows = true effect, columns = found effect (order of `labels`)."""
        m = np.zeros((len(self.labels), len(self.labels)), dtype=int)
        for c in self.cases:
            m[self.labels.index(c.truth), self.labels.index(c.found)] += 1
        return m

    @property
    def accuracy(self) -> float:
        return sum(c.truth == c.found for c in self.cases) / max(1, len(self.cases))

    @property
    def in_sample_accuracy(self) -> float:
        """Accuracy of the peer decision (training residual, same margin, no held-out)."""
        return sum(c.truth == c.in_sample for c in self.cases) / max(1, len(self.cases))

    @property
    def in_sample_false_alarm_rate(self) -> float:
        nones = [c for c in self.cases if c.truth == "none"]
        return sum(c.in_sample != "none" for c in nones) / len(nones) if nones else math.nan

    def per_effect_accuracy(self) -> dict[str, float]:
        out = {}
        for label in self.labels:
            mine = [c for c in self.cases if c.truth == label]
            out[label] = sum(c.found == label for c in mine) / len(mine) if mine else math.nan
        return out

    @property
    def false_alarm_rate(self) -> float:
        nones = [c for c in self.cases if c.truth == "none"]
        return sum(c.found != "none" for c in nones) / len(nones) if nones else math.nan

    @property
    def median_shrink(self) -> float:
        """Median gap_after / gap_before over the correctly found effects (not `none`)."""
        hits = [c.shrink for c in self.cases if c.truth == c.found and c.truth != "none"]
        return statistics.median(hits) if hits else math.nan

    def summary(self) -> dict:
        return {
            "excitation": self.excitation,
            "n": len(self.cases),
            "labels": list(self.labels),
            "confusion": self.confusion().tolist(),
            "accuracy": self.accuracy,
            "per_effect_accuracy": self.per_effect_accuracy(),
            "false_alarm_rate": self.false_alarm_rate,
            "median_shrink": self.median_shrink,
            "in_sample_accuracy": self.in_sample_accuracy,
            "in_sample_false_alarm_rate": self.in_sample_false_alarm_rate,
            "median_diagnosis_s": statistics.median(c.elapsed_s for c in self.cases),
        }

    def table(self) -> str:
        """The confusion matrix and the scores as plain text."""
        short = [lab[:10] for lab in self.labels]
        lines = [
            f"confusion matrix ({self.excitation}; rows = true, columns = found)",
            f"{'':18s}" + "".join(f"{s:>11s}" for s in short),
        ]
        for label, row in zip(self.labels, self.confusion(), strict=True):
            lines.append(f"{label:18s}" + "".join(f"{v:11d}" for v in row))
        acc = self.per_effect_accuracy()
        lines.append("")
        lines.append(f"accuracy          {100 * self.accuracy:6.1f} %  (n = {len(self.cases)})")
        for label in self.labels:
            n = sum(c.truth == label for c in self.cases)
            lines.append(f"  {label:16s}{100 * acc[label]:6.1f} %  (n = {n})")
        lines.append(
            f"false alarms      {100 * self.false_alarm_rate:6.1f} %  (none claimed as an effect)"
        )
        lines.append(
            f"median shrink     {self.median_shrink:8.3f}  (gap_after / gap_before, correct finds)"
        )
        return "\n".join(lines)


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


def draw_effect(name: str, rng: np.random.Generator) -> tuple[Effect, ...]:
    if name == "none":
        return ()
    params = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in EFFECT_RANGES[name].items()}
    return (Effect(name, params),)


def draw_scenario(name: str, rng: np.random.Generator, pool: _FloorPool | None = None):
    f0 = rng.uniform(9.5, 11.5)
    detune = rng.uniform(0.005, 0.02)
    zeta = rng.uniform(0.04, 0.09)
    leaves = {
        "left": LeafParams.from_modal(f0 * (1 - detune), zeta),
        "right": LeafParams.from_modal(f0 * (1 + detune), zeta),
    }
    effects = draw_effect(name, rng)
    kwargs = dict(
        duration_s=DURATION_S,
        leaves=leaves,
        effects=effects,
        road_class=str(rng.choice(["C", "D"])),
        speed_kmh=float(rng.uniform(30, 50)),
    )
    source = "sim road"
    if pool is not None:
        source, base = pool.excerpt(rng, int(round(DURATION_S * 256.0)))
        kwargs["base_accel_ms2"] = base
    return Scenario(**kwargs), source


def in_sample_choice(diag) -> str:
    """The peer decision: lowest TRAINING equation-error residual among the feasible candidates
    that lower it by the same margin; what one would pick without held-out data."""
    base = next(c for c in diag.ranking if c.name == "none").fit.train_rss
    margin = diag.settings.margin_rel
    ok = [
        c
        for c in diag.ranking
        if c.name != "none" and c.fit.feasible and c.fit.train_rss <= (1 - margin) * base
    ]
    return min(ok, key=lambda c: c.fit.train_rss).name if ok else "none"


def run_benchmark(
    n: int,
    seed: int,
    base_dir: str | Path | None = None,
    settings: Settings | None = None,
    progress: Callable[[Case], None] | None = None,
) -> BenchmarkResult:
    if n < 1:
        raise ParameterError(f"benchmark: --n must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    pool = _FloorPool.load(base_dir) if base_dir else None
    order: list[str] = []
    while len(order) < n:
        order.extend(rng.permutation(EFFECTS).tolist())
    order = order[:n]
    cases = []
    for i, name in enumerate(order):
        scenario, source = draw_scenario(name, rng, pool)
        sim = simulate(scenario, seed=int(rng.integers(2**31)))
        diag = diagnose(sim.recording, settings=settings)
        params = dict(scenario.effects[0].params) if scenario.effects else {}
        case = Case(
            i,
            name,
            params,
            diag.effect,
            diag.gap_before,
            diag.gap_after,
            diag.shrink,
            diag.elapsed_s,
            source,
            in_sample_choice(diag),
        )
        cases.append(case)
        if progress:
            progress(case)
    excitation = f"bus floor data from {base_dir}" if base_dir else "simulated road"
    return BenchmarkResult(cases, EFFECTS, excitation)
