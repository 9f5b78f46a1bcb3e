"""Physics of the simulator: closed forms, energy and force-law checks, contracts."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.signal

from busdoor_ros.cli import main as cli_main
from busdoor_ros.core.effects import REGISTRY
from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.recording import G_MS2, read_csv
from busdoor_ros.core.sim import (
    LEAVES,
    Effect,
    LeafParams,
    Scenario,
    read_floor_csv,
    resample_base,
    respond,
    simulate,
)

FS = 256.0
THESIS = LeafParams()  # m = 80 kg, k = 344531.52 N/m, c = 670 N s/m


def undamped(leaf: LeafParams = THESIS) -> LeafParams:
    return LeafParams(leaf.m_kg, leaf.k_n_per_m, 0.0)


def both(leaf: LeafParams) -> dict[str, LeafParams]:
    return {name: leaf for name in LEAVES}


def zero_base(duration_s: float) -> np.ndarray:
    return np.zeros(int(round(duration_s * FS)))


@pytest.fixture(scope="module")
def default_run():
    return simulate(Scenario(), seed=7)


# ---------------------------------------------------------------- thesis defaults


def test_leaf_params_are_the_thesis_figures():
    assert THESIS.f0_hz == pytest.approx(10.44, abs=5e-3)  # k = m (2 pi 10.44)^2
    assert THESIS.zeta == pytest.approx(670 / (2 * math.sqrt(344531.52 * 80)))
    back = LeafParams.from_modal(THESIS.f0_hz, THESIS.zeta)
    assert back.k_n_per_m == pytest.approx(THESIS.k_n_per_m)
    assert back.c_ns_per_m == pytest.approx(THESIS.c_ns_per_m)


def test_default_scenario_looks_like_the_thesis_test(default_run):
    rec, truth = default_run.recording, default_run.truth
    assert rec.units == "g" and rec.sensors == ("portal", "left", "right")
    assert rec.fs_hz == pytest.approx(256.0)
    assert rec.n_samples == round(52.836 * FS)
    assert 1.5 <= truth.excitation_hz <= 1.9
    f0 = np.mean(list(truth.f0_hz.values()))
    assert f0 == pytest.approx(THESIS.f0_hz, rel=1e-9)
    assert 1.0 < abs(truth.f0_hz["right"] / truth.f0_hz["left"] - 1) * 100 < 10  # detuned
    for leaf in LEAVES:
        y = rec.accel[leaf][:, 1]
        assert 0.01 < y.std() < 0.1  # g, class C road at 40 km/h
        freq, psd = scipy.signal.welch(y, fs=FS, nperseg=2048)
        high = (freq > 5) & (freq < 30)
        low = (freq > 0.5) & (freq < 5)
        assert freq[high][np.argmax(psd[high])] == pytest.approx(truth.f0_hz[leaf], abs=0.6)
        assert 1.2 < freq[low][np.argmax(psd[low])] < 2.4
    # x and z are plausible: gravity on z, small longitudinal x, no gravity on x/y
    for sensor in rec.sensors:
        mean = rec.accel[sensor].mean(axis=0)
        assert mean[2] == pytest.approx(1.0, abs=0.01)
        assert abs(mean[0]) < 0.01 and abs(mean[1]) < 0.01
        assert 0.0 < rec.accel[sensor][:, 0].std() < rec.accel[sensor][:, 2].std()


def test_portal_spectrum_follows_the_road_and_body_model(default_run):
    truth = default_run.truth
    freq, psd, model = truth.excitation_freq_hz, truth.excitation_psd, truth.excitation_model_psd
    for lo, hi in ((1.0, 3.0), (5.0, 20.0), (20.0, 60.0)):
        band = (freq >= lo) & (freq < hi)
        assert psd[band].sum() / model[band].sum() == pytest.approx(1.0, rel=0.15)


def test_sensor_noise_and_quantisation(default_run):
    rec, truth = default_run.recording, default_run.truth
    scenario = Scenario()
    for sensor, clean in (
        ("portal", truth.portal_accel_ms2),
        ("left", truth.door_accel_ms2["left"]),
    ):
        measured = rec.accel[sensor][:, 1]
        steps = measured / scenario.quantum_g
        assert np.allclose(steps, np.round(steps), atol=1e-6)
        err = measured - clean / G_MS2
        quant_var = scenario.quantum_g**2 / 12
        assert err.std() == pytest.approx(math.sqrt(scenario.noise_g**2 + quant_var), rel=0.05)


def test_same_seed_same_data_other_seed_other_data():
    a, b, c = (simulate(Scenario(duration_s=5.0), seed=s) for s in (1, 1, 2))
    for s in a.recording.sensors:
        assert np.array_equal(a.recording.accel[s], b.recording.accel[s])
        assert not np.array_equal(a.recording.accel[s], c.recording.accel[s])


# ---------------------------------------------------------------- linear door


def test_transmissibility_matches_the_sdof_closed_form():
    run = simulate(Scenario(duration_s=120.0), seed=3)
    truth = run.truth
    portal = truth.portal_accel_ms2
    for leaf in LEAVES:
        freq, pxy = scipy.signal.csd(portal, truth.door_accel_ms2[leaf], fs=FS, nperseg=2048)
        _, pxx = scipy.signal.welch(portal, fs=FS, nperseg=2048)
        band = (freq >= 2) & (freq <= 30)
        measured = np.abs(pxy[band] / pxx[band])
        p = truth.leaves[leaf]
        w = 2 * np.pi * freq[band]  # a_leaf / a_b = (k + i w c) / (k - m w^2 + i w c)
        analytic = np.abs((p.k_n_per_m + 1j * w * p.c_ns_per_m)
                          / (p.k_n_per_m - p.m_kg * w**2 + 1j * w * p.c_ns_per_m))
        assert np.max(np.abs(measured / analytic - 1)) < 0.03
        np.testing.assert_allclose(np.abs(p.transmissibility(freq[band])), analytic, rtol=1e-12)


def test_free_decay_matches_the_closed_form():
    z0 = 1e-3
    w0, zeta = THESIS.omega0_rad_s, THESIS.zeta
    wd = w0 * math.sqrt(1 - zeta**2)
    t = np.arange(int(2 * FS)) / FS
    closed = z0 * np.exp(-zeta * w0 * t) * (np.cos(wd * t) + zeta * w0 / wd * np.sin(wd * t))
    for method in ("exact", "rk4"):
        out = respond(
            zero_base(2.0), FS, both(THESIS), z0_m={"left": z0, "right": z0}, method=method
        )
        assert out.method == method
        np.testing.assert_allclose(out.z_m["left"], closed, atol=1e-9 * z0 * 1e3)
        # the leaf sensor reads -F/m = -(k z + c z')/m = z'' when the portal stands still
        zdd = np.gradient(out.v_m_per_s["left"], t)
        assert np.max(np.abs(out.accel_ms2["left"] - zdd)[5:-5]) < 0.01 * np.abs(zdd).max()


def test_coupled_leaves_exact_equals_rk4():
    """Coupled leaves are LTI: the exact 4-state solution and RK4 of the same force law agree."""
    base = simulate(Scenario(duration_s=10.0), seed=5).truth.portal_accel_ms2
    leaves = Scenario().leaves
    coupled = (Effect("coupled_leaf", {"k_c_n_per_m": 1.0e5, "c_c_ns_per_m": 120.0}),)
    exact = respond(base, FS, leaves, coupled)
    rk4 = respond(base, FS, leaves, coupled, method="rk4")
    free = respond(base, FS, leaves)
    assert exact.method == "exact" and rk4.method == "rk4"
    for leaf in LEAVES:
        scale = np.abs(exact.accel_ms2[leaf]).max()
        assert np.max(np.abs(rk4.accel_ms2[leaf] - exact.accel_ms2[leaf])) < 1e-5 * scale
        # and the coupling is not a no-op
        assert np.max(np.abs(free.accel_ms2[leaf] - exact.accel_ms2[leaf])) > 0.05 * scale


@pytest.mark.parametrize(
    "zero_effect",
    [
        Effect("cubic_stiffness", {"k3_n_per_m3": 0.0}),
        Effect("coulomb_friction", {"f_c_n": 0.0}),
        Effect("impacts", {"k_stop_n_per_m": 0.0, "gap_m": 1e-4}),
        Effect("stiffness_drift", {"dk_rel": 0.0}),
        Effect("stiffness_step", {"dk_rel": 0.0, "t_step_s": 5.0}),
    ],
)
def test_nonlinear_integrator_equals_the_exact_one_at_zero_strength(zero_effect):
    base = simulate(Scenario(duration_s=10.0), seed=5).truth.portal_accel_ms2
    leaves = Scenario().leaves
    exact = respond(base, FS, leaves)
    rk4 = respond(base, FS, leaves, (zero_effect,))
    assert exact.method == "exact" and rk4.method == "rk4"
    for leaf in LEAVES:
        scale = np.abs(exact.accel_ms2[leaf]).max()
        assert np.max(np.abs(rk4.accel_ms2[leaf] - exact.accel_ms2[leaf])) < 1e-5 * scale


def test_external_base_is_used_verbatim():
    rng = np.random.default_rng(0)
    base = rng.standard_normal(3000) * 0.5
    run = simulate(Scenario(base_accel_ms2=base, noise_g=0.0, quantum_g=0.0), seed=1)
    assert np.array_equal(run.truth.portal_accel_ms2, base)
    np.testing.assert_allclose(run.recording.accel["portal"][:, 1] * G_MS2, base, rtol=1e-15)
    assert run.recording.n_samples == base.size
    direct = respond(base, FS, Scenario().leaves)
    for leaf in LEAVES:
        assert np.array_equal(run.truth.door_accel_ms2[leaf], direct.accel_ms2[leaf])


def test_resample_base_keeps_a_tone_and_removes_gravity():
    fs_in, n = 500.0, 5000
    t = np.arange(n) / fs_in
    raw = np.column_stack(
        [
            0.1 * np.sin(2 * np.pi * 3 * t),
            0.3 * np.sin(2 * np.pi * 7 * t),
            G_MS2 + 0.2 * np.sin(2 * np.pi * 12 * t),
        ]
    )
    out = resample_base(raw, fs_in, 256.0)
    assert out.shape == (n * 256 // 500, 3)
    core = slice(100, -100)  # away from the filter's edge transients
    t_out = np.arange(out.shape[0]) / 256.0
    expect = np.column_stack(
        [
            0.1 * np.sin(2 * np.pi * 3 * t_out),
            0.3 * np.sin(2 * np.pi * 7 * t_out),
            0.2 * np.sin(2 * np.pi * 12 * t_out),
        ]
    )
    np.testing.assert_allclose(out[core], expect[core], atol=0.01)


def test_tonal_portal_adds_a_line_to_the_portal():
    run = simulate(Scenario(tonal_portal=((10.0, 0.2),)), seed=2)
    freq, psd = scipy.signal.welch(run.truth.portal_accel_ms2, fs=FS, nperseg=2048)
    line = np.argmin(np.abs(freq - 10.0))
    assert psd[line] > 20 * np.median(psd[(freq > 8) & (freq < 12)])


# ---------------------------------------------------------------- effects


def test_cubic_stiffness_raises_the_frequency_with_amplitude():
    """Undamped Duffing free vibration: period from energy, T = 4 int_0^A dz / z'(z)."""
    k3 = 2e12
    leaf = undamped()
    measured_hz = []
    for amp in (1e-4, 4e-4):
        out = respond(
            zero_base(3.0),
            FS,
            both(leaf),
            (Effect("cubic_stiffness", {"k3_n_per_m3": k3}),),
            z0_m={"left": amp, "right": amp},
        )
        period = _duffing_period(leaf.m_kg, leaf.k_n_per_m, k3, amp)
        measured = _mean_period(out.z_m["left"])
        assert measured == pytest.approx(period, rel=2e-3)
        measured_hz.append(1 / measured)
    # hardening: above the linear f0, and higher at the larger amplitude
    assert leaf.f0_hz < measured_hz[0] < measured_hz[1]


