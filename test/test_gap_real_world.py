"""The gap diagnosis on doors as they are: pushed by forces nobody measures, read through real
sensor chains (their own low-pass, word size, axes unequally noisy), saturating behind a
filter. Truth is the simulator's: the door is linear, or carries the named effect."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from busdoor_ros.core.effects import NAMED
from busdoor_ros.core.effects.measurement import soft_rails
from busdoor_ros.core.gap import floor as gap_floor
from busdoor_ros.core.gap.diagnose import Settings, diagnose
from busdoor_ros.core.gap.models import set_up
from busdoor_ros.core.recording import G_MS2
from busdoor_ros.core.sim import LEAVES, Effect, Scenario, simulate
from busdoor_ros.core.sim.scenario import DISTURBANCE_BAND_HZ

SETTINGS = Settings(n_blocks=6, combos=False, discovery=False)
# a real logger's chain: 50 Hz low-pass, 12 bits at +-4 g, the door-normal axis 1.6 x as noisy
# as the vertical one; the doors pushed by an unmeasured force 20 % of their response
REAL = dict(duration_s=30.0, disturbance_rel=0.2, lowpass_hz=50.0, quantum_g=8.0 / 4096,
            noise_axes_rel=(1.0, 1.6, 0.6), noise_g=0.003)


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def test_the_unmeasured_force_has_the_asked_share_of_the_door_response():
    """Superposition (the linear door): the door y with the force minus without it is the
    force's own response, disturbance_rel of the response to the portal, in its band."""
    plain = Scenario(duration_s=30.0, noise_g=0.0, quantum_g=0.0)
    without = simulate(plain, seed=2).truth.door_accel_ms2
    forced = simulate(dataclasses.replace(plain, disturbance_rel=0.15), seed=2).truth
    for leaf in LEAVES:
        response = forced.door_accel_ms2[leaf] - without[leaf]
        assert _rms(response) == pytest.approx(0.15 * _rms(without[leaf]), rel=0.02)
        spectrum = np.abs(np.fft.rfft(response)) ** 2
        f_hz = np.fft.rfftfreq(response.size, 1 / 256.0)
        lo, hi = DISTURBANCE_BAND_HZ
        assert spectrum[(f_hz >= lo) & (f_hz <= hi)].sum() > 0.95 * spectrum.sum()
    left = forced.door_accel_ms2["left"] - without["left"]
    right = forced.door_accel_ms2["right"] - without["right"]
    assert abs(np.corrcoef(left, right)[0, 1]) < 0.1  # independent per leaf


@pytest.fixture(scope="module")
def linear():
    return diagnose(simulate(Scenario(**REAL), seed=11).recording, settings=SETTINGS)


def test_a_linear_door_under_unmeasured_forcing_is_adequate(linear):
    """The force's response is uncorrelated with the portal: no model of the input predicts it,
    so it is floor, named as unmeasured forcing, and the linear door is `adequate`."""
    diag = linear
    assert diag.verdict == "adequate", (diag.gap_before, diag.floor.threshold)
    for leaf in LEAVES:
        part = diag.floor.parts[leaf]
        assert part["unmeasured_forcing_share"] > 0.5, part
        assert part["residual_predictable_share"] < 0.15, part
    json_floor = diag.to_json()["floor"]
    assert set(json_floor["parts"]) == set(LEAVES)


def test_the_same_door_with_a_cubic_spring_is_still_explained_cubic(linear):
    sim = simulate(Scenario(**REAL, effects=(Effect("cubic_stiffness", {"k3_n_per_m3": 1.2e12}),)),
                   seed=11)
    diag = diagnose(sim.recording, settings=SETTINGS)
    assert diag.verdict == "explained" and diag.effects == ("cubic_stiffness",), (
        diag.verdict, diag.effects, diag.gap_before, diag.gap_after, diag.floor.threshold)
    k3 = diag.chosen.fit.term("cubic_stiffness").params["k3_n_per_m3"]
    assert k3 == pytest.approx(1.2e12, rel=0.5)
    # the floor did not swallow the spring: the same force (same seed) reads about the same
    for leaf in LEAVES:
        forced, plain = (d.floor.parts[leaf]["unmeasured_forcing_rms_ms2"] for d in (diag, linear))
        assert forced < 1.5 * plain, (forced, plain)


