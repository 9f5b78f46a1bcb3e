"""Gap diagnosis against the simulator's ground truth: each effect found, none not claimed,
held-out blocks disjoint from training, parameters near the truth, the noise floor against the
simulator's noise, verdicts, pairs and withheld effects."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from busdoor_ros.core.effects import EFFECT_NAMES, NAMED, spec
from busdoor_ros.core.effects.force import MASS_KG
from busdoor_ros.core.errors import ParameterError, RecordingError
from busdoor_ros.core.gap import Settings, diagnose
from busdoor_ros.core.gap import models as models_module
from busdoor_ros.core.gap.candidate import Candidate
from busdoor_ros.core.gap.fits import Fit, Term
from busdoor_ros.core.gap.floor import Floor, noise_levels, noise_psd, psd_rms
from busdoor_ros.core.gap.metrics import Residual
from busdoor_ros.core.gap.models import combo, evaluate, set_up, single
from busdoor_ros.core.gap.search import BlockNoise, judge, paired_z
from busdoor_ros.core.gap.split import split_blocks
from busdoor_ros.core.recording import G_MS2, Recording
from busdoor_ros.core.sim import (
    Effect,
    LeafParams,
    Scenario,
    read_floor_csv,
    simulate,
)

DURATION_S = 30.0
SETTINGS = Settings(n_blocks=6, combos=False, discovery=False)
# 30 s in 6 blocks: training spans 1-4.8, 11.7-14.5, 21.3-24.2 s; a step inside one is timed
STEP_TIME_S = 13.0


def _clear(name: str) -> dict[str, float]:
    """A clear strength: 70 % of the way up the registry's 'noticeable' range."""
    p = {k: lo + 0.7 * (hi - lo) for k, (lo, hi) in spec(name).ranges.items()}
    if name == "tonal_force":
        p["freq_hz"] = 23.0
    if name == "stiffness_step":
        p["t_step_s"] = STEP_TIME_S
    return p


@pytest.fixture(scope="module")
def cases():
    out = {}
    for i, name in enumerate(EFFECT_NAMES):
        params = _clear(name) if name != "none" else {}
        effects = (Effect(name, params),) if name != "none" else ()
        sim = simulate(Scenario(duration_s=DURATION_S, effects=effects), seed=100 + i)
        out[name] = (sim, diagnose(sim.recording, settings=SETTINGS), params)
    return out


@pytest.mark.parametrize("name", EFFECT_NAMES)
def test_effect_found_and_gap_shrinks(cases, name):
    sim, diag, _ = cases[name]
    assert diag.effect == name, [(c.name, round(c.gap, 5), c.significant) for c in diag.ranking]
    if name == "none":
        assert diag.verdict == "adequate" and diag.effects == ()
        # A linear door: no effect may lower the held-out gap by the margin in enough blocks,
        # and what is left is sensor noise (white, noise_g on every axis) over the door energy.
        assert not any(c.significant for c in diag.ranking if c.name != "none")
        door_var = min(np.var(sim.recording.axis_ms2(d)) for d in sim.truth.f0_hz)
        noise_var = (Scenario().noise_g * G_MS2) ** 2
        assert diag.gap_before < 20 * noise_var / door_var  # door + portal noise through |H|
    else:
        assert diag.gap_after < 0.5 * diag.gap_before
        assert diag.verdict in ("explained", "partly_explained") and diag.effects[0] == name
        assert 0.0 <= diag.unexplained_share < 0.5
        # a clear effect is the best model: a rival within the noise (the floor holds what no
        # model of the input predicts: stops beside a hardening spring) fits the blocks worse
        assert all(c.gap > diag.gap_after for c in diag.alternatives), [
            (c.names, c.gap) for c in diag.alternatives]


def test_baseline_recovers_the_leaves(cases):
    sim, diag, _ = cases["none"]
    for leaf, truth in sim.truth.leaves.items():
        b = diag.base.baseline_json()[leaf]
        assert b["f0_hz"] == pytest.approx(truth.f0_hz, rel=0.005)
        assert b["zeta"] == pytest.approx(truth.zeta, rel=0.05)


# fitted effect parameter -> tolerance against the simulator's truth (rel, or abs in its unit)
PARAM_TOL = {
    "cubic_stiffness": ("k3_n_per_m3", 0.3, None),
    "coulomb_friction": ("f_c_n", 0.3, None),
    "stiffness_drift": ("dk_rel", 0.2, None),
    "tonal_force": ("f_n", 0.1, None),
    "coupled_leaf": ("k_c_n_per_m", 0.3, None),
    "impacts": ("gap_m", 0.5, None),
    "stiffness_step": ("t_step_s", None, 0.5),
    "sensor_delay": ("delay_s", None, 0.0005),
    "sensor_clipping": ("full_scale_g", None, 1.0 / 1024),
}


@pytest.mark.parametrize("name", sorted(PARAM_TOL))
def test_effect_parameter_near_truth(cases, name):
    _, diag, truth = cases[name]
    key, rel, tol = PARAM_TOL[name]
    got = diag.chosen.terms[0].params[key]
    assert got == pytest.approx(truth[key], rel=rel, abs=tol)
    if name == "tonal_force":
        assert diag.chosen.terms[0].params["freq_hz"] == pytest.approx(23.0, abs=0.01)


@pytest.mark.parametrize("name", ["stiffness_step", "stiffness_drift"])
def test_stiffness_change_is_relative_to_the_leafs_own_k(cases, name):
    """dk_rel is the change of the leaf's own k (the simulator's law), not of the baseline's
    average k, which a change drags towards the changed value (fitted so it was 25 % too
    large)."""
    _, diag, truth = cases[name]
    assert diag.chosen.fit.term(name).params["dk_rel"] == pytest.approx(truth["dk_rel"],
                                                                        rel=0.08)


def test_friction_smoothing_is_picked_by_the_simulated_training_residual(cases):
    """The filtered states of the equation error smooth the law's tanh, and it preferred the
    smoother v_eps (0.5 mm/s for the simulator's 0.2 mm/s, on floor pair 2 too); each v_eps's
    fit simulated on the training blocks, the simulator's is picked."""
    sim, diag, _ = cases["coulomb_friction"]
    truth = next(e for e in sim.truth.effects if e.name == "coulomb_friction")
    assert diag.chosen.fit.term("coulomb_friction").params["v_eps_m_per_s"] == pytest.approx(
        truth.params["v_eps_m_per_s"])


def test_misalignment_tilt_near_truth(cases):
    _, diag, truth = cases["sensor_misalignment"]
    p = diag.chosen.terms[0].params
    for door in ("left", "right"):
        assert p[f"{door}_tilt_z_rad"] == pytest.approx(truth["tilt_z_rad"], abs=0.02)
        assert p[f"{door}_tilt_x_rad"] == pytest.approx(truth["tilt_x_rad"], abs=0.05)


def test_none_is_not_claimed_on_linear_recordings():
    for seed in (7,):  # the module's 'none' case is a second one
        sim = simulate(Scenario(duration_s=DURATION_S, road_class="D"), seed=seed)
        diag = diagnose(sim.recording, settings=SETTINGS)
        assert diag.effect == "none" and diag.verdict == "adequate"


# ---------------------------------------------------------------- the noise floor