def _duffing_period(m: float, k: float, k3: float, amp: float) -> float:
    """T = 4 int_0^A dz / sqrt(2 (V(A) - V(z)) / m), V = k z^2 / 2 + k3 z^4 / 4; z = A sin(th)."""

    def potential(z: float) -> float:
        return 0.5 * k * z**2 + 0.25 * k3 * z**4

    def integrand(th: float) -> float:
        drop = potential(amp) - potential(amp * math.sin(th))
        return amp * math.cos(th) / math.sqrt(2 / m * drop)

    return 4 * scipy.integrate.quad(integrand, 0, math.pi / 2)[0]


def _mean_period(z: np.ndarray) -> float:
    """Mean period from upward zero crossings (linear interpolation between samples)."""
    i = np.flatnonzero((z[:-1] < 0) & (z[1:] >= 0))
    t = (i + z[i] / (z[i] - z[i + 1])) / FS
    return float(np.mean(np.diff(t)))


def test_coulomb_friction_loses_4_fc_over_k_per_cycle():
    f_c, z0 = 5.0, 1e-3
    leaf = undamped()
    out = respond(
        zero_base(1.5),
        FS,
        both(leaf),
        (Effect("coulomb_friction", {"f_c_n": f_c}),),
        z0_m={"left": z0, "right": z0},
        n_substeps=16,
    )
    z = out.z_m["left"]
    peaks = scipy.signal.find_peaks(z)[0]
    drops = -np.diff(z[peaks])
    expected = 4 * f_c / leaf.k_n_per_m  # energy: 2 f_c (A1 + A2) = k/2 (A1^2 - A2^2)
    assert np.median(drops) == pytest.approx(expected, rel=0.05)


