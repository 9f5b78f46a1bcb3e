"""The change detector on simulated fleets (truth known): wear is found after it starts, healthy
doors stay quiet, and wide estimate intervals are not mistaken for change."""

import json

import numpy as np

from busdoor_ros.core.fleet.simfleet import DOORS, plan_fleet, synthetic_rows
from busdoor_ros.core.fleet.trend import trend


def _split(plan):
    wearing = {(b, d): t for b, ds in plan.doors.items() for d, t in ds.items()
               if t.wear_start_day is not None}
    return wearing, len(plan.doors) * len(DOORS) - len(wearing)


def test_wear_found_after_it_starts_and_healthy_doors_quiet():
    plan = plan_fleet(buses=40, days=45, per_day=2, seed=123, wear=12)
    result = trend(synthetic_rows(plan, f0_ci_rel=0.002, zeta_ci_rel=0.02, seed=7))
    wearing, n_healthy = _split(plan)
    first_day = result.series[0].days[0]
    found = {}
    for a in result.alarms:
        if (a.bus, a.door) in wearing:
            found.setdefault((a.bus, a.door), []).append(a)
    false = {(a.bus, a.door) for a in result.alarms} - set(wearing)
    assert len(false) <= 0.02 * n_healthy + 1e-9
    assert len(found) >= 0.95 * len(wearing)
    for key, alarms in found.items():
        truth = wearing[key]
        for a in alarms:
            assert (a.alarmed_on - first_day).days >= truth.wear_start_day  # never before wear
            if a.quantity == "f0":
                assert a.change_rel < 0  # wear lowers f0 ...
                assert abs(a.change_rel) < truth.f0_drop_rel * 1.5  # ... by about the truth's
            else:
                assert a.change_rel > 0  # and raises zeta


def test_wide_intervals_are_not_change():
    plan = plan_fleet(buses=30, days=40, per_day=2, seed=5, wear=0)
    noisy = synthetic_rows(plan, f0_ci_rel=0.05, zeta_ci_rel=0.3, seed=9)  # sd 2.5 % / 15 %
    result = trend(noisy)
    assert len({(a.bus, a.door) for a in result.alarms}) <= 1
    wander = [s.wander_rel for s in result.series if s.quantity == "f0"]
    assert np.median(wander) < 0.01  # the intervals, not an inflated wander, absorbed the noise


def test_alarms_json_has_exactly_the_issue_keys():
    plan = plan_fleet(buses=3, days=30, per_day=1, seed=2, wear=2)
    result = trend(synthetic_rows(plan, 0.002, 0.02, seed=1))
    assert result.alarms
    for a in result.alarms:
        entry = json.loads(json.dumps(a.as_json()))
        assert set(entry) == {"bus", "door", "quantity", "since", "change_rel", "confidence"}
        assert entry["quantity"] in ("f0", "zeta") and 0 <= entry["confidence"] <= 1