@pytest.mark.parametrize("noise_g", [0.001, 0.004])
def test_noise_level_estimate_matches_the_simulated_sensor(noise_g):
    """The noise level of every sensor is the simulator's sensor noise (incl. its quantisation,
    1/1024 g / sqrt 12), though the door's motion is in the same record. The portal's own
    y reading holds road content up to Nyquist (the tyre filter is first order): its level is
    taken from the doors, the same sensor type."""
    sim = simulate(Scenario(duration_s=DURATION_S, noise_g=noise_g), seed=3)
    truth = G_MS2 * np.hypot(noise_g, (1 / 1024) / np.sqrt(12))
    fs = sim.recording.fs_hz
    assert psd_rms(noise_psd(sim.recording.axis_ms2("portal", "y"), fs)) > 2 * truth
    levels = noise_levels(set_up(sim.recording, SETTINGS)[0])
    for sensor in ("portal", "left", "right"):
        assert levels[sensor] == pytest.approx(truth, rel=0.06)


@pytest.mark.parametrize("cutoff_hz", [80.0, 50.0])
def test_a_band_limited_sensor_is_not_a_significant_gap(cutoff_hz):
    """A real accelerometer's anti-alias filter empties the top of the band: a noise level read
    there alone was ~0 and a linear door's gap 'unexplained'. The noise spectrum is measured
    over the whole band: the level is the filtered noise's and the verdict `adequate`."""
    from scipy.signal import butter, sosfiltfilt

    noise_g = 0.002
    sim = simulate(Scenario(duration_s=DURATION_S, noise_g=noise_g), seed=4)
    rec = sim.recording
    sos = butter(6, cutoff_hz, fs=rec.fs_hz, output="sos")
    filtered = Recording(rec.time_s, {s: sosfiltfilt(sos, rec.accel_ms2(s), axis=0)
                                      for s in rec.sensors}, "m/s^2", "anti-aliased")
    truth = G_MS2 * np.hypot(noise_g, (1 / 1024) / np.sqrt(12)) * np.sqrt(cutoff_hz / 128.0)
    fitted = set_up(filtered, SETTINGS)
    for sensor, level in noise_levels(fitted[0]).items():
        assert level == pytest.approx(truth, rel=0.1), sensor
    assert diagnose(filtered, settings=SETTINGS, fitted=fitted).verdict == "adequate"


@pytest.mark.parametrize("layout", ["y_only", "one_door"])
def test_a_y_only_or_one_door_recording_is_diagnosed(layout):
    """The gap models the y axes: a file whose x / z are empty (constant) is not refused as a
    dead sensor, its noise comes from the y axis alone, and a linear door is `adequate`; so is
    a recording of one door leaf."""
    sim = simulate(Scenario(duration_s=DURATION_S), seed=3)
    rec = sim.recording
    accel = {s: rec.accel_ms2(s).copy() for s in rec.sensors}
    if layout == "y_only":
        for a in accel.values():
            a[:, 0] = a[:, 2] = 0.0
    else:
        del accel["right"]
    rec = Recording(rec.time_s, accel, "m/s^2", layout)
    truth = G_MS2 * np.hypot(Scenario().noise_g, (1 / 1024) / np.sqrt(12))
    fitted = set_up(rec, SETTINGS)
    for sensor, level in noise_levels(fitted[0]).items():
        assert level == pytest.approx(truth, rel=0.08), sensor
    assert diagnose(rec, settings=SETTINGS).verdict == "adequate"  # its sensors checked


def test_a_floor_above_half_the_door_energy_is_no_floor():
    """A bootstrap floor of 474 (a door sensor pinned at one rail, seen in the benchmark) made a
    gap of 1.0 'adequate'; a floor that large says the baseline is degenerate, not the noise."""
    from busdoor_ros.core.gap.floor import Floor

    assert Floor(0.002, 0.0001, 0.0026, [0.002] * 8, {}).consistent(0.0025)
    broken = Floor(474.0, 10.0, 616.0, [474.0] * 8, {})
    assert not broken.usable and not broken.consistent(1.0)


def test_noise_level_is_not_inflated_by_a_lagging_sensor_and_impacts():
    """Impacts put broadband content into the door y and a 10 ms door lag leaves the portal's
    x / z content in door minus portal: neither is sensor noise, and the level found is still
    the simulated sensor's (from the two leaves' x / z difference)."""
    effects = (Effect("sensor_delay", {"delay_s": 0.010}),
               Effect("impacts", {"k_stop_n_per_m": 3e6, "gap_m": 2e-4}))
    sim = simulate(Scenario(duration_s=DURATION_S, noise_g=0.002, effects=effects), seed=5)
    truth = G_MS2 * np.hypot(0.002, (1 / 1024) / np.sqrt(12))
    levels = noise_levels(set_up(sim.recording, SETTINGS)[0])
    for sensor in ("portal", "left", "right"):
        assert levels[sensor] == pytest.approx(truth, rel=0.1)


def test_floor_is_the_gap_of_a_linear_door_and_grows_with_noise():
    """On linear recordings the bootstrapped floor is the observed held-out gap (the door IS
    the model), and quadrupling the noise energy quadruples it (the gap is noise energy over
    door energy)."""
    floors = {}
    for noise_g in (0.002, 0.004):
        sim = simulate(Scenario(duration_s=DURATION_S, noise_g=noise_g, quantum_g=0.0), seed=21)
        diag = diagnose(sim.recording, settings=dataclasses.replace(SETTINGS, candidates=()))
        assert diag.gap_floor == pytest.approx(diag.gap_before, rel=0.25)
        assert diag.verdict == "adequate"
        floors[noise_g] = diag.gap_floor
    assert floors[0.004] / floors[0.002] == pytest.approx(4.0, rel=0.2)


# ---------------------------------------------------------------- open world


def test_withheld_effect_is_never_explained_by_another(cases):
    """With the true effect removed from the library the diagnosis must not claim the gap is
    explained: the tone and the delay leave residuals no other named effect reaches."""
    for name in ("tonal_force", "sensor_delay", "stiffness_step"):
        sim, _, _ = cases[name]
        loo = dataclasses.replace(SETTINGS, candidates=tuple(n for n in NAMED if n != name))
        diag = diagnose(sim.recording, settings=loo)
        assert diag.verdict in ("unexplained", "partly_explained"), (name, diag.effects)
        assert name not in diag.effects and diag.unexplained_share > 0.05


def test_two_effects_at_once_are_both_named():
    """A tone and a hardening seal: the tone alone leaves the cubic residual (a significant
    gap); the pair is named and at least halves what the tone alone leaves."""
    effects = (Effect("tonal_force", {"f_n": 43.0, "freq_hz": 18.8, "phase_rad": 0.35}),
               Effect("cubic_stiffness", {"k3_n_per_m3": 1.2e12}))
    sim = simulate(Scenario(duration_s=40.0, road_class="D", effects=effects), seed=2)
    settings = Settings(n_blocks=6, discovery=False)
    fitted = set_up(sim.recording, settings)
    diag = diagnose(sim.recording, settings=settings, fitted=fitted)
    assert set(diag.effects) == {"tonal_force", "cubic_stiffness"}, diag.effects
    assert diag.effect == "tonal_force"  # the best single
    tone_alone = single(*fitted, "tonal_force").gap
    assert diag.gap_after < 0.5 * tone_alone and not diag.floor.consistent(tone_alone)
    assert diag.verdict in ("explained", "partly_explained")


