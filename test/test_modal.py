"""Estimators against closed forms and the simulator's truth; no-signal detection; streaming.

Ground truth: (a) base-excited SDOF responses synthesised in the frequency domain with the exact
transmissibility (a long periodic record, from which a non-periodic window is cut), and
(b) busdoor_ros.core.sim, whose truth holds the leaves' f0 and zeta.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from busdoor_ros.core.modal import (
    Analyzer,
    AnalyzerConfig,
    analyze_recording,
    analyze_whole,
    diagnostic_level,
    fit_transmissibility,
    fit_whittle,
    transmissibility,
)
from busdoor_ros.core.modal.baselines import thesis_app_a, welch_half_power
from busdoor_ros.core.modal.sdof import peak_gain, transmissibility_terms
from busdoor_ros.core.recording import G_MS2, Recording, stamps_ns
from busdoor_ros.core.sensor_chain import delay
from busdoor_ros.core.sim import LeafParams, Scenario, simulate

FS = 256.0


def synth(f0_hz, zeta, seed, duration_s=60.0, noise_rel=0.1):
    """(portal, door, noise std) in m/s^2: coloured base excitation through the exact H."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * FS)
    big = 4 * n
    f = np.fft.rfftfreq(big, 1 / FS)
    colour = np.abs(transmissibility(f, 1.7, 0.3)) * 0.5 + 0.05  # bus body peak + floor
    x_k = (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size)) * colour
    x_k[0] = 0
    portal = np.fft.irfft(x_k, big)[n : 2 * n]
    door = np.fft.irfft(x_k * transmissibility(f, f0_hz, zeta), big)[n : 2 * n]
    sigma = noise_rel * door.std()
    return (portal + sigma * rng.standard_normal(n), door + sigma * rng.standard_normal(n), sigma)


def test_transmissibility_closed_forms_and_derivatives():
    f0, zeta = 10.44, 0.064
    assert transmissibility(np.array([0.0]), f0, zeta)[0] == 1.0
    # |H(f0)| = sqrt(1 + 4 zeta^2) / (2 zeta): at r = 1 the denominator is 2 i zeta
    at_f0 = abs(transmissibility(np.array([f0]), f0, zeta)[0])
    assert at_f0 == pytest.approx(np.sqrt(1 + 4 * zeta**2) / (2 * zeta), rel=1e-12)
    assert peak_gain(zeta) == pytest.approx(at_f0, rel=1e-12)
    r = np.linspace(0.2, 3.0, 29)  # H = (1 + 2 i zeta r) / (1 - r^2 + 2 i zeta r)
    closed = (1 + 2j * zeta * r) / (1 - r**2 + 2j * zeta * r)
    np.testing.assert_allclose(transmissibility(r * f0, f0, zeta), closed, rtol=1e-12)
    f = np.linspace(5, 20, 50)
    h, _, dh_f0, dh_z, _, _ = transmissibility_terms(f, f0, zeta)
    eps = 1e-6
    num_f0 = (transmissibility(f, f0 + eps, zeta) - transmissibility(f, f0 - eps, zeta)) / 2 / eps
    num_z = (transmissibility(f, f0, zeta + eps) - transmissibility(f, f0, zeta - eps)) / 2 / eps
    assert np.allclose(dh_f0, num_f0, rtol=1e-6) and np.allclose(dh_z, num_z, rtol=1e-6)
    assert np.allclose(h, LeafParams.from_modal(f0, zeta).transmissibility(f), rtol=1e-12)


def _fits(n_runs=16):
    out = []
    for seed in range(n_runs):
        rng = np.random.default_rng(100 + seed)
        f0, zeta = rng.uniform(8, 14), rng.uniform(0.02, 0.1)
        portal, door, sigma = synth(f0, zeta, seed)
        freq = np.fft.rfftfreq(door.size, 1 / FS)
        x_k, y_k = np.fft.rfft(portal), np.fft.rfft(door)
        noise = door.size * sigma**2
        band = (0.65 * f0, 1.35 * f0)
        ref = fit_transmissibility(freq, x_k, y_k, 1.03 * f0, 1.4 * zeta, noise, noise, band)
        oo = fit_whittle(freq, np.abs(y_k) ** 2, 1.03 * f0, 1.4 * zeta, noise, band)
        out.append((f0, zeta, ref, oo))
    return out


@pytest.fixture(scope="module")
def fits():
    return _fits()


