"""Exact discrete-time simulation: ZOH/FOH, base excitation, stiff parameters, chunked == batch."""

from __future__ import annotations

import math

import numpy as np
import pytest
from models_reference import numerical, rel_err

from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.models import (
    Stream,
    build,
    discretize,
    modal_response,
    sdof_response,
    simulate,
)
from busdoor_ros.core.models.closed_forms import Forcing

FS = 256.0


@pytest.mark.parametrize("hold", ["zoh", "foh"])
@pytest.mark.parametrize("c", [670.0, 0.0, 2 * math.sqrt(344531.52293809 * 80), 1e5])
def test_sdof_free_and_constant_equal_closed_form(hold, c):
    """A constant input is held exactly by both holds: the samples are the exact solution."""
    t = np.arange(0, 2, 1 / FS)
    model = build("sdof", {"c": c})
    for forcing in (Forcing(), Forcing("constant", 3000.0)):
        sim = simulate(model, t, forcing.signal(t), u0=[3.0], v0=[1.0], hold=hold)
        ref = sdof_response(t, 80.0, 344531.52293809, c, 3.0, 1.0, forcing)
        assert rel_err(sim.u[:, 0], ref.u) < 1e-9
        assert rel_err(sim.v[:, 0], ref.v) < 1e-9
        assert rel_err(sim.a[:, 0], ref.a) < 1e-9


def _piecewise_reference(model, t, samples, hold, x0):
    """solve_ivp restarted at every sample, the input between samples as the hold defines it."""
    from scipy.integrate import solve_ivp

    A, B = model.state_space()[:2]
    states = [np.asarray(x0, dtype=float)]
    for i in range(t.size - 1):
        f0, f1 = samples[i], samples[i + 1] if hold == "foh" else samples[i]
        t0, h = t[i], t[i + 1] - t[i]

        def rhs(s, x, f0=f0, f1=f1, t0=t0, h=h):
            return A @ x + B[:, 0] * (f0 + (f1 - f0) * (s - t0) / h)

        sol = solve_ivp(rhs, (t0, t0 + h), states[-1], method="DOP853", rtol=1e-12, atol=1e-15)
        states.append(sol.y[:, -1])
    return np.array(states)


def test_foh_is_exact_for_linear_input_and_zoh_for_steps():
    model = build("2dof", {"c1": 200, "c2": 230, "c3": 300, "k2": 30000})  # non-classical E.3
    t = np.arange(0, 0.25, 1 / FS)
    samples = np.random.default_rng(7).normal(0, 100, t.size)
    x0 = [0.01, 0, 0, 0]
    for hold in ("foh", "zoh"):
        sim = simulate(model, t, samples, u0=x0[:2], v0=x0[2:], hold=hold)
        ref = _piecewise_reference(model, t, samples, hold, x0)
        assert rel_err(sim.u, ref[:, :2]) < 1e-9, hold
        assert rel_err(sim.v, ref[:, 2:]) < 1e-9, hold


def test_base_excitation_matches_numerical_and_transmissibility():
    """m z'' + c z' + k z = -m a_b; published a = z'' + a_b (what the door sensor reads)."""
    model = build("sdof")
    m, k, c = 80.0, 344531.52293809, 670.0
    w = 2 * math.pi * 8.0
    t = np.arange(0, 1, 1 / FS)
    base = 0.5 * np.sin(w * t)
    sim = simulate(model, t, base_ms2=base)
    _, x, v = numerical(
        m, c, k, 0.0, 0.0, base=lambda s: np.array([0.5 * math.sin(w * s)]), t_end=t[-1], n=t.size
    )
    # FOH of a sine: second-order accurate, so compare at a fine rate instead
    fine = np.arange(0, 1, 1 / (64 * FS))
    sim_f = simulate(model, fine, base_ms2=0.5 * np.sin(w * fine))
    assert rel_err(sim_f.u[::64, 0], x[:, 0]) < 1e-5
    assert rel_err(sim.u[:, 0], x[:, 0]) < 1e-2
    # steady state of the absolute acceleration: |T| = sqrt(k^2 + (c w)^2) / |k - m w^2 + i c w|
    long_t = np.arange(0, 30, 1 / (16 * FS))
    a = simulate(model, long_t, base_ms2=np.sin(w * long_t)).a[:, 0]
    T = math.hypot(k, c * w) / abs(complex(k - m * w * w, c * w))
    assert np.abs(a[long_t > 25]).max() == pytest.approx(T, rel=1e-4)


