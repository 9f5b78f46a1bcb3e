"""Gap diagnosis against the simulator's ground truth: each effect found, none not claimed,
held-out blocks disjoint from training, parameters near the truth."""

from __future__ import annotations

import numpy as np
import pytest

from busdoor_ros.core.errors import ParameterError, RecordingError
from busdoor_ros.core.gap import EFFECTS, Settings, diagnose
from busdoor_ros.core.gap.split import split_blocks
from busdoor_ros.core.recording import G_MS2, Recording
from busdoor_ros.core.sim import EFFECT_RANGES, Effect, Scenario, simulate

DURATION_S = 30.0
SETTINGS = Settings(n_blocks=6)


def _clear(name: str) -> dict[str, float]:
    """A clear strength: 70 % of the way up the simulator's 'noticeable' range."""
    return {k: lo + 0.7 * (hi - lo) for k, (lo, hi) in EFFECT_RANGES[name].items()}


@pytest.fixture(scope="module")
def cases():
    out = {}
    for i, name in enumerate(EFFECTS):
        params = _clear(name) if name != "none" else {}
        if name == "tonal_force":
            params["freq_hz"] = 23.0
        effects = (Effect(name, params),) if name != "none" else ()
        sim = simulate(Scenario(duration_s=DURATION_S, effects=effects), seed=100 + i)
        out[name] = (sim, diagnose(sim.recording, settings=SETTINGS), params)
    return out


@pytest.mark.parametrize("name", EFFECTS)
def test_effect_found_and_gap_shrinks(cases, name):
    sim, diag, _ = cases[name]
    assert diag.effect == name, [(c.name, round(c.gap, 5), c.significant) for c in diag.ranking]
    if name == "none":
        # A linear door: no effect may lower the held-out gap by the margin in enough blocks,
        # and what is left is sensor noise (white, noise_g on every axis) over the door energy.
        assert not any(c.significant for c in diag.ranking if c.name != "none")
        door_var = min(np.var(sim.recording.axis_ms2(d)) for d in sim.truth.f0_hz)
        noise_var = (Scenario().noise_g * G_MS2) ** 2
        assert diag.gap_before < 20 * noise_var / door_var  # door + portal noise through |H|
    else:
        assert diag.gap_after < 0.5 * diag.gap_before


def test_baseline_recovers_the_leaves(cases):
    sim, diag, _ = cases["none"]
    for leaf, truth in sim.truth.leaves.items():
        b = diag.chosen.to_json()["baseline"][leaf]
        assert b["f0_hz"] == pytest.approx(truth.f0_hz, rel=0.005)
        assert b["zeta"] == pytest.approx(truth.zeta, rel=0.05)


# fitted effect parameter -> relative tolerance against the simulator's truth
PARAM_TOL = {
    "cubic_stiffness": ("k3_n_per_m3", 0.3),
    "coulomb_friction": ("f_c_n", 0.3),
    "stiffness_drift": ("dk_rel", 0.2),
    "tonal_force": ("f_n", 0.1),
    "coupled_leaf": ("k_c_n_per_m", 0.3),
    "impacts": ("gap_m", 0.5),
}


@pytest.mark.parametrize("name", sorted(PARAM_TOL))
def test_effect_parameter_near_truth(cases, name):
    _, diag, truth = cases[name]
    key, tol = PARAM_TOL[name]
    assert diag.chosen.params[key] == pytest.approx(truth[key], rel=tol)
    if name == "tonal_force":
        assert diag.chosen.params["freq_hz"] == pytest.approx(23.0, abs=0.01)


def test_none_is_not_claimed_on_linear_recordings():
    for seed in (7,):  # the module's 'none' case is a second one
        sim = simulate(Scenario(duration_s=DURATION_S, road_class="D"), seed=seed)
        assert diagnose(sim.recording, settings=SETTINGS).effect == "none"


@pytest.mark.parametrize("n_blocks,guard_s", [(6, 1.0), (8, 1.0), (10, 0.5)])
def test_held_out_never_overlaps_training(n_blocks, guard_s):
    fs = 256.0
    n = int(60 * fs)
    s = split_blocks(n, fs, n_blocks, guard_s)
    train, held = s.mask("train"), s.mask("held_out")
    assert not np.any(train & held)
    assert len(s.held_out) == n_blocks // 2 and train.any() and held.any()
    # no training sample within guard_s of a held-out sample (the filters' memory)
    guard = int(round(guard_s * fs))
    t_idx, h_idx = np.flatnonzero(train), np.flatnonzero(held)
    nearest = np.min(np.abs(t_idx[:, None] - h_idx[None, ::64]), axis=1)
    assert nearest.min() >= guard - 64
    for i0, i1 in s.train:
        for j0, j1 in s.held_out:
            assert i1 <= j0 - guard or i0 >= j1 + guard


def test_where_shares_and_splits(cases):
    _, diag, _ = cases["tonal_force"]
    for kind in ("band", "window", "sensor_axis", "amplitude"):
        parts = diag.splits[kind]
        assert sum(p["share"] for p in parts) == pytest.approx(1.0, abs=0.02), kind
    bands = [w for w in diag.where if w["kind"] == "band"]
    lo, hi = bands[0]["range"]
    assert lo <= 23.0 <= hi  # the unmodelled tone is where the gap lies
    assert diag.splits["band"][-1]["range"][1] == pytest.approx(128.0)


def test_impacts_gap_lies_at_large_amplitude(cases):
    _, diag, _ = cases["impacts"]
    amp = diag.splits["amplitude"]
    assert amp[-1]["share"] > amp[-1]["sample_fraction"]  # the top bin holds more than its share


def test_thesis_baseline_gap_is_larger(cases):
    sim, _, _ = cases["none"]
    diag = diagnose(sim.recording, baseline="thesis", settings=Settings(n_blocks=6, candidates=()))
    assert diag.baseline == "thesis"
    assert diag.gap_before > 0.5  # no portal input: most of the door motion is unexplained
    assert diag.gap_base < 0.1 * diag.gap_before


def test_bad_input_is_a_clear_error():
    t = np.arange(256 * 30) / 256.0
    door_only = Recording(t, {"left": np.zeros((t.size, 3))}, "g", "x.csv")
    with pytest.raises(RecordingError, match="portal"):
        diagnose(door_only)
    short = Recording(t[:256 * 5], {s: np.zeros((256 * 5, 3)) for s in ("portal", "left")}, "g")
    with pytest.raises(RecordingError, match="too short"):
        diagnose(short)
    with pytest.raises(ParameterError, match="baseline"):
        diagnose(short, baseline="nope")