def test_impacts_bound_the_displacement_by_energy():
    gap, k_stop, v0 = 2e-4, 4e6, 0.05
    leaf = undamped()
    out = respond(
        zero_base(0.5),
        FS,
        both(leaf),
        (Effect("impacts", {"k_stop_n_per_m": k_stop, "gap_m": gap}),),
        v0_m_per_s={"left": v0, "right": v0},
        n_substeps=32,
    )
    # 1/2 m v0^2 = 1/2 k zmax^2 + 1/2 k_stop (zmax - gap)^2
    k, m = leaf.k_n_per_m, leaf.m_kg
    a, b, c = k + k_stop, -2 * k_stop * gap, k_stop * gap**2 - m * v0**2
    zmax = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
    measured = np.abs(out.z_m["left"]).max()
    assert measured <= zmax * (1 + 1e-6)
    assert measured == pytest.approx(zmax, rel=0.03)  # samples catch the peak within ~3 %
    # in a drive the stops keep |z| near the gap where the free door would go well beyond it
    drive = simulate(
        Scenario(effects=(Effect("impacts", {"k_stop_n_per_m": 4e6, "gap_m": gap}),)), 1
    )
    linear = simulate(Scenario(), 1)
    for leaf_name in LEAVES:
        z_free = np.abs(linear.truth.z_m[leaf_name]).max()
        z_stop = np.abs(drive.truth.z_m[leaf_name]).max()
        assert z_free > 1.5 * gap and z_stop < gap + 0.5 * (z_free - gap)