def test_reference_fit_finds_truth_within_its_interval(fits):
    z_f0 = [(r.f0_hz - f0) / r.f0_se_hz for f0, _, r, _ in fits]
    z_zeta = [(r.zeta - zeta) / r.zeta_se for _, zeta, r, _ in fits]
    rel_zeta = [abs(r.zeta - zeta) / zeta for _, zeta, r, _ in fits]
    assert all(r.converged for *_, r, _ in fits)
    assert max(map(abs, z_f0)) < 4 and max(map(abs, z_zeta)) < 4  # no outliers
    assert 0.5 < np.std(z_f0) < 1.5 and 0.5 < np.std(z_zeta) < 1.5  # calibrated errors
    assert np.median(rel_zeta) < 0.05  # far below the 1/60 Hz resolution limit


def test_output_only_whittle_fit_is_unbiased_and_calibrated(fits):
    z_f0 = [(o.f0_hz - f0) / o.f0_se_hz for f0, _, _, o in fits]
    z_zeta = [(o.zeta - zeta) / o.zeta_se for _, zeta, _, o in fits]
    assert max(map(abs, z_f0)) < 4 and max(map(abs, z_zeta)) < 4
    assert 0.5 < np.std(z_zeta) < 1.5
    assert np.median([abs(o.f0_hz - f0) / f0 for f0, _, _, o in fits]) < 0.003


def test_thesis_method_shifts_the_peak_and_half_power_is_resolution_bound():
    f0, zeta = 10.44, 0.02
    _, door, _ = synth(f0, zeta, seed=5, noise_rel=0.02)
    f_thesis, _ = thesis_app_a(door, FS)
    # lfilter along frequency delays the spectrum: its peak moves up by about the filter's
    # group delay at DC (Butterworth order 4, Wn 0.1: ~8 bins).
    df = FS / door.size
    assert f_thesis - f0 > 4 * df
    # A peak narrower than the resolution: half-power widths are bounded by it, the ML fit not.
    f0, zeta = 10.44, 0.004  # half-power band 2 zeta f0 = 0.084 Hz < Welch's 0.125 Hz bins
    portal, door, sigma = synth(f0, zeta, seed=6, noise_rel=0.02)
    _, zeta_welch = welch_half_power(door, FS)
    _, zeta_thesis = thesis_app_a(door, FS)
    assert zeta_welch > 1.5 * zeta and zeta_thesis > 1.5 * zeta
    freq = np.fft.rfftfreq(door.size, 1 / FS)
    noise = door.size * sigma**2
    fit = fit_transmissibility(
        freq, np.fft.rfft(portal), np.fft.rfft(door), f0, 0.01, noise, noise, (8.0, 13.0)
    )
    assert abs(fit.zeta - zeta) < 0.1 * zeta


def _push_all(analyzer, rec, chunk):
    ns = stamps_ns(rec.time_s)
    results = []
    for i in range(0, rec.n_samples, chunk):
        for s in rec.sensors:
            analyzer.push(s, ns[i : i + chunk], rec.accel_ms2(s)[i : i + chunk])
        results += analyzer.poll()
    return results


@pytest.fixture(scope="module")
def sim60():
    return simulate(Scenario(duration_s=60.0), seed=7)


@pytest.mark.parametrize(
    "options", [{}, {"decimate": 4}, {"bandpass_hz": (4.0, 40.0)}], ids=["plain", "dec4", "bp"]
)
def test_analyzer_finds_the_simulators_truth(sim60, options):
    whole = analyze_whole(sim60.recording, AnalyzerConfig(**options))
    truth = sim60.truth
    for leaf, est in whole.estimates.items():
        assert est.quality == "good" and est.mode == "reference"
        se_f0 = (est.f0_hz_ci95[1] - est.f0_hz_ci95[0]) / 2 / 1.96
        se_zeta = (est.zeta_ci95[1] - est.zeta_ci95[0]) / 2 / 1.96
        assert abs(est.f0_hz - truth.f0_hz[leaf]) < 4 * se_f0
        assert abs(est.zeta - truth.zeta[leaf]) < 4 * se_zeta
        if "bandpass_hz" in options:  # the band-pass removes the excitation band
            assert est.excitation_hz is None
        else:
            assert abs(est.excitation_hz - truth.excitation_hz) < 0.5  # broad body peak