def test_a_spring_hidden_under_the_floor_is_named_by_the_paired_held_out_test(linear):
    """A weaker spring on the same door: the baseline's gap stays within the floor the force
    makes, yet the spring's fit, judged on the same held-out samples as the baseline, removes
    more of their residual than chance does there: `explained` cubic, not `adequate`."""
    sim = simulate(Scenario(**REAL, effects=(Effect("cubic_stiffness", {"k3_n_per_m3": 5e11}),)),
                   seed=11)
    diag = diagnose(sim.recording, settings=SETTINGS)
    assert diag.floor.consistent(diag.gap_before, diag.gap_diff_base)  # the case in question
    assert diag.verdict == "explained" and diag.effects == ("cubic_stiffness",), (
        diag.verdict, diag.effects, diag.gap_before, diag.gap_after, diag.floor.threshold)
    k3 = diag.chosen.fit.term("cubic_stiffness").params["k3_n_per_m3"]
    assert k3 == pytest.approx(5e11, rel=0.5)
    assert linear.verdict == "adequate" and not linear.effects  # the same door without it


def test_a_clip_behind_the_sensor_filter_is_found_with_its_rails():
    """Saturation before the sensor's own low-pass: no flat tops, the clipped tops ring; the
    amplitude distribution still piles up at +- full scale with a sharp edge."""
    full_scale_g = 0.07
    effects = (Effect("sensor_clipping", {"full_scale_g": full_scale_g}),)
    sim = simulate(Scenario(**{**REAL, "lowpass_hz": 40.0, "disturbance_rel": 0.1},
                            effects=effects), seed=12)
    rec = sim.recording
    y, quantum = rec.axis_ms2("left", "y"), 8.0 / 4096 * G_MS2
    assert np.max(np.abs(y)) > 1.1 * full_scale_g * G_MS2  # no flat top: the tops ring past it
    level = soft_rails(y, quantum)
    assert level and level[0] / G_MS2 == pytest.approx(full_scale_g, rel=0.05)
    diag = diagnose(rec, settings=SETTINGS)
    assert "sensor_clipping" in diag.effects, (diag.verdict, diag.effects)
    found = diag.chosen.terms[list(diag.chosen.names).index("sensor_clipping")].params
    assert found["full_scale_g"] == pytest.approx(full_scale_g, rel=0.05)


def test_a_light_clip_behind_the_filter_is_found_on_both_signs():
    """A clip at 0.1 g behind a 40 Hz low-pass pins a tenth of the samples: the densest bin of
    the top of |y| is still the bulk's, but both signs pile up at the same level (2 x the span
    below), which no smooth signal does; the rail is that level."""
    full_scale_g = 0.1
    sim = simulate(Scenario(**{**REAL, "lowpass_hz": 40.0, "disturbance_rel": 0.1},
                            effects=(Effect("sensor_clipping", {"full_scale_g": full_scale_g}),)),
                   seed=12)
    y, quantum = sim.recording.axis_ms2("left", "y"), 8.0 / 4096 * G_MS2
    level = soft_rails(y, quantum)
    assert level and level[0] / G_MS2 == pytest.approx(full_scale_g, rel=0.03)
    assert soft_rails(y * (1.0 + 0.5 * (y > 0)), quantum) == []  # one sign 1.5 x the other