def test_stiffness_drift_moves_f0_by_sqrt_of_one_plus_dk():
    dk, duration = -0.2, 20.0
    leaf = undamped()
    out = respond(
        zero_base(duration),
        FS,
        both(leaf),
        (Effect("stiffness_drift", {"dk_rel": dk}),),
        z0_m={"left": 1e-3, "right": 1e-3},
    )
    z = out.z_m["left"]
    window = int(2 * FS)
    f_start = 1 / _mean_period(z[:window])
    f_end = 1 / _mean_period(z[-window:])
    # slow drift: the instantaneous frequency is sqrt(k(t)/m) at the window's middle
    assert f_start == pytest.approx(leaf.f0_hz * math.sqrt(1 + dk * 1 / duration), rel=2e-3)
    assert f_end == pytest.approx(
        leaf.f0_hz * math.sqrt(1 + dk * (duration - 1) / duration), rel=2e-3
    )


def test_tonal_force_shows_in_the_door_but_not_in_the_portal():
    f_n, freq_hz, phase = 30.0, 23.0, 0.4
    tone = Effect("tonal_force", {"f_n": f_n, "freq_hz": freq_hz, "phase_rad": phase}, ("left",))
    with_tone = simulate(Scenario(effects=(tone,)), seed=4).truth
    without = simulate(Scenario(), seed=4).truth
    assert np.array_equal(with_tone.portal_accel_ms2, without.portal_accel_ms2)
    assert np.array_equal(with_tone.door_accel_ms2["right"], without.door_accel_ms2["right"])
    # superposition: the difference is the forced steady state a = -w^2 z,
    # z = F / (k - m w^2 + i w c)
    leaf = with_tone.leaves["left"]
    w = 2 * math.pi * freq_hz
    h = -leaf.m_kg * w**2 / (leaf.k_n_per_m - leaf.m_kg * w**2 + 1j * w * leaf.c_ns_per_m)
    t = with_tone.time_s
    expected = (f_n / leaf.m_kg * h * np.exp(1j * (w * t + phase - math.pi / 2))).real
    diff = with_tone.door_accel_ms2["left"] - without.door_accel_ms2["left"]
    np.testing.assert_allclose(diff, expected, atol=2e-3 * np.abs(expected).max())