def test_keeping_simulated_responses_changes_no_result(monkeypatch):
    """The memo of whole-record simulations (SIM_MEMO) is a cache only: the search
    on a door with stops (output-error scans, refits, every pair with them) simulates less
    and gives the same numbers as with none kept."""
    effects = (Effect("impacts", {"k_stop_n_per_m": 2e6, "gap_m": 2.5e-4}),)
    sim = simulate(Scenario(duration_s=20.0, effects=effects), seed=3)
    # the effects fitted by output error (stops, friction's v_eps, a spring through a clip) and
    # their pairs: what the memo serves; the other six add fits, not other uses of it
    settings = Settings(n_blocks=6, discovery=False, candidates=(
        "impacts", "cubic_stiffness", "coulomb_friction", "sensor_clipping"))
    calls = []
    real = models_module.simulate_model
    monkeypatch.setattr(models_module, "simulate_model", lambda *a: calls.append(1) or real(*a))
    runs = []
    for memo in (models_module.SIM_MEMO, 0):
        monkeypatch.setattr(models_module, "SIM_MEMO", memo)
        calls.clear()
        d = diagnose(sim.recording, settings=settings).to_json()
        del d["elapsed_s"], d["timing_s"]
        runs.append((d, len(calls)))
    (kept, n_kept), (none, n_none) = runs
    assert n_kept < n_none, (n_kept, n_none)
    # as text: NaN fields (a one-leaf quantity, an unfitted term) compare equal there
    assert json.dumps(kept, sort_keys=True) == json.dumps(none, sort_keys=True)


@pytest.mark.parametrize("seed", [5, 6])
def test_a_tone_beside_impacts_is_read_in_the_impact_models_residual(seed):
    """Beside impacts the baseline's residual holds the stops' broadband response, and its
    strongest line sat on a sidelobe of the gapped training blocks (20.0 Hz, or none, for a
    tone at 16.55 Hz); read in the residual of the impact model it joins, the pair finds the
    simulator's tone."""
    effects = (Effect("impacts", {"k_stop_n_per_m": 3.0e6, "gap_m": 2.0e-4}),
               Effect("tonal_force", {"f_n": 30.0, "freq_hz": 16.55, "phase_rad": 1.0}))
    sim = simulate(Scenario(duration_s=DURATION_S, effects=effects), seed=seed)
    pair = combo(*set_up(sim.recording, Settings(n_blocks=6, discovery=False)),
                 ("impacts", "tonal_force"))
    tone = pair.fit.term("tonal_force").params
    assert tone["freq_hz"] == pytest.approx(16.55, abs=0.01)
    assert tone["f_n"] == pytest.approx(30.0, rel=0.15)


def test_a_tone_that_pulled_the_baseline_to_it_is_still_read_as_a_line():
    """A tone strong enough to dominate the door's motion pulls an equation-error baseline's
    k to it (a 45 N tone at 16 Hz on a 10-12 Hz door: the baseline pinned at 16 Hz, lightly
    damped): its residual holds no line there, only the true resonance's remains. The door's
    motion over the portal's still holds the line the portal does not: it is a candidate."""
    from busdoor_ros.core.effects.force import tonal_frequencies
    from busdoor_ros.core.gap.fits import FitContext

    tone = (Effect("tonal_force", {"f_n": 45.0, "freq_hz": 16.0, "phase_rad": 1.0}),)
    p, b, _ = set_up(simulate(Scenario(duration_s=DURATION_S, effects=tone), seed=3).recording,
                     Settings(n_blocks=6))
    w = 2 * math.pi * 16.0
    pulled = dataclasses.replace(b.fit, b_z={d: w * w for d in b.fit.b_z},
                                 b_zd={d: 2 * 0.004 * w for d in b.fit.b_z})
    ctx = FitContext(p.data, p.train, pulled)
    residual_line = tonal_frequencies(ctx, ("left", "right"))[0]
    assert abs(residual_line - 16.0) > 0.5  # the case in question
    assert min(abs(f - 16.0) for f in tonal_frequencies(ctx, ("left", "right"))) < 0.01


def test_the_true_model_predicts_the_held_out_blocks():
    """Held-out predictions are simulated over the whole record: the simulator's own law and
    leaves, driven by a noise-free portal from rest at the record's start (an external base
    motion has no pre-roll), reproduce the door; from rest 2 s before each block a door with
    stops had not forgotten where it was (the true model left a gap of 0.65 here)."""
    road = simulate(Scenario(duration_s=DURATION_S, road_class="D", speed_kmh=50.0),
                    seed=3).truth.portal_accel_ms2
    effects = (Effect("impacts", {"k_stop_n_per_m": 3.5e6, "gap_m": 2.0e-4}),)
    sim = simulate(Scenario(duration_s=DURATION_S, effects=effects, base_accel_ms2=road,
                            noise_g=0.0, quantum_g=0.0), seed=3)
    fitted = set_up(sim.recording, SETTINGS)
    doors = fitted[0].data.doors
    truth = Fit({d: sim.truth.leaves[d].k_n_per_m / MASS_KG for d in doors},
                {d: sim.truth.leaves[d].c_ns_per_m / MASS_KG for d in doors},
                (Term("impacts", doors, dict(effects[0].params), True, 2),))
    assert fitted[1].none.gap > 0.3  # the stops matter
    assert evaluate(*fitted, ("truth",), truth, (), fitted[0].data).gap < 1e-6


# relative to the checkout (a clone beside shared/, or a worktree): CI has no /work
FLOOR_L20 = (Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "bratislava-bus"
             / "L20_3014_Zaluhy_Drobneho.csv")
FLOOR_L35 = FLOOR_L20.with_name("L35_1915_Borska_Zaluhy.csv")


def test_stops_on_bursty_bus_floor_outfit_a_hardening_spring():
    """A benchmark case (floor single 12): on bursty floor excitation few stop hits fall in the
    training blocks and the equation error put k_stop 12 % low (2.66e6 for 3.0e6 N/m); those
    stops simulated worse than a cubic spring (held-out 0.228 against 0.192) and the door was
    named `cubic_stiffness`. Rescaled by the training output error the stops fit better."""
    if not FLOOR_L20.exists():
        pytest.skip("bratislava bus data not present")
    base = read_floor_csv(FLOOR_L20)[16856:16856 + 13526]
    leaves = {"left": LeafParams(80.0, 308951.3, 770.04),
              "right": LeafParams(80.0, 317924.4, 781.14)}
    effects = (Effect("impacts", {"k_stop_n_per_m": 3.006e6, "gap_m": 2.429e-4}),)
    sim = simulate(Scenario(leaves=leaves, effects=effects,
                            base_accel_ms2=base - base.mean(axis=0)), seed=1610517709)
    fitted = set_up(sim.recording, Settings(discovery=False))
    stops, spring = single(*fitted, "impacts"), single(*fitted, "cubic_stiffness")
    assert stops.gap < 0.8 * spring.gap, (stops.gap, spring.gap)


