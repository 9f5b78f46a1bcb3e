"""A model judged on the held-out blocks: a frozen value the search keeps and compares."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from busdoor_ros.core.gap import metrics
from busdoor_ros.core.gap.fits import Fit, Term
from busdoor_ros.core.gap.prepare import GapData


@dataclass(frozen=True, eq=False)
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


def score(key, fit: Fit, meas, prediction: dict, judge: GapData, split,
          ref: dict | None = None) -> Candidate:
    """The model's held-out residual against what the sensors read (`judge`), over the raw
    recording's door energy (`ref`: one denominator for every model)."""
    res = metrics.residual(judge, prediction, split, ref=ref)
    return Candidate(tuple(key), fit, tuple(meas), res.gap(), res.block_energies(split), res,
                     gap_diff=res.diff_gap(), diff_block_energy=res.diff_block_energies(split))


def infeasible(key, none: Candidate, fit: Fit | None = None, screened: bool = False) -> Candidate:
    """A model that could not be fitted (or diverges, or was screened out): it keeps the
    baseline's gap."""
    return Candidate(tuple(key), none.fit if fit is None else fit, (), none.gap,
                     none.block_energy, None, feasible=fit is not None and fit.feasible,
                     screened=screened, gap_diff=none.gap_diff,
                     diff_block_energy=none.diff_block_energy)
