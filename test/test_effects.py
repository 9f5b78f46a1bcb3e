"""The effect registry: one declaration per effect, read by the simulator, fitter, CLI, docs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from busdoor_ros.cli import main as cli_main
from busdoor_ros.core.effects import NAMED, REGISTRY, effects_table
from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.recording import read_csv
from busdoor_ros.core.sim import Effect

DOCS = Path(__file__).resolve().parents[1] / "docs" / "effects.md"


def test_every_declaration_holds_what_its_readers_call():
    """The simulator, fitter and docs call these fields per kind: a declaration lacking one
    would fail only when that effect is first simulated or fitted."""
    for name, spec in REGISTRY.items():
        assert spec.name == name and spec.kind in ("none", "force", "measurement")
        if name == "none":
            continue
        assert spec.term and spec.fitted
        for key, p in spec.params.items():
            assert p.unit, (name, key)  # units in every declaration
        if spec.kind == "force":
            assert spec.force_text is not None and spec.variants is not None
        else:
            assert spec.measure is not None and spec.estimate is not None
            assert (spec.undo is not None) or (spec.forward is not None)


def test_weak_ends_and_draws_are_valid_effects():
    rng = np.random.default_rng(1)
    for name in NAMED:
        spec = REGISTRY[name]
        Effect(name, spec.weak_params())
        for _ in range(10):
            Effect(name, spec.draw_params(rng))


def test_checks_reject_unphysical_values():
    with pytest.raises(ParameterError, match="delay_s"):
        Effect("sensor_delay", {"delay_s": 0.5})
    with pytest.raises(ParameterError, match="full_scale_g"):
        Effect("sensor_clipping", {"full_scale_g": -1.0})
    with pytest.raises(ParameterError, match="tilt"):
        Effect("sensor_misalignment", {"tilt_z_rad": 1.0})
    with pytest.raises(ParameterError, match="required"):
        Effect("stiffness_step", {"dk_rel": -0.2})


def test_docs_table_is_the_registry():
    """docs/effects.md holds effects_table() verbatim: the docs read the declarations."""
    assert effects_table() in DOCS.read_text()


# every named effect at the weak end of its range: the CLI takes each name and parameter of
# the registry; within a 4 s record the step comes at 2 s and clipping flattens tops at 0.07 g
SHORT = {"stiffness_step": {"t_step_s": 2.0}, "sensor_clipping": {"full_scale_g": 0.07}}
CLI_CASES = [(n, {**REGISTRY[n].weak_params(), **SHORT.get(n, {})}) for n in NAMED]


@pytest.mark.parametrize("name,params", CLI_CASES, ids=[n for n, _ in CLI_CASES])
def test_simulate_cli_takes_every_effect(tmp_path, capsys, name, params):
    out, truth = tmp_path / "sim.csv", tmp_path / "truth.json"
    args = ["simulate", "--seed", "2", "--duration", "4", "--effect", name, "--csv", str(out),
            "--truth", str(truth)]
    for k, v in params.items():
        args += ["--set", f"{k}={v}"]
    assert cli_main(args) == 0
    rec = read_csv(out)
    t = json.loads(truth.read_text())
    assert t["effects"][0]["name"] == name
    for k, v in params.items():
        assert t["effects"][0]["params"][k] == pytest.approx(v)
    if name == "sensor_clipping":  # flat tops at the full scale, both signs
        for door in ("left", "right"):
            y = rec.accel[door][:, 1]
            assert np.max(np.abs(y)) <= 0.07 + 1e-12
            assert np.sum(np.abs(y) >= 0.07 - 1e-9) > 5


def test_a_saturating_door_sensor_is_diagnosed_not_excluded():
    """Heavy clipping repeats the flat tops in over half of the steps (the quality check's
    'stuck'); the gap keeps such a sensor, since sensor_clipping models it."""
    from busdoor_ros.core.gap.diagnose import exclude_bad_sensors
    from busdoor_ros.core.quality import sensor_problems
    from busdoor_ros.core.sim import Scenario, simulate

    clip = (Effect("sensor_clipping", {"full_scale_g": 0.06}),)
    rec = simulate(Scenario(duration_s=20.0, road_class="D", effects=clip), seed=1).recording
    problems = sensor_problems(rec)
    assert set(problems) == {"left", "right"}
    assert all(why.startswith("stuck: y") for why in problems.values())
    kept, excluded = exclude_bad_sensors(rec)
    assert excluded == {} and set(kept.sensors) == {"portal", "left", "right"}