def test_a_pair_the_first_member_screens_is_fitted_the_other_way_round():
    """A benchmark case (floor pair 16): beside stops, a cubic spring gains under 0.2 % of the
    stops' equation-error residual and was screened out, the pair never simulated, and a
    stiffness step was named in its place. Cubic first, the stops' clearance and stiffness
    searched beside it, the pair predicts the held-out blocks far better than the stops."""
    if not FLOOR_L20.exists():
        pytest.skip("bratislava bus data not present")
    base = read_floor_csv(FLOOR_L20)[25649:25649 + 13526]
    leaves = {"left": LeafParams(80.0, 303783.6, 713.64),
              "right": LeafParams(80.0, 325868.8, 739.12)}
    k3 = 1.284e12
    effects = (Effect("cubic_stiffness", {"k3_n_per_m3": k3}),
               Effect("impacts", {"k_stop_n_per_m": 2.094e6, "gap_m": 2.149e-4}))
    sim = simulate(Scenario(leaves=leaves, effects=effects,
                            base_accel_ms2=base - base.mean(axis=0)), seed=1915959456)
    fitted = set_up(sim.recording, Settings(discovery=False))
    stops = single(*fitted, "impacts")
    pair = combo(*fitted, ("impacts", "cubic_stiffness"))
    assert pair.feasible and pair.gap < 0.3 * stops.gap, (pair.gap, stops.gap)
    assert pair.fit.term("cubic_stiffness").params["k3_n_per_m3"] == pytest.approx(k3, rel=0.5)


def test_a_degenerate_baseline_takes_its_floor_from_the_door_beside_the_best_effect():
    """A benchmark case (floor pair 23: a 33 N tone at 26.8 Hz and a sensor clipping at
    0.067 g, under a force nobody measures): the tone pulls the baseline to 12.5 Hz with a
    third of the door's damping, and refits of so sharp a resonance scatter over the held-out
    blocks by more than the door's energy: the baseline's floor (0.88) is not usable, and the
    door was `unexplained` with no effect named. The floor of the linear door fitted beside the
    tone (its k within 10 % of the truth) is usable, and the tone is named."""
    from busdoor_ros.core.gap.diagnose import usable_floor
    from busdoor_ros.core.gap.floor import estimate_floor

    if not FLOOR_L35.exists():
        pytest.skip("bratislava bus data not present")
    base = read_floor_csv(FLOOR_L35)[11794:11794 + 13526]
    leaves = {"left": LeafParams(80.0, 296025.6, 429.46),
              "right": LeafParams(80.0, 310725.1, 440.00)}
    effects = (Effect("tonal_force", {"f_n": 33.086, "freq_hz": 26.8436, "phase_rad": 5.4172}),
               Effect("sensor_clipping", {"full_scale_g": 0.06686}))
    sim = simulate(Scenario(leaves=leaves, effects=effects, base_accel_ms2=base - base.mean(0),
                            noise_g=0.003428, quantum_g=4.0 / 1024, disturbance_rel=0.115,
                            noise_axes_rel=(0.750, 1.061, 1.068)), seed=98530202)
    settings = Settings(discovery=False)
    p, b, memo = set_up(sim.recording, settings)
    assert not estimate_floor(p, b, memo, settings).usable  # the case in question
    floor = usable_floor(p, b, memo, settings)
    assert floor.usable and "tonal_force" in floor.method
    diag = diagnose(sim.recording, settings=settings)
    assert "tonal_force" in diag.effects, (diag.verdict, diag.effects)
    tone = diag.chosen.fit
    for leaf, params in leaves.items():
        assert tone.b_z[leaf] * 80.0 == pytest.approx(params.k_n_per_m, rel=0.1)


def test_a_coupling_under_the_floor_is_named_on_the_evidence_of_both_folds():
    """A benchmark case (floor single 14: a seal coupling the leaves, k_c a fifth of k, under a
    force nobody measures, read through a 36 Hz low-pass): both gaps within their floors; the
    coupling saves 14 % of the difference mode's held-out residual in all four blocks, but
    2.96 sd of chance on the held-out half alone (the door was `adequate`). Fitted on the other
    half too (the blocks' roles swapped) it saves 3.5 sd there, its k_c the same within 1 %:
    the two folds together name it."""
    from busdoor_ros.core.gap.models import other_fold
    from busdoor_ros.core.gap.search import block_noise

    if not FLOOR_L20.exists():
        pytest.skip("bratislava bus data not present")
    base = read_floor_csv(FLOOR_L20)[7035:7035 + 13526]
    leaves = {"left": LeafParams(80.0, 370364.5, 939.84),
              "right": LeafParams(80.0, 382543.8, 955.17)}
    effects = (Effect("coupled_leaf", {"k_c_n_per_m": 82754.1, "c_c_ns_per_m": 87.555}),)
    sim = simulate(Scenario(leaves=leaves, effects=effects, base_accel_ms2=base - base.mean(0),
                            noise_g=0.003924, quantum_g=4.0 / 1024, disturbance_rel=0.0860,
                            noise_axes_rel=(0.681, 0.742, 1.173), lowpass_hz=36.22),
                   seed=991677096)
    settings = Settings(discovery=False)
    diag = diagnose(sim.recording, settings=settings)
    assert diag.floor.consistent(diag.gap_base, diag.gap_diff_base)  # the case in question
    p, b, memo = set_up(sim.recording, settings)
    alone = paired_z(single(p, b, memo, "coupled_leaf"), b.none, block_noise(p, b, diag.floor),
                     difference=True)
    assert alone < 3.0  # the held-out half alone does not name it
    q, b2, memo2 = other_fold(p)
    assert single(q, b2, memo2, "coupled_leaf").fit.term("coupled_leaf").params[
        "k_c_n_per_m"] == pytest.approx(82754.1, rel=0.2)
    assert diag.effects == ("coupled_leaf",) and diag.verdict == "explained", diag.verdict


def test_rivals_within_the_noise_of_the_chosen_combination_are_listed():
    """A benchmark case (floor pair 62: stops and a clip on a quiet excerpt, here at 0.1 g):
    the gap is significant, and one effect brings it into the floor, but several do so to
    within the noise of each other (the stops hide behind the clip, a step and a drift bend the
    same peaks). The diagnosis cannot tell them apart and says so: it lists every rival within
    the noise of its choice, the clip that is truly there is the choice or one of them, and the
    choice is the one that fits most held-out blocks better (search.by_blocks)."""
    if not FLOOR_L35.exists():
        pytest.skip("bratislava bus data not present")
    base = read_floor_csv(FLOOR_L35)[2203:2203 + 13526]
    leaves = {"left": LeafParams(80.0, 372251.2, 920.07),
              "right": LeafParams(80.0, 383992.0, 934.47)}
    effects = (Effect("impacts", {"k_stop_n_per_m": 3.691e6, "gap_m": 2.769e-4}),
               Effect("sensor_clipping", {"full_scale_g": 0.10}))
    sim = simulate(Scenario(leaves=leaves, effects=effects,
                            base_accel_ms2=base - base.mean(axis=0)), seed=1088007735)
    # the truth, the rivals it has among all ten (a step, a drift) and the clip's kin (a hardening
    # spring): the other five lie at twice the gap, and the full library gave the same result
    library = ("impacts", "sensor_clipping", "stiffness_step", "stiffness_drift", "cubic_stiffness")
    diag = diagnose(sim.recording, settings=Settings(discovery=False, candidates=library))
    assert diag.verdict == "explained" and diag.gap_before > diag.floor.threshold
    rivals = diag.alternatives
    assert len(rivals) >= 2, [c.names for c in rivals]
    assert any("sensor_clipping" in c.names for c in (diag.chosen, *rivals))
    band = diag.floor.threshold - diag.floor.gap_floor
    for c in rivals:
        assert len(c.names) == len(diag.effects) and set(c.names) != set(diag.effects)
        assert c.significant and c.gap <= diag.gap_after + band
    contenders = [diag.chosen, *(c for c in rivals if c.gap >= diag.gap_after - band)]

    def wins(c):
        return sum(int(np.sum(c.block_energy < o.block_energy)) for o in contenders if o is not c)

    assert wins(diag.chosen) == max(wins(c) for c in contenders)
    assert [a["effects"] for a in diag.to_json()["alternatives"]] == [list(c.names)
                                                                      for c in rivals]