def test_coupled_leaves_follow_the_2dof_modes():
    """Undamped coupled pair: z(t) = sum_j phi_j (phi_j^T M z0) cos(w_j t), K phi = w^2 M phi."""
    k_c = 5e4
    leaves = {"left": LeafParams(80.0, 3.2e5, 0.0), "right": LeafParams(75.0, 3.7e5, 0.0)}
    z0 = np.array([1e-3, -2e-4])
    out = respond(
        zero_base(3.0),
        FS,
        leaves,
        (Effect("coupled_leaf", {"k_c_n_per_m": k_c}),),
        z0_m=dict(zip(LEAVES, z0, strict=True)),
        n_substeps=8,
    )
    mass = np.diag([80.0, 75.0])
    stiff = np.array([[3.2e5 + k_c, -k_c], [-k_c, 3.7e5 + k_c]])
    w2, phi = scipy.linalg.eigh(stiff, mass)  # phi mass-normalised
    t = np.arange(int(3 * FS)) / FS
    closed = phi @ (np.cos(np.sqrt(w2)[:, None] * t) * (phi.T @ mass @ z0)[:, None])
    for i, leaf in enumerate(LEAVES):
        np.testing.assert_allclose(out.z_m[leaf], closed[i], atol=1e-5 * np.abs(z0).max())
    # the coupling forces are equal and opposite: sum_i (m_i a_i + k_i z_i) = 0 when c = 0
    total = sum(
        leaves[leaf].m_kg * out.accel_ms2[leaf] + leaves[leaf].k_n_per_m * out.z_m[leaf]
        for leaf in LEAVES
    )
    assert np.max(np.abs(total)) < 1e-9 * leaves["left"].k_n_per_m * np.abs(z0).max()


def test_each_effect_at_the_weak_end_of_its_range_is_noticeable():
    """Force effects change the clean door motion, measurement effects the noiseless door y
    reading, by > 5 % of its energy at the weak end of the registry's range."""
    quiet = dict(noise_g=0.0, quantum_g=0.0)
    linear = simulate(Scenario(**quiet), seed=11)
    for name, spec in REGISTRY.items():
        if name == "none":
            continue
        weak = spec.weak_params()
        run = simulate(Scenario(effects=(Effect(name, weak),), **quiet), seed=11)
        for leaf in LEAVES:
            if spec.kind == "force":
                now, ref = run.truth.door_accel_ms2[leaf], linear.truth.door_accel_ms2[leaf]
            else:
                now, ref = run.recording.accel[leaf][:, 1], linear.recording.accel[leaf][:, 1]
            ratio = np.sum((now - ref) ** 2) / np.sum(ref**2)
            assert ratio > 0.05, (name, weak, leaf, ratio)


