"""Benchmark scoring: confusion matrix, accuracy, false alarms, median shrink (no diagnosis)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from busdoor_ros.core.gap import EFFECTS
from busdoor_ros.core.gap.benchmark import BenchmarkResult, Case, draw_effect
from busdoor_ros.core.sim import EFFECT_RANGES


def _case(i, truth, found, shrink):
    return Case(i, truth, {}, found, 1.0, shrink, shrink, 0.1, "test")


def test_scores():
    cases = [
        _case(0, "none", "none", 1.0),
        _case(1, "none", "impacts", 0.9),  # a false alarm
        _case(2, "impacts", "impacts", 0.2),
        _case(3, "impacts", "cubic_stiffness", 0.6),
        _case(4, "tonal_force", "tonal_force", 0.01),
    ]
    r = BenchmarkResult(cases)
    m = r.confusion()
    assert m.sum() == 5 and np.trace(m) == 3
    assert m[EFFECTS.index("impacts"), EFFECTS.index("cubic_stiffness")] == 1
    assert r.accuracy == pytest.approx(0.6)
    assert r.false_alarm_rate == pytest.approx(0.5)
    assert r.per_effect_accuracy()["impacts"] == pytest.approx(0.5)
    assert math.isnan(r.per_effect_accuracy()["coupled_leaf"])
    assert r.median_shrink == pytest.approx(np.median([0.2, 0.01]))  # correct finds, not none
    assert "confusion matrix" in r.table() and "false alarms" in r.table()


def test_drawn_strengths_stay_in_the_simulator_ranges():
    rng = np.random.default_rng(0)
    for name in EFFECTS[1:]:
        for _ in range(20):
            (effect,) = draw_effect(name, rng)
            for key, (lo, hi) in EFFECT_RANGES[name].items():
                assert lo <= effect.params[key] <= hi
    assert draw_effect("none", rng) == ()