def test_a_hardening_seal_beside_a_clip_is_fitted_through_the_clip():
    """The clip pins the peaks where a hardening shows, and the equation error sees them filled
    with the linear prediction: k3 came out a quarter of the simulator's and the pair barely
    beat the clip alone (0.237 against 0.261). By output error over the cubic's share of the
    restoring force at the door's peak, k3 is within a factor 2 and the pair needed."""
    effects = (Effect("cubic_stiffness", {"k3_n_per_m3": 1.0e12}),
               Effect("sensor_clipping", {"full_scale_g": 0.07}))
    sim = simulate(Scenario(duration_s=40.0, road_class="D", effects=effects), seed=2)
    fitted = set_up(sim.recording, Settings(n_blocks=6, discovery=False))
    pair = combo(*fitted, ("sensor_clipping", "cubic_stiffness"))
    assert 0.4e12 < pair.fit.term("cubic_stiffness").params["k3_n_per_m3"] < 2e12
    assert pair.gap < 0.67 * single(*fitted, "sensor_clipping").gap


def test_a_tone_beside_a_clip_is_fitted_on_its_own_fill_of_the_pinned_readings():
    """The clip pins the tone's peaks; filled with the linear prediction they held no tone and
    the pair's f_n came out a third of the simulator's (10 N for 33). Filled round after round
    with the pair's own prediction (EM of the censored readings) it is within 5 %, and the
    pair leaves a tenth of what the clip alone leaves."""
    effects = (Effect("tonal_force", {"f_n": 33.0, "freq_hz": 26.8, "phase_rad": 1.0}),
               Effect("sensor_clipping", {"full_scale_g": 0.05}))
    sim = simulate(Scenario(duration_s=40.0, road_class="D", effects=effects), seed=1)
    fitted = set_up(sim.recording, Settings(n_blocks=6, discovery=False))
    pair = combo(*fitted, ("sensor_clipping", "tonal_force"))
    assert pair.fit.term("tonal_force").params["f_n"] == pytest.approx(33.0, rel=0.05)
    assert pair.gap < 0.1 * single(*fitted, "sensor_clipping").gap


def test_a_block_an_effect_leaves_unchanged_is_a_tie_not_a_loss():
    """The block rule: an effect acting in bursts (a clip, a stop) changes nothing in the blocks
    without them; a change there below a tenth of the block's noise floor is a tie. Two real
    losses still veto it."""
    from busdoor_ros.core.gap.floor import Floor
    from busdoor_ros.core.gap.search import BlockNoise, judge

    floor = Floor(0.01, 0.001, 0.013, [0.01], {})
    noise = BlockNoise(np.full(4, 1.0))  # each block's noise-floor energy
    ref = Candidate((), None, (), 0.2, np.array([20.0, 20.0, 30.0, 10.0]))
    bursty = Candidate(("e",), None, (), 0.1, np.array([20.05, 20.05, 5.0, 5.0]))
    bursty = judge(bursty, ref, floor, 0.05, 3, noise)
    assert bursty.significant and (bursty.block_wins, bursty.block_losses) == (2, 0)
    worse = Candidate(("e",), None, (), 0.1, np.array([21.0, 21.0, 5.0, 5.0]))
    worse = judge(worse, ref, floor, 0.05, 3, noise)
    assert not worse.significant and worse.block_losses == 2


def test_heavy_clipping_is_fitted_through_the_clip():
    """Saturation pinning over half the door samples: equation error gets f0 wrong by half (the
    filtered signals smear every flat top); the output-error fit through the clip recovers the
    simulator's leaves, and a sensor reading 0.04 g of gravity (hitting mostly the upper rail)
    is still found, with that offset."""
    g_offset = 0.04
    for tilt_z in (0.0, math.asin(g_offset)):
        effects = [Effect("sensor_clipping", {"full_scale_g": 0.06})]
        if tilt_z:
            effects.append(Effect("sensor_misalignment", {"tilt_z_rad": tilt_z}))
        sim = simulate(Scenario(duration_s=DURATION_S, effects=tuple(effects)), seed=8)
        fitted = set_up(sim.recording, SETTINGS)
        clip = single(*fitted, "sensor_clipping")
        assert clip.feasible and clip.gap < 0.1 * fitted[1].none.gap
        for leaf, truth in sim.truth.leaves.items():
            fitted = clip.fit.baseline_json()[leaf]
            assert fitted["f0_hz"] == pytest.approx(truth.f0_hz, rel=0.01 if not tilt_z else 0.03)
            if tilt_z:
                offset = clip.meas[0].params[f"{leaf}_offset_ms2"]
                assert offset == pytest.approx(G_MS2 * g_offset, rel=0.1)


def test_a_weak_coupling_is_found_beside_a_strong_nonlinearity():
    """Coupled leaves are fitted by output error inside a combination too: beside a hardening
    seal that dominates the gap, the pair leaves under half of what the seal alone leaves."""
    effects = (Effect("cubic_stiffness", {"k3_n_per_m3": 6.4e11}),
               Effect("coupled_leaf", {"k_c_n_per_m": 1.2e5, "c_c_ns_per_m": 40.0}))
    sim = simulate(Scenario(duration_s=52.836, effects=effects), seed=17)
    settings = Settings(discovery=False)
    fitted = set_up(sim.recording, settings)
    diag = diagnose(sim.recording, settings=settings, fitted=fitted)
    assert set(diag.effects) == {"cubic_stiffness", "coupled_leaf"}, diag.effects
    assert diag.gap_after < 0.5 * single(*fitted, "cubic_stiffness").gap
    k_c = diag.chosen.fit.term("coupled_leaf").params["k_c_n_per_m"]
    assert k_c == pytest.approx(1.2e5, rel=0.5)  # the output-error grid's resolution


def test_discovery_proposes_the_withheld_term():
    """With the hardening seal (and impacts, its nearest kin) withheld from the library, the
    verdict stays honest and discovery proposes z^3 with the simulator's coefficient, which
    lowers the held-out gap far below what the named effects leave."""
    k3 = 1.2e12
    sim = simulate(Scenario(duration_s=DURATION_S, effects=(
        Effect("cubic_stiffness", {"k3_n_per_m3": k3}),)), seed=104)
    withheld = ("cubic_stiffness", "impacts")
    settings = Settings(n_blocks=6, combos=False,
                        candidates=tuple(n for n in NAMED if n not in withheld))
    diag = diagnose(sim.recording, settings=settings)
    assert diag.verdict in ("unexplained", "partly_explained")
    found = diag.discovered[0]
    assert found["term"] == "z^3" and found["kept"]
    assert found["coefficient"] == pytest.approx(k3, rel=0.3)
    assert found["gap"] < 0.2 * found["gap_without"]