def test_streaming_is_independent_of_chunking(sim60):
    rec = sim60.recording.select(0.0, 30.0)
    cfg = AnalyzerConfig(window_s=20.0, hop_s=5.0, min_window_s=10.0)
    big = _push_all(Analyzer(cfg), rec, 1000)
    small = _push_all(Analyzer(cfg), rec, 7)
    assert [r.t_end_s for r in big] == [r.t_end_s for r in small] and len(big) >= 3
    for a, b in zip(big, small, strict=True):
        for leaf in a.estimates:
            ea, eb = a.estimates[leaf], b.estimates[leaf]
            assert ea.quality == eb.quality
            if ea.has_estimate:
                assert abs(ea.f0_hz - eb.f0_hz) < 1e-9 and abs(ea.zeta - eb.zeta) < 1e-9
    rolled = analyze_recording(rec, cfg)
    assert [r.t_end_s for r in rolled] == [r.t_end_s for r in big]
    assert rolled[-1].estimates["left"].f0_hz == pytest.approx(
        big[-1].estimates["left"].f0_hz, abs=1e-9
    )


def test_a_live_stream_on_a_1_ms_clock_runs_at_its_true_rate(sim60):
    """A logger stamping 256 Hz samples with a 1 ms clock (steps of 3 and 4 ms): the live
    analyzer's grid is 256 Hz from a line through the first stamps, not the median step's 250,
    and its f0 / zeta are the exact-stamp stream's within their intervals."""
    rec = sim60.recording.select(0.0, 30.0)
    cfg = AnalyzerConfig(window_s=20.0, hop_s=5.0, min_window_s=10.0)
    exact, coarse = Analyzer(cfg), Analyzer(cfg)
    ns = stamps_ns(rec.time_s)
    ms = ns // 1_000_000 * 1_000_000
    for i in range(0, rec.n_samples, 64):
        for s in rec.sensors:
            exact.push(s, ns[i:i + 64], rec.accel_ms2(s)[i:i + 64])
            coarse.push(s, ms[i:i + 64], rec.accel_ms2(s)[i:i + 64])
    assert coarse.fs_hz == pytest.approx(256.0, rel=2e-3) and exact.fs_hz == 256.0
    a, b = exact.poll()[-1], coarse.poll()[-1]
    for leaf, ea in a.estimates.items():
        eb = b.estimates[leaf]
        assert ea.f0_hz_ci95[0] <= eb.f0_hz <= ea.f0_hz_ci95[1]
        assert ea.zeta_ci95[0] <= eb.zeta <= ea.zeta_ci95[1]


def test_excitation_peak_at_f0_fools_output_only_but_not_reference():
    leaves = {"left": LeafParams.from_modal(10.0, 0.05), "right": LeafParams.from_modal(12.0, 0.05)}
    sim = simulate(Scenario(duration_s=60.0, leaves=leaves, tonal_portal=((10.3, 0.5),)), seed=3)
    ref = analyze_whole(sim.recording, AnalyzerConfig()).estimates["left"]
    oo = analyze_whole(
        sim.recording, AnalyzerConfig(sensors=("left", "right"), reference="")
    ).estimates["left"]
    assert ref.mode == "reference" and oo.mode == "output-only"
    assert abs(ref.f0_hz - 10.0) < 0.01 and abs(ref.zeta - 0.05) < 0.005
    assert abs(oo.f0_hz - 10.0) > 5 * abs(ref.f0_hz - 10.0) or abs(oo.zeta - 0.05) > 0.01


def test_output_only_mode_on_the_simulator(sim60):
    est = analyze_whole(
        sim60.recording, AnalyzerConfig(sensors=("left", "right"), reference="")
    ).estimates
    for leaf, e in est.items():
        assert e.mode == "output-only" and e.method == "whittle-ml"
        assert abs(e.f0_hz - sim60.truth.f0_hz[leaf]) / sim60.truth.f0_hz[leaf] < 0.01
        assert abs(e.zeta - sim60.truth.zeta[leaf]) / sim60.truth.zeta[leaf] < 0.3


def _with(rec: Recording, sensor: str, y_g: np.ndarray) -> Recording:
    accel = {s: v.copy() for s, v in rec.accel.items()}
    accel[sensor][:, 1] = y_g
    return Recording(rec.time_s, accel, rec.units, "modified")


@pytest.fixture(scope="module")
def short():
    return simulate(Scenario(duration_s=30.0), seed=11).recording