# ---------------------------------------------------------------- contracts and CLI


def test_sim_docs_describe_every_effect():
    """docs/sim.md's effect table is written by hand: every registered effect has its row."""
    docs = (Path(__file__).parents[1] / "docs" / "sim.md").read_text()
    missing = [name for name in REGISTRY if name != "none" and f"| {name} |" not in docs]
    assert not missing


def test_effect_validation_names_what_is_wrong():
    with pytest.raises(ParameterError, match="unknown"):
        Effect("friction", {})
    with pytest.raises(ParameterError, match="gap"):
        Effect("impacts", {"gap": 1e-4, "k_stop_n_per_m": 1e6})
    with pytest.raises(ParameterError, match="required"):
        Effect("cubic_stiffness", {})
    with pytest.raises(ParameterError, match="road_class"):
        simulate(Scenario(road_class="Z"), seed=0)


def test_cli_writes_a_readable_recording(tmp_path, capsys):
    out = tmp_path / "sim.csv"
    code = cli_main(
        [
            "simulate",
            "--seed",
            "3",
            "--duration",
            "4",
            "--effect",
            "cubic_stiffness",
            "--set",
            "k3_n_per_m3=1e12",
            "--csv",
            str(out),
        ]
    )
    assert code == 0
    rec = read_csv(out)
    ref = simulate(
        Scenario(duration_s=4.0, effects=(Effect("cubic_stiffness", {"k3_n_per_m3": 1e12}),)), 3
    )
    for sensor in rec.sensors:
        np.testing.assert_array_equal(rec.accel[sensor], ref.recording.accel[sensor])
    assert "cubic_stiffness" in capsys.readouterr().out
    assert cli_main(["simulate", "--set", "k3", "--csv", str(out)]) == 2


# relative to the checkout (a clone beside shared/, or a worktree): CI has no /work
BRATISLAVA = (Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "bratislava-bus"
              / "L83_4940_Alexyho_Svantnerova.csv")


def test_bus_floor_data_drives_the_doors():
    if not BRATISLAVA.exists():
        pytest.skip("bratislava bus data not present")
    base = read_floor_csv(BRATISLAVA)
    assert base.shape[1] == 3 and base.shape[0] == pytest.approx(88 * 256, rel=0.05)
    assert np.abs(base.mean(axis=0)).max() < 1e-3  # gravity and mean removed (m/s^2)
    run = simulate(Scenario(base_accel_ms2=base), seed=1)
    assert np.array_equal(run.truth.portal_accel_ms2, base[:, 1])
    for leaf in LEAVES:
        assert 0.01 < run.recording.accel[leaf][:, 1].std() < 0.2  # g, the scale of a drive
    assert 0.5 <= run.truth.excitation_hz <= 5.0


def test_cli_writes_bag_and_truth(tmp_path):
    import json

    from busdoor_ros.core.bags import read_bag

    bag, truth_path = tmp_path / "drive", tmp_path / "truth.json"
    args = ["simulate", "--seed", "2", "--duration", "2", "--bag", str(bag)]
    plot = tmp_path / "spectra.png"
    assert cli_main([*args, "--truth", str(truth_path), "--plot", str(plot)]) == 0
    assert plot.read_bytes()[:4] == b"\x89PNG"
    ref = simulate(Scenario(duration_s=2.0), 2)
    rec = read_bag(bag).in_units("g")
    for sensor in ref.recording.sensors:
        np.testing.assert_allclose(rec.accel[sensor], ref.recording.accel[sensor], rtol=1e-15)
    truth = json.loads(truth_path.read_text())
    assert truth["f0_hz"] == pytest.approx(ref.truth.f0_hz)
    assert truth["effects"] == []