def test_an_effect_in_no_list_is_unexplained_and_its_signature_is_one_sided():
    """A one-sided stiffness (k + 0.3 k for z > 0, no registry effect) on both leaves: the
    verdict is `unexplained` or `partly_explained`, most of the gap stays unexplained, and the
    signature's first entry is a one-sided (asymmetry) family, not the other leaf's residual
    (which goes with it too, as both leaves miss the same term: listed last)."""
    from busdoor_ros.core.sim.door import respond

    sim = simulate(Scenario(duration_s=DURATION_S, road_class="D"), seed=1)
    rec = sim.recording
    portal = rec.axis_ms2("portal", "y")
    resp = respond(portal - portal.mean(), rec.fs_hz, sim.truth.leaves, (),
                   extra_force=("1.0e5 * (zl + abs(zl))", "1.0e5 * (zr + abs(zr))"))
    noise = np.random.default_rng(1).standard_normal((2, rec.n_samples)) * 0.002 * G_MS2
    accel = {s: rec.accel_ms2(s).copy() for s in rec.sensors}
    for i, door in enumerate(("left", "right")):
        accel[door][:, 1] = resp.accel_ms2[door] + noise[i]
    diag = diagnose(Recording(rec.time_s, accel, "m/s^2", "one-sided"), settings=SETTINGS)
    assert diag.verdict in ("unexplained", "partly_explained")
    assert diag.unexplained_share > 0.5
    assert diag.signature[0]["kind"].startswith("asymmetry") and diag.signature[0]["significant"]
    assert diag.signature[-1]["kind"] == "both_leaves"


@pytest.mark.parametrize("parity", [1, 0])  # 0: the other fold of the cross-fit
@pytest.mark.parametrize("n_blocks,guard_s", [(6, 1.0), (8, 1.0), (10, 0.5)])
def test_held_out_never_overlaps_training(n_blocks, guard_s, parity):
    fs = 256.0
    n = int(60 * fs)
    s = split_blocks(n, fs, n_blocks, guard_s, held_out_parity=parity)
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
    other = split_blocks(n, fs, n_blocks, guard_s, held_out_parity=1 - parity)
    # the two folds hold out every sample after the 1 s start-up, each once
    assert np.all((held | other.mask("held_out"))[int(fs):])
    assert not np.any(held & other.mask("held_out"))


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
    diag = diagnose(sim.recording, baseline="thesis",
                    settings=dataclasses.replace(SETTINGS, candidates=()))
    assert diag.baseline == "thesis"
    assert diag.gap_before > 0.5  # no portal input: most of the door motion is unexplained
    assert diag.gap_base < 0.1 * diag.gap_before


def test_bad_input_is_a_clear_error():
    t = np.arange(256 * 30) / 256.0
    door_only = Recording(t, {"left": np.zeros((t.size, 3))}, "g", "x.csv")
    with pytest.raises(RecordingError, match="portal"):
        diagnose(door_only)
    noise = np.random.default_rng(0).standard_normal((2, 256 * 5, 3)) * 0.01  # live, not dead
    short = Recording(t[:256 * 5], {"portal": noise[0], "left": noise[1]}, "g")
    with pytest.raises(RecordingError, match="too short"):
        diagnose(short)
    with pytest.raises(ParameterError, match="baseline"):
        diagnose(short, baseline="nope")


def test_a_diagnosis_crosses_to_another_process(cases):
    """gap_node diagnoses in a worker process: the result must pickle (fitted terms without
    the closures that fitted them) and keep its numbers."""
    import pickle

    for name in ("none", "tonal_force"):
        _, diag, _ = cases[name]
        back = pickle.loads(pickle.dumps(diag))
        assert (back.verdict, back.effects, back.gap_after) == (
            diag.verdict, diag.effects, diag.gap_after)  # fmt: skip


@pytest.mark.parametrize(("changes", "reason"), [
    ({"n_blocks": 5}, "n_blocks must be even"), ({"n_blocks": 0}, "n_blocks must be even"),
    ({"margin_rel": 1.0}, "margin_rel"), ({"candidates": ("gremlins",)}, "unknown candidate"),
])
def test_settings_refuse_bad_values_when_made(changes, reason):
    with pytest.raises(ParameterError, match=reason):
        Settings(**changes)


def test_a_coupling_the_total_gap_hides_is_seen_in_the_difference_mode():
    """In-phase leaves driven by one portal: a seal coupling them (k_c an eighth of k) moves
    only their small difference mode, and at 0.01 g of sensor noise the total gap stays within
    its floor. The difference mode's own gap and floor see it, and the coupling brings it back
    into that floor; the same door without the seal is adequate on both."""
    k_c = 4e4
    coupled = (Effect("coupled_leaf", {"k_c_n_per_m": k_c, "c_c_ns_per_m": 0.0}),)
    for effects in (coupled, ()):
        sim = simulate(Scenario(duration_s=DURATION_S, noise_g=0.01, effects=effects), seed=5)
        diag = diagnose(sim.recording, settings=SETTINGS)
        floor, none = diag.floor, diag.ranking[[c.names for c in diag.ranking].index(())]
        assert none.gap <= floor.threshold  # the total alone would say adequate
        if not effects:
            assert diag.verdict == "adequate"
            continue
        assert floor.diff_significant(none.gap_diff)
        assert diag.verdict == "explained" and diag.effects == ("coupled_leaf",)
        assert diag.chosen.gap_diff <= floor.diff_threshold
        fitted = diag.chosen.fit.term("coupled_leaf").params["k_c_n_per_m"]
        assert k_c / 2 <= fitted <= 2 * k_c  # the output-error grid's resolution
        out = diag.to_json()["difference_mode"]
        assert out["significant_before"] and out["gap_after"] < out["gap_before"]


def test_one_door_has_no_difference_mode():
    sim = simulate(Scenario(duration_s=DURATION_S), seed=6)
    rec = sim.recording
    one = Recording(rec.time_s, {s: a for s, a in rec.accel.items() if s != "right"},
                    rec.units, rec.source)
    diag = diagnose(one, settings=SETTINGS)
    assert math.isnan(diag.floor.diff_floor) and math.isnan(diag.gap_diff_base)
    assert not diag.floor.diff_significant(1e9) and diag.verdict == "adequate"


def test_the_difference_mode_decides_the_verdict_where_the_gap_is_there_alone():
    """Adequate needs both gaps in their floors. Where the total gap is significant, explained
    is the total's (a small difference mode shows a 1 % misfit of either leaf); where the
    difference mode alone holds the gap, it must come into its floor too."""
    from busdoor_ros.core.gap.diagnose import verdict_of
    from busdoor_ros.core.gap.floor import Floor

    floor = Floor(0.01, 0.001, 0.013, [0.01], {}, diff_floor=0.3, diff_sd=0.01,
                  diff_threshold=0.39)
    blocks = np.ones(4)

    def cand(names, gap, gap_diff):
        return Candidate(names, None, (), gap, blocks, gap_diff=gap_diff)

    assert verdict_of(cand((), 0.011, 0.35), cand((), 0.011, 0.35), floor) == "adequate"
    loud = cand((), 0.5, 0.9)
    assert verdict_of(loud, cand(("tonal_force",), 0.011, 0.6), floor) == "explained"
    assert verdict_of(loud, cand(("tonal_force",), 0.05, 0.3), floor) == "partly_explained"
    hidden = cand((), 0.011, 0.9)
    assert verdict_of(hidden, cand((), 0.011, 0.9), floor) == "unexplained"
    assert verdict_of(hidden, cand(("coupled_leaf",), 0.011, 0.6), floor) == "partly_explained"
    assert verdict_of(hidden, cand(("coupled_leaf",), 0.011, 0.35), floor) == "explained"