def _left(rec, **cfg):
    return analyze_whole(rec, AnalyzerConfig(**cfg)).estimates["left"]


def test_no_signal_standing_bus(short):
    quiet = Scenario(duration_s=30.0, speed_kmh=0.1, road_class="A")
    rec = simulate(quiet, seed=2).recording
    noise = np.random.default_rng(0).standard_normal((3, rec.n_samples)) * 0.002
    rec = Recording(
        rec.time_s,
        {s: np.column_stack([n, n, n + 1.0]) for s, n in zip(rec.sensors, noise, strict=True)},
        "g",
        "standing",
    )
    est = _left(rec)
    assert not est.has_estimate and est.quality == "no-signal" and "no excitation" in est.reason


def test_dead_saturated_and_gappy_sensors_are_faults(short):
    dead = _left(_with(short, "left", np.full(short.n_samples, 0.01)))
    assert dead.quality == "fault" and "dead" in dead.reason and not dead.has_estimate
    y = short.accel["left"][:, 1].copy()
    clipped = _left(_with(short, "left", np.clip(y, -0.05, 0.05)))  # flat tops, no level given
    assert (
        clipped.quality == "fault"
        and "saturated" in clipped.reason
        and "flat tops" in clipped.reason
    )
    rail = _left(_with(short, "left", y), clip_level_ms2=0.9 * np.abs(y).max() * G_MS2)
    assert rail.quality == "fault" and "full scale" in rail.reason
    keep = np.ones(short.n_samples, dtype=bool)
    keep[1000 : 1000 + int(0.05 * short.n_samples)] = False  # 5 % of the window missing
    gappy = Recording(short.time_s[keep], {s: v[keep] for s, v in short.accel.items()}, "g")
    est = _left(gappy)
    assert est.quality == "fault" and "gaps" in est.reason


def test_large_free_peaks_are_not_saturation(short):
    gain = 3.0 / np.abs(short.accel["left"][:, 1]).max()  # door peaks of 3 g, never flat
    loud = Recording(short.time_s, {s: v * gain for s, v in short.accel.items()}, "g", "loud")
    est = _left(loud)
    plain = _left(short)
    assert est.quality == plain.quality == "good"
    assert est.f0_hz == pytest.approx(plain.f0_hz, rel=1e-3)


def _delayed(delay_s: float, seed: int = 5):
    """A 40 s recording whose door sensors lag the portal by delay_s (pre-roll cut)."""
    sim = simulate(Scenario(duration_s=42.0), seed=seed)
    rec = sim.recording
    for leaf in ("left", "right"):
        rec.accel[leaf][:, 1] = delay(rec.accel[leaf][:, 1], delay_s, rec.fs_hz)
    return rec.select(2.0), sim.truth


@pytest.mark.parametrize("delay_s", [0.0, 0.0098, -0.004])
def test_sensor_delay_is_estimated_and_damping_stays_unbiased(delay_s):
    rec, truth = _delayed(delay_s)
    for leaf, est in analyze_whole(rec, AnalyzerConfig(input_model="foh")).estimates.items():
        assert est.quality == "good", est.reason
        assert est.delay_s == pytest.approx(delay_s, abs=5e-4)
        lo, hi = est.delay_s_ci95
        assert lo < delay_s < hi
        assert est.zeta == pytest.approx(truth.zeta[leaf], rel=0.1)
        assert est.f0_hz == pytest.approx(truth.f0_hz[leaf], rel=3e-3)


def test_unmodelled_delay_makes_the_fit_suspect_not_good():
    rec, truth = _delayed(0.0098)
    cfg = AnalyzerConfig(input_model="foh", fit_delay=False)  # the estimator before delays
    for leaf, est in analyze_whole(rec, cfg).estimates.items():
        assert est.zeta < 0.8 * truth.zeta[leaf]  # the phase ramp read as damping
        assert est.quality == "suspect" and "misfit" in est.reason
        assert est.gof_stat > cfg.gof_min_stat and est.gof_p < cfg.gof_alpha


def test_held_door_has_no_resonance(short):
    portal_y = short.accel["portal"][:, 1]
    noise = np.random.default_rng(1).standard_normal(short.n_samples) * 0.002
    est = _left(_with(short, "left", portal_y + noise))  # leaf moves with the portal
    assert not est.has_estimate and "no resonance" in est.reason
    assert diagnostic_level(est, 10.44, 0.05)[0] == "WARN"