def test_a_few_noisy_samples_past_the_ringing_do_not_unmake_a_rail():
    """The sensor's noise rides on the ringing tops and carries a few samples further than
    any ringing (a clip at 0.071 g read up to 0.092 g on the bus floor): the rail stands; a
    sign whose tail runs on well past the level has none."""
    full_scale_g = 0.07
    sim = simulate(Scenario(**{**REAL, "lowpass_hz": 40.0, "disturbance_rel": 0.1},
                            effects=(Effect("sensor_clipping", {"full_scale_g": full_scale_g}),)),
                   seed=12)
    y, quantum = sim.recording.axis_ms2("left", "y").copy(), 8.0 / 4096 * G_MS2
    spikes = np.random.default_rng(0).choice(y.size, 6, replace=False)
    y[spikes] = 1.4 * full_scale_g * G_MS2 * np.sign(y[spikes])
    level = soft_rails(y, quantum)
    assert level and level[0] / G_MS2 == pytest.approx(full_scale_g, rel=0.05)
    rng = np.random.default_rng(1)
    past = rng.choice(y.size, y.size // 20, replace=False)  # a tail that runs on: no rail
    y[past] = rng.uniform(1.35, 2.0, past.size) * full_scale_g * G_MS2 * np.sign(y[past])
    assert soft_rails(y, quantum) == []


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_no_rail_in_a_smooth_random_signal(seed):
    """A narrow-band Gaussian door response, filtered and quantised, has no pile-up at its
    extremes: no rail is read into it."""
    sim = simulate(Scenario(**REAL), seed=seed)
    for leaf in LEAVES:
        assert soft_rails(sim.recording.axis_ms2(leaf, "y"), 8.0 / 4096 * G_MS2) == []


def test_no_rail_in_a_tone_dominated_door():
    """A steady tone piles up on both signs at its amplitude (1.8-1.9 x the span below) like a
    light clip, but every excursion reaches it, where a clipped random response has many that
    stay below: no rail."""
    tone = Effect("tonal_force", {"f_n": 300.0, "freq_hz": 18.0, "phase_rad": 0.0})
    sim = simulate(Scenario(road_class="A", duration_s=30.0, effects=(tone,)), seed=3)
    y = sim.recording.axis_ms2("left", "y")
    assert soft_rails(y, float(np.diff(np.unique(y)).min())) == []


def test_the_force_hidden_under_the_portal_noise_at_resonance_is_read_from_the_leaves_difference():
    """Near the door's resonance each door's residual holds the portal's noise passed through
    the door, several times the unmeasured force there; the leaves' difference does not (the
    portal's noise cancels in it): the force the floor adds there is the simulator's."""
    scenario = Scenario(duration_s=40.0, disturbance_rel=0.1, noise_g=0.004, road_class="C",
                        speed_kmh=30.0)
    for seed in (1, 2):
        sim = simulate(scenario, seed=seed)
        quiet = simulate(dataclasses.replace(scenario, disturbance_rel=0.0), seed=seed)
        p, b, memo = set_up(sim.recording, Settings(n_blocks=6))
        spectra = gap_floor.floor_spectra(p, b, memo)
        fs = p.data.fs_hz
        f_hz = np.fft.rfftfreq(int(round(fs)), 1 / fs)
        for leaf in LEAVES:
            b_z, b_zd = spectra.modal[leaf]
            # the true force per unit mass: its response through the door's law
            response = (sim.recording.axis_ms2(leaf, "y") - quiet.recording.axis_ms2(leaf, "y"))
            s = 2j * np.pi * np.maximum(np.fft.rfftfreq(response.size, 1 / fs), 1e-3)
            force = np.fft.irfft(np.fft.rfft(response) * (s * s + b_zd * s + b_z) / (s * s),
                                 response.size)
            true = gap_floor.noise_psd(force[int(2 * fs):], fs, median=False)
            near = np.abs(f_hz - np.sqrt(b_z) / (2 * np.pi)) <= 2.0
            ratio = spectra.force[leaf][near].sum() / true[near].sum()
            assert 0.7 < ratio < 1.4, (seed, leaf, ratio)


def test_a_sibling_that_brings_the_gap_into_the_floor_is_not_explained_when_a_term_is_left():
    """A stiffness that drifts, diagnosed without the drift in the library: a step brings the
    held-out gap into the floor, but a term of the discovery's library (a second step) still
    lowers the held-out residual on the paired test: `partly_explained`, the term said. With
    the drift in the library: `explained`, nothing left."""
    sim = simulate(Scenario(**{**REAL, "disturbance_rel": 0.1},
                            effects=(Effect("stiffness_drift", {"dk_rel": -0.12}),)), seed=3)
    without = Settings(n_blocks=6, candidates=tuple(n for n in NAMED if n != "stiffness_drift"))
    diag = diagnose(sim.recording, settings=without)
    assert diag.effects == ("stiffness_step",)
    assert diag.floor.consistent(diag.gap_after)  # the case in question
    assert diag.verdict == "partly_explained" and diag.discovered, (diag.verdict, diag.discovered)
    right = diagnose(sim.recording, settings=Settings(n_blocks=6))
    assert right.verdict == "explained" and right.effects == ("stiffness_drift",)
    assert not right.discovered


def test_a_sibling_within_the_floor_that_misses_one_block_is_not_explained():
    """A stiffness step at 17 s on a drive quiet from 7.5 to 27 s, diagnosed without the step in
    the library (and no discovery): a drift brings the total held-out gap within its floor, the
    quiet blocks weighing little in it, but the last block, where the ramp has gone on past the
    step's level, stands above its own threshold: `partly_explained`. With the step in the
    library: `explained`, every block within its threshold."""
    road = simulate(Scenario(noise_g=0.0, quantum_g=0.0), seed=6).recording
    quiet = np.where((road.time_s > 7.5) & (road.time_s < 27.0), 0.5, 1.0)
    chain = {**REAL, "disturbance_rel": 0.1}  # the drive sets the length (52.8 s)
    step = (Effect("stiffness_step", {"dk_rel": -0.08, "t_step_s": 17.0}),)
    rec = simulate(Scenario(**chain, base_accel_ms2=road.accel["portal"][:, 1] * G_MS2 * quiet,
                            effects=step), seed=6).recording
    without = Settings(candidates=tuple(n for n in NAMED if n != "stiffness_step"),
                       discovery=False)
    diag = diagnose(rec, settings=without)
    assert diag.effects == ("stiffness_drift",)
    assert diag.floor.consistent(diag.gap_after)  # the case in question
    over = [b for b in diag.blocks if b["gap_after"] > b["threshold"]]
    assert diag.verdict == "partly_explained" and over, (diag.verdict, diag.blocks)
    assert over[-1]["span_s"][1] == pytest.approx(rec.time_s[-1], abs=0.1)
    right = diagnose(rec, settings=Settings(discovery=False))
    assert right.verdict == "explained" and right.effects == ("stiffness_step",)
    assert all(b["gap_after"] <= b["threshold"] for b in right.blocks)


def test_a_coupling_under_the_floor_with_no_named_effect_for_it_is_unexplained_not_adequate():
    """The leaves coupled by a spring, under a force 15 % of their response, coupled_leaf
    withheld from the library: both gaps stay within their floors and no named effect is
    significant, yet the discovery's other-leaf term lowers the held-out residual on the
    paired test: `unexplained`, the term said (the gap is real and goes with the other leaf).
    The same door without the spring: `adequate`, nothing discovered."""
    chain = {**REAL, "disturbance_rel": 0.15}
    coupled = (Effect("coupled_leaf", {"k_c_n_per_m": 1e5, "c_c_ns_per_m": 50.0}),)
    without = Settings(n_blocks=6, candidates=tuple(n for n in NAMED if n != "coupled_leaf"))
    diag = diagnose(simulate(Scenario(**chain, effects=coupled), seed=3).recording,
                    settings=without)
    assert diag.floor.consistent(diag.gap_before, diag.gap_diff_base)  # the case in question
    assert diag.verdict == "unexplained" and not diag.effects, (diag.verdict, diag.effects)
    assert {t["term"] for t in diag.discovered} & {"z_other", "z'_other"}, diag.discovered
    assert diag.unexplained_share == 1.0
    linear = diagnose(simulate(Scenario(**chain), seed=3).recording, settings=without)
    assert linear.verdict == "adequate" and not linear.discovered, linear.discovered


def test_a_tilted_door_sensor_with_no_named_effect_for_it_is_unexplained_with_the_reading_term():
    """The door sensors' y axes tilted 0.03 rad towards z, under a force 15 % of the door
    response, sensor_misalignment withheld from the library: the gap stays within the floor
    and no other named effect reads the door's own axes, yet the held-out residual goes with
    them. The discovery's reading term (the door y as read, regressed on its own x / z
    readings) lowers the held-out gap on the paired test: `unexplained`, the term said, not
    `adequate`. The same door untilted: `adequate`, nothing discovered."""
    chain = {**REAL, "disturbance_rel": 0.15}
    tilt = (Effect("sensor_misalignment", {"tilt_z_rad": 0.03, "tilt_x_rad": 0.0}),)
    without = Settings(n_blocks=6, candidates=tuple(n for n in NAMED
                                                    if n != "sensor_misalignment"))
    diag = diagnose(simulate(Scenario(**chain, effects=tilt), seed=5).recording,
                    settings=without)
    assert diag.floor.consistent(diag.gap_before, diag.gap_diff_base)  # the case in question
    assert diag.verdict == "unexplained" and not diag.effects, (diag.verdict, diag.effects)
    reading = [t for t in diag.discovered if t["term"] == "door y reads its x / z"]
    assert reading and reading[0]["gap"] < 0.9 * reading[0]["gap_without"], diag.discovered
    linear = diagnose(simulate(Scenario(**chain), seed=5).recording, settings=without)
    assert linear.verdict == "adequate" and not linear.discovered, linear.discovered


def test_a_clip_and_a_tilt_together_are_named_with_the_tilt_read_against_the_clipped_model():
    """Door sensors tilted 0.15 rad towards z that also saturate at 0.18 g: the pair is named,
    and the tilt is estimated against what the sensors would read of the clip's model (its
    rails on it), not against the baseline, whose misfit of the clipped tops went with the
    door's x: the code before read 0.35 rad towards x, where the simulator has none."""
    effects = (Effect("sensor_clipping", {"full_scale_g": 0.18}),
               Effect("sensor_misalignment", {"tilt_z_rad": 0.15, "tilt_x_rad": 0.0}))
    sim = simulate(Scenario(**{**REAL, "disturbance_rel": 0.1}, effects=effects), seed=1)
    settings = Settings(n_blocks=6, discovery=False, candidates=(
        "sensor_clipping", "sensor_misalignment", "tonal_force", "impacts"))
    diag = diagnose(sim.recording, settings=settings)
    assert set(diag.effects) == {"sensor_clipping", "sensor_misalignment"}, diag.effects
    tilt = diag.chosen.terms[list(diag.chosen.names).index("sensor_misalignment")].params
    for leaf in LEAVES:
        assert abs(tilt[f"{leaf}_tilt_x_rad"]) < 0.06, tilt
        assert 0.07 < tilt[f"{leaf}_tilt_z_rad"] < 0.2, tilt