def test_explained_needs_every_held_out_block_within_its_floor():
    """A named effect whose total gap is within the floor is `explained` only when no held-out
    block's gap stands above that block's threshold; adequate is the total's alone."""
    from busdoor_ros.core.gap.diagnose import verdict_of
    from busdoor_ros.core.gap.floor import Floor

    floor = Floor(0.01, 0.001, 0.013, [0.01], {}, block_floor=[0.01] * 4,
                  block_threshold=[0.013, 0.013, 0.02, 0.013])
    door = np.full(4, 100.0)
    loud = Candidate((), None, (), 0.5, np.full(4, 50.0))

    def drift(block_gaps):
        gaps = np.asarray(block_gaps, dtype=float)
        return Candidate(("stiffness_drift",), None, (), float(gaps.mean()), gaps * door)

    assert verdict_of(loud, drift([0.01, 0.012, 0.019, 0.009]), floor, door) == "explained"
    one_block = drift([0.008, 0.016, 0.01, 0.008])  # the total (0.0105) within its floor
    assert floor.consistent(one_block.gap)
    assert verdict_of(loud, one_block, floor, door) == "partly_explained"
    assert verdict_of(loud, one_block, floor) == "explained"  # without the blocks: the total's
    quiet = Candidate((), None, (), 0.011, np.array([1.0, 1.6, 1.0, 0.8]))
    assert verdict_of(quiet, quiet, floor, door) == "adequate"


def test_the_difference_mode_is_judged_only_once_the_total_is_in_its_floor():
    """While the total gap is significant the leaves' misfits fill the small difference mode
    and a coupling takes them up: a candidate that lowers only the difference mode is then not
    significant. Once the total is within its floor, the same change names it."""
    from busdoor_ros.core.gap.floor import Floor
    from busdoor_ros.core.gap.search import BlockNoise, judge

    floor = Floor(0.01, 0.001, 0.013, [0.01], {}, diff_floor=0.3, diff_sd=0.01,
                  diff_threshold=0.39)
    noise = BlockNoise(np.full(4, 0.1), np.full(4, 1.0))

    def cand(names, gap, gap_diff, diff_blocks):
        return Candidate(names, None, (), gap, np.full(4, 10.0 * gap), gap_diff=gap_diff,
                         diff_block_energy=np.asarray(diff_blocks, dtype=float))

    for total, named in ((0.2, False), (0.011, True)):
        ref = cand((), total, 0.9, [9.0, 9.0, 9.0, 9.0])
        seal = cand(("coupled_leaf",), total, 0.5, [5.0, 5.0, 5.0, 5.0])
        seal = judge(seal, ref, floor, 0.05, 3, noise)
        assert seal.significant is named
    # a total just above its floor that the candidate brings into it: the misfits are gone
    # from the total, so what it takes out of the difference mode counts (floor pair 28: a
    # door-sensor delay left 0.0182 for a threshold of 0.0178, the delay and the coupling 0.0173)
    ref = cand(("sensor_delay",), 0.0135, 0.9, [9.0, 9.0, 9.0, 9.0])
    pair = cand(("sensor_delay", "coupled_leaf"), 0.0129, 0.5, [5.0, 5.0, 5.0, 5.0])
    pair = judge(pair, ref, floor, 0.2, 3, noise)
    assert pair.significant and pair.improvement_rel < 0.2  # by the difference mode alone


def test_a_combination_ties_where_its_new_member_does_not_act():
    """One more effect is judged against the combination without it, whose members are
    refitted beside it: where the new one does not act, the residual left there moves by a
    share of itself (floor pair 45: friction then a clip, 0.257 -> 0.079, two quiet blocks up
    6 %, far above a tenth of their noise-floor energy). Below TIE_REL of that residual it is a
    tie; above it, or judged against the baseline, it is a loss."""
    from busdoor_ros.core.gap.floor import Floor
    from busdoor_ros.core.gap.search import TIE_REL, BlockNoise, judge

    floor = Floor(0.01, 0.001, 0.013, [0.01], {})
    noise = BlockNoise(np.full(4, 1.0))
    left = np.array([50.0, 50.0, 60.0, 55.0])  # what the sub-combination leaves
    ref = Candidate(("coulomb_friction",), None, (), 0.26, left)
    rise = 1 + 0.6 * TIE_REL
    clip = Candidate(("coulomb_friction", "sensor_clipping"), None, (), 0.08,
                     np.array([50.0 * rise, 50.0 * rise, 20.0, 20.0]))
    nested = judge(clip, ref, floor, 0.2, 3, noise, nested=True)
    assert nested.significant and nested.block_losses == 0
    flat = judge(clip, ref, floor, 0.2, 3, noise)
    assert not flat.significant and flat.block_losses == 2
    assert not clip.significant and clip.block_losses == 0  # judged copies; clip as it was
    worse = Candidate(clip.names, None, (), 0.08, np.array([60.0, 60.0, 20.0, 20.0]))
    worse = judge(worse, ref, floor, 0.2, 3, noise, nested=True)
    assert not worse.significant and worse.block_losses == 2


def test_effects_that_fit_different_blocks_are_tried_as_a_pair():
    """Friction fits the quiet held-out blocks, a clip the loud ones; each raises the blocks the
    other fits, so neither lowers the total gap alone. The pair that leaves least when each block
    takes the better member is the complementary one, not the two best singles by gap."""
    from busdoor_ros.core.gap.search import complementary

    none = Candidate((), None, (), 0.3, np.array([10.0, 10.0, 100.0, 100.0]))
    friction = Candidate(("coulomb_friction",), None, (), 0.31, np.array([1.0, 1.0, 120.0, 120.0]))
    clip = Candidate(("sensor_clipping",), None, (), 0.32, np.array([20.0, 20.0, 5.0, 5.0]))
    tone = Candidate(("tonal_force",), None, (), 0.29, np.array([9.0, 9.0, 95.0, 95.0]))
    step = Candidate(("stiffness_step",), None, (), 0.28, np.array([11.0, 11.0, 90.0, 90.0]))
    useless = Candidate(("impacts",), None, (), 0.5, np.array([30.0, 30.0, 300.0, 300.0]))
    pairs = complementary([tone, step, friction, clip, useless], none, 2)
    assert {c.names[0] for c in pairs[0]} == {"coulomb_friction", "sensor_clipping"}
    assert all(useless not in pair for pair in pairs) and len(pairs) == 2