def test_counters_and_nan_handling(short):
    cfg = AnalyzerConfig(window_s=20.0, min_window_s=10.0, clip_level_ms2=2 * G_MS2)
    an = Analyzer(cfg)
    ns = stamps_ns(short.time_s)
    y = short.accel_ms2("left").copy()
    y[500:510, 1] = np.nan
    y[600, 1] = 50.0  # one clipped sample (> 2 g)
    for s in short.sensors:
        an.push(s, ns, y if s == "left" else short.accel_ms2(s))
    an.push("left", ns[-5:], y[-5:])  # 4 stamps older than the newest, 1 equal to it
    step = 10**9 // 256
    after = ns[-1] + step * (5 + np.arange(4))  # a gap of 4 missing samples, then 4 more
    an.push("left", after, y[-4:])  # (the grid is given 3 samples behind the newest)
    c = an.channels["left"].counters
    assert c.nan == 10 and c.clipped == 1
    assert c.duplicates == 1 and c.out_of_order == 4
    assert c.gaps == 1 and c.missing == 4
    result = an.flush()
    assert result.estimates["left"].has_estimate  # a few bad samples do not stop it


def test_diagnostic_levels(sim60):
    est = analyze_whole(sim60.recording, AnalyzerConfig()).estimates["left"]
    f0 = est.f0_hz
    assert diagnostic_level(est, f0, 0.05)[0] == "OK"
    assert diagnostic_level(est, f0 * 1.2, 0.05)[0] == "WARN"  # drifted from the baseline
    assert diagnostic_level(replace(est, quality="fault"), f0, 0.05)[0] == "ERROR"
    level, text = diagnostic_level(replace(est, delay_s=0.0031), f0, 0.05, delay_warn_s=0.002)
    assert level == "WARN" and "left sensor lags the portal by 3.1 ms" in text
    assert diagnostic_level(replace(est, delay_s=-0.0015), f0, 0.05, 0.002)[0] == "OK"


@pytest.mark.parametrize(("d1", "d2"), [(8, 200), (20, 800), (60, 1500), (16, np.inf)])
def test_goodness_of_fit_tail_matches_the_exact_f_distribution(d1, d2):
    import scipy.stats

    from busdoor_ros.core.modal.fit import f_sf

    exact = scipy.stats.chi2(d1, scale=1 / d1) if np.isinf(d2) else scipy.stats.f(d1, d2)
    for p, rel in ((0.5, 0.01), (0.05, 0.01), (0.01, 0.015), (1e-3, 0.08)):
        assert f_sf(exact.isf(p), d1, d2) == pytest.approx(p, rel=rel)
    assert f_sf(exact.isf(1e-6), d1, d2) >= 1e-6  # conservative in the far tail


def test_a_100_ms_delay_is_found_and_called_implausible_not_read_as_zero():
    rec, truth = _delayed(0.100)
    for leaf, est in analyze_whole(rec, AnalyzerConfig(input_model="foh")).estimates.items():
        assert est.delay_s == pytest.approx(0.100, abs=1e-3)  # the phase's 2 pi k is no alias
        assert est.quality == "suspect" and "implausible sensor delay" in est.reason
        assert est.zeta == pytest.approx(truth.zeta[leaf], rel=0.1)


@pytest.mark.parametrize("noise_g", [0.0002, 0.02])
def test_a_true_model_on_noisy_sensors_is_not_suspect(noise_g):
    """The portal's noise is in both residual and regressor: the misfit test compares with its
    own null distribution, so ten times the default sensor noise is no false alarm."""
    rec = simulate(Scenario(duration_s=40.0, noise_g=noise_g), seed=8).recording
    for est in analyze_whole(rec, AnalyzerConfig(input_model="foh")).estimates.values():
        assert est.quality == "good", est.reason
        assert est.gof_stat < 1.5 and est.gof_p > 1e-3


def test_a_recording_exactly_min_window_long_is_analysed_to_its_last_sample():
    """The grid resampler holds the last samples back for its cubic until the stream ends:
    the whole-recording estimate flushes them (a 20 s recording was 'warming up: 20.0 of 20')."""
    rec = simulate(Scenario(duration_s=20.0), seed=1).recording
    for est in analyze_whole(rec, AnalyzerConfig(min_window_s=20.0)).estimates.values():
        assert est.n_samples == rec.n_samples and est.has_estimate, est.reason