def test_planar_models_feel_the_base_only_in_y():
    t = np.arange(0, 1, 1 / FS)
    for kind in ("2d", "2d2dof"):
        model = build(kind)
        sim = simulate(model, t, base_ms2=np.sin(20 * t))
        x_cols = [i for i, c in enumerate(model.coords) if c.endswith("x")]
        assert np.all(sim.u[:, x_cols] == 0.0)
        assert np.abs(sim.u).max() > 0


def test_chunked_stream_equals_batch():
    model = build("2d2dof")
    rng = np.random.default_rng(3)
    U = np.column_stack([rng.normal(0, 50, 5000), rng.normal(0, 1, 5000)])
    for hold in ("zoh", "foh"):
        disc = discretize(model, 1 / FS, hold)
        x0 = np.r_[0.01, 0, -0.02, 0, 0, 0.1, 0, 0]
        batch = Stream(disc, x0).process(U)
        stream = Stream(disc, x0)
        cuts = np.sort(rng.choice(np.arange(1, 5000), 300, replace=False))
        parts = [stream.process(chunk) for chunk in np.split(U, cuts)]
        one_by_one = Stream(disc, x0)
        singles = np.vstack([one_by_one.process(U[i : i + 1]) for i in range(800)])
        scale = np.abs(batch).max(axis=0)
        assert np.all(np.abs(np.vstack(parts) - batch).max(axis=0) <= 1e-9 * scale)
        assert np.all(np.abs(singles - batch[:800]).max(axis=0) <= 1e-9 * scale)


def test_stiff_parameters_stay_exact_and_stable():
    t = np.arange(0, 1, 1 / FS)
    # k = 1e12 N/m on 1 kg: w0 dt ~ 3900 rad per step, far beyond any explicit integrator
    stiff = build("sdof", {"m": 1.0, "k": 1e12, "c": 10.0})
    sim = simulate(stiff, t, u0=[1e-3], v0=[0.0])
    ref = sdof_response(t, 1.0, 1e12, 10.0, 1e-3, 0.0)
    assert rel_err(sim.u[:, 0], ref.u) < 1e-6
    # over-damped stiff: poles near -1e-3 and -1e9 s^-1
    over = build("sdof", {"m": 1.0, "k": 1e6, "c": 1e9})
    sim = simulate(over, t, np.full(t.size, 5.0), u0=[1.0], v0=[0.0])
    ref = sdof_response(t, 1.0, 1e6, 1e9, 1.0, 0.0, Forcing("constant", 5.0))
    assert rel_err(sim.u[:, 0], ref.u) < 1e-9
    # widely separated chain modes (k2 = 1e9) against the modal closed form
    chain = build("2dof", {"k2": 1e9, "c1": 0, "c2": 0, "c3": 0})
    sim = simulate(chain, t, u0=[1e-3, 0.0], v0=[0.0, 0.0])
    ref = modal_response(chain, t, [1e-3, 0.0], [0.0, 0.0])
    assert rel_err(sim.u, ref.u) < 1e-6
    assert np.all(np.abs(np.linalg.eigvals(discretize(chain, 1 / FS).Phi)) <= 1 + 1e-12)


def test_simulate_refuses_bad_input():
    model = build("sdof")
    with pytest.raises(ParameterError, match="uniformly"):
        simulate(model, np.array([0.0, 0.1, 0.3]))
    with pytest.raises(ParameterError, match="u0"):
        simulate(model, np.arange(3) / FS, u0=[1.0, 2.0])
    with pytest.raises(ParameterError, match="hold"):
        discretize(model, 1 / FS, "cubic")


def test_step_equals_process():
    disc = discretize(build("2dof"), 1 / FS)
    U = np.random.default_rng(5).normal(size=(50, 2))
    a, b = Stream(disc, np.r_[0.01, 0, 0, 0]), Stream(disc, np.r_[0.01, 0, 0, 0])
    stepped = np.array([a.step(u) for u in U])
    batch = b.process(U)
    assert np.abs(stepped - batch).max() <= 1e-12 * np.abs(batch).max()