def test_a_block_spent_at_a_rail_ties_at_the_typical_blocks_scale():
    """A block the door sensor spent pinned at a rail holds almost no residual (0.06 against 28
    in the others): a tenth of its own energy would make any refit there a loss. A block's tie
    is at least the median block's, so a partner that changes it by a tenth of a typical block's
    residual ties, and one that changes it by more still loses."""
    from busdoor_ros.core.gap.floor import Floor
    from busdoor_ros.core.gap.search import TIE_REL, BlockNoise, judge

    floor = Floor(0.01, 0.001, 0.013, [0.01], {})
    noise = BlockNoise(np.full(4, 0.01))
    left = np.array([0.06, 28.0, 28.0, 28.0])
    ref = Candidate(("sensor_clipping",), None, (), 0.2, left)
    typical = float(np.median(left))
    for rise, loses in ((0.5 * TIE_REL * typical, False), (2.0 * TIE_REL * typical, True)):
        pair = Candidate(("sensor_clipping", "coupled_leaf"), None, (), 0.1,
                         np.array([0.06 + rise, 20.0, 20.0, 20.0]))
        pair = judge(pair, ref, floor, 0.2, 4, noise, nested=True)  # no loss allowed
        assert pair.block_losses == int(loses) and pair.significant is not loses


def test_a_door_sensor_noisier_than_the_others_is_no_gap():
    """Half of a sensor pair's x / z difference is the noise of each only when both are equally
    noisy: for a door sensor with three times the others' noise it was 40 % low, and the
    difference of the leaves (where the portal's noise cancels) read as a significant gap. The
    leaves' difference holds both their noises: its rest goes to the noisier one."""
    sim = simulate(Scenario(duration_s=DURATION_S), seed=7)
    rec = sim.recording
    accel = {s: rec.accel_ms2(s).copy() for s in rec.sensors}
    extra_g = 0.004
    accel["right"] += np.random.default_rng(99).standard_normal(accel["right"].shape) * (
        extra_g * G_MS2)
    noisy = Recording(rec.time_s, accel, "m/s^2", "one noisy door sensor")
    fitted = set_up(noisy, SETTINGS)
    quiet = G_MS2 * np.hypot(Scenario().noise_g, (1 / 1024) / np.sqrt(12))
    levels = noise_levels(fitted[0])
    assert levels["left"] == pytest.approx(quiet, rel=0.1)
    assert levels["right"] == pytest.approx(np.hypot(quiet, extra_g * G_MS2), rel=0.1)
    assert diagnose(noisy, settings=SETTINGS, fitted=fitted).verdict == "adequate"


def test_a_second_effect_below_the_floor_is_judged_on_the_same_samples():
    """Where the first effect brings the gap within the floor, the second's saving has no
    margin over the floor to be measured by, but both models are judged on the same held-out
    samples, whose noise (here a door's response to a force nobody measures) both leave: a
    deterministic imprint a fifth of that noise's energy is found by the paired test; a
    second effect that fitted training noise (independent of the held-out noise) is not."""
    fs, n_block = 256.0, 1536
    split = split_blocks(8 * n_block + 256, fs, n_blocks=8)
    held = split.mask("held_out")
    rng = np.random.default_rng(3)
    t = np.arange(split.n_samples) / fs

    def door_response(x):  # a lightly damped door (10 Hz, zeta 0.05) driven by x
        w, z = 2 * np.pi * 10.0, 0.05
        f = np.fft.rfftfreq(x.size, 1 / fs)
        s = 2j * np.pi * f
        return np.fft.irfft(np.fft.rfft(x) * s * s / (s * s + 2 * z * w * s + w * w), x.size)

    leaves = ("left", "right")
    noise = {k: door_response(rng.standard_normal(t.size)) for k in leaves}
    level = np.sqrt(np.mean(noise["left"] ** 2))
    imprint = {k: np.sqrt(2 * 0.2) * level * np.sin(2 * np.pi * 23.0 * t + p)
               for k, p in zip(leaves, (0.3, 1.1), strict=True)}  # a fifth of the noise
    motion = {k: 10 * level * np.sin(2 * np.pi * 1.3 * t) for k in leaves}  # door energy

    def cand(names, r):
        res = Residual({k: np.where(held, r[k], 0.0) for k in leaves},
                       {k: np.where(held, motion[k], 0.0) for k in leaves}, held)
        return Candidate(names, None, (), res.gap(), res.block_energies(split), res)

    ref = cand(("first",), {k: noise[k] + imprint[k] for k in leaves})
    floor_gap = float(np.sum([np.sum(noise[k][held] ** 2) for k in leaves])
                      / np.sum([np.sum(motion[k][held] ** 2) for k in leaves]))
    floor = Floor(floor_gap, 0.1 * floor_gap, 1.3 * floor_gap, [floor_gap], {})
    assert floor.consistent(ref.gap)  # the first effect alone is within the floor
    blocks = BlockNoise(floor_gap * ref.residual.ref_block_energies(split),
                        held_out=split.held_out, lag=int(fs))
    both = cand(("first", "second"), {k: noise[k] + 0.1 * imprint[k] for k in leaves})
    assert paired_z(both, ref, blocks) > 10
    assert judge(both, ref, floor, 0.2, 3, blocks, nested=True).significant
    assert not judge(both, ref, floor, 0.2, 3, BlockNoise(blocks.total), nested=True).significant
    fitted_noise = {k: 0.1 * door_response(rng.standard_normal(t.size)) for k in leaves}
    spurious = cand(("first", "other"), {k: noise[k] + imprint[k] - fitted_noise[k]
                                         for k in leaves})
    assert paired_z(spurious, ref, blocks) < 3
    assert not judge(spurious, ref, floor, 0.2, 3, blocks, nested=True).significant


def test_a_coupling_below_the_floor_beside_a_tone_is_named():
    """Floor pair 33 on road excitation (unmeasured force 8 %, a 500 Hz logger, low-pass
    66 Hz): the tone alone is within the floor (0.0065 against a threshold of 0.010), so the
    coupling's saving had no margin over the floor and only the tone was named. Judged against
    the tone on the same held-out blocks, whose noise and force both leave, the coupling's
    saving is there in every block and far beyond chance: both named. The same door without
    the coupling is the tone alone."""
    leaves = {"left": LeafParams(80.0, 305511.68, 655.12),
              "right": LeafParams(80.0, 323334.17, 673.96)}
    coupling = Effect("coupled_leaf", {"k_c_n_per_m": 103169.65, "c_c_ns_per_m": 134.99})
    tone = Effect("tonal_force", {"f_n": 36.82, "freq_hz": 33.28, "phase_rad": 3.78})
    real = dict(disturbance_rel=0.079, noise_g=0.00124, noise_axes_rel=(1.55, 0.78, 0.91),
                quantum_g=2.0 * 8.0 / 2 ** 12, fs_hz=500.0, lowpass_hz=66.4)
    settings = Settings(discovery=False)
    for effects, named in (((coupling, tone), {"coupled_leaf", "tonal_force"}),
                           ((tone,), {"tonal_force"})):
        sim = simulate(Scenario(duration_s=52.836, leaves=leaves, effects=effects,
                                road_class="C", speed_kmh=39.4, **real), seed=1)
        fitted = set_up(sim.recording, settings)
        diag = diagnose(sim.recording, settings=settings, fitted=fitted)
        assert set(diag.effects) == named, (effects, diag.effects)
        assert diag.effect == "tonal_force" and diag.verdict == "explained"
        assert diag.floor.consistent(single(*fitted, "tonal_force").gap)
