"""Benchmark scoring: the tables' figures from hand-made cases (no diagnosis)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from busdoor_ros.core.effects import NAMED, REGISTRY
from busdoor_ros.core.gap.benchmark import (
    BenchmarkResult,
    Case,
    _visible_draw,
    draw_effects,
    imprint_snr,
)
from busdoor_ros.core.sim import Effect, LeafParams, Scenario, simulate


def _case(table, truth, verdict, effects, before=1.0, after=0.5, withheld=""):
    effects = tuple(effects)
    return Case(table, 0, tuple(truth), {}, verdict, effects[0] if effects else "none", effects,
                before, after, 0.01, 0.0, 0.1, "test", withheld)


def test_scores():
    cases = [
        _case("linear", (), "adequate", ()),
        _case("linear", (), "unexplained", ()),  # a false alarm
        _case("single", ("impacts",), "explained", ("impacts",), after=0.2),
        _case("single", ("impacts",), "partly_explained", ("cubic_stiffness",), after=0.6),
        _case("single", ("tonal_force",), "explained", ("tonal_force", "impacts"), after=0.01),
        _case("loo", ("impacts",), "partly_explained", ("cubic_stiffness",), withheld="impacts"),
        _case("loo", ("tonal_force",), "explained", ("coupled_leaf",), withheld="tonal_force"),
        _case("pairs", ("impacts", "tonal_force"), "explained", ("tonal_force", "impacts"),
              after=0.1),
        _case("pairs", ("impacts", "tonal_force"), "partly_explained", ("tonal_force",)),
    ]
    r = BenchmarkResult(cases)
    assert r.adequate_rate() == pytest.approx(0.5)
    assert r.single_accuracy() == pytest.approx(2 / 3)
    assert r.single_exact() == pytest.approx(1 / 3)  # tonal came with an extra effect
    acc = r.per_effect_accuracy()
    assert acc["impacts"] == pytest.approx(0.5) and acc["tonal_force"] == 1.0
    assert math.isnan(acc["coupled_leaf"])
    assert r.honesty() == pytest.approx(0.5) and r.loo_wrongly_explained() == pytest.approx(0.5)
    assert r.pairs_both() == pytest.approx(0.5)
    assert r.pairs_matrix() == {"impacts+tonal_force": [2, 1, 1]}
    # right answers: single impacts (0.2), single tonal (0.01), the pair named in full (0.1)
    assert r.median_shrink() == pytest.approx(np.median([0.2, 0.01, 0.1]))
    m = r.confusion("single")
    assert m.sum() == 3 and m[NAMED.index("impacts"), 1 + NAMED.index("cubic_stiffness")] == 1
    text = r.text()
    assert "leave one effect out" in text and "pairs" in text


def test_drawn_strengths_stay_in_the_registry_ranges():
    rng = np.random.default_rng(0)
    for name in NAMED:
        for _ in range(20):
            (effect,) = draw_effects((name,), rng)
            for key, (lo, hi) in REGISTRY[name].ranges.items():
                v = effect.params[key]
                # an effect with its own draw may give the range's magnitudes either sign
                signed = REGISTRY[name].draw is not None and lo >= 0
                assert lo <= (abs(v) if signed else v) <= hi, (name, key, v)
    assert draw_effects(("none",), rng) == ()
    # the delay is drawn as a lag or a lead of 5-12 ms
    delays = [draw_effects(("sensor_delay",), rng)[0].params["delay_s"] for _ in range(200)]
    assert min(delays) < 0 < max(delays) and min(abs(d) for d in delays) >= 0.005


def test_an_effect_that_leaves_no_imprint_is_not_a_case():
    """A clip level above every door reading changes no sample: imprint 0, so the case is drawn
    again; a clip a little above the door's rms pins many samples, far above the noise."""
    door = LeafParams.from_modal(10.4, 0.06)
    base = Scenario(duration_s=10.0, leaves={"left": door, "right": door})
    peak_g = max(np.abs(simulate(base, seed=1).recording.accel[leaf][:, 1]).max()
                 for leaf in ("left", "right"))
    high = dataclasses.replace(base, effects=(Effect("sensor_clipping",
                                                     {"full_scale_g": 2 * peak_g}),))
    assert imprint_snr(high, seed=1) == {"sensor_clipping": 0.0}
    low = dataclasses.replace(base, effects=(Effect("sensor_clipping",
                                                    {"full_scale_g": 0.5 * peak_g}),))
    assert imprint_snr(low, seed=1)["sensor_clipping"] > 10
    scenario, _, seed, _, redraws = _visible_draw(("sensor_clipping",), high, "test", 1, None, 0)
    assert redraws >= 1 and imprint_snr(scenario, seed)["sensor_clipping"] >= 1.0
