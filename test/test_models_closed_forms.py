"""Closed forms (ours) against solve_ivp with the thesis' own parameters and initial conditions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from models_reference import APP_A, APP_D, RTOL, numerical, rel_err

from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.models import build, modal_response, sdof_response
from busdoor_ros.core.models.closed_forms import Forcing

D = APP_D
W0 = math.sqrt(D["k"] / D["m"])
C_CRIT = 2 * math.sqrt(D["k"] * D["m"])

# (label, c, forcing): app. D listings D.1-D.7 plus the regimes the thesis leaves out.
SDOF_CASES = [
    ("D.1 free undamped", 0.0, Forcing()),
    ("D.2 free damped", D["c"], Forcing()),
    ("D.3 constant undamped", 0.0, Forcing("constant", D["F"])),
    ("D.4 constant damped", D["c"], Forcing("constant", D["F"])),
    ("D.5 periodic undamped", 0.0, Forcing("periodic", D["F"], D["omega"])),
    ("D.6 resonance omega = omega0", 0.0, Forcing("periodic", D["F"], W0)),
    ("D.7 periodic damped", D["c"], Forcing("periodic", D["F"], D["omega"])),
    ("app. A door model", APP_A["c"], Forcing("periodic", APP_A["F"], APP_A["omega"])),
    ("critically damped free", C_CRIT, Forcing()),
    ("critically damped periodic", C_CRIT, Forcing("periodic", D["F"], D["omega"])),
    ("over-damped constant", 2 * C_CRIT, Forcing("constant", D["F"])),
    ("over-damped periodic", 2 * C_CRIT, Forcing("periodic", D["F"], D["omega"])),
    ("damped at omega = omega0", D["c"], Forcing("periodic", D["F"], W0)),
]


@pytest.mark.parametrize("label,c,forcing", SDOF_CASES, ids=[c[0] for c in SDOF_CASES])
def test_sdof_closed_form_matches_numerical(label, c, forcing):
    m, k = D["m"], D["k"]
    u0, v0 = (APP_A["u0"], APP_A["v0"]) if label.startswith("app. A") else (D["u0"], D["v0"])
    t, x, v = numerical(m, c, k, u0, v0, force=lambda s: [forcing.signal(np.array(s))])
    r = sdof_response(t, m, k, c, u0, v0, forcing)
    assert rel_err(r.u, x[:, 0]) < RTOL
    assert rel_err(r.v, v[:, 0]) < RTOL
    a_num = (forcing.signal(t) - c * v[:, 0] - k * x[:, 0]) / m  # the ODE at the reference
    assert rel_err(r.a, a_num) < RTOL


def test_resonance_grows_linearly():
    """Undamped omega = omega0: the envelope grows like F t / (2 m w0) (secular term, 4.39)."""
    m, k, F = D["m"], D["k"], D["F"]
    t = np.linspace(0, 20, 200001)
    r = sdof_response(t, m, k, 0.0, 0.0, 0.0, Forcing("periodic", F, W0))
    late = t > 19
    assert np.abs(r.u[late]).max() == pytest.approx(F * 20 / (2 * m * W0), rel=1e-3)


def test_near_critical_is_continuous():
    """zeta = 1 -+ 1e-9 give the critical result: no 0/0 in the formula near critical damping."""
    t = np.linspace(0, 1, 101)
    crit = sdof_response(t, D["m"], D["k"], C_CRIT, 3.0, 1.0)
    for c in (C_CRIT * (1 - 1e-9), C_CRIT * (1 + 1e-9)):
        near = sdof_response(t, D["m"], D["k"], c, 3.0, 1.0)
        assert rel_err(near.u, crit.u) < 1e-7


def test_stiff_over_damped_no_overflow():
    t = np.linspace(0, 1, 11)
    r = sdof_response(t, 1.0, 1e12, 1e9, 1.0, 0.0)  # zeta = 5e5: poles -1e3 and -1e15
    assert np.all(np.isfinite(r.u)) and np.all(np.isfinite(r.v))
    slow = -1e12 / 1e9  # slow pole ~ -k/c for zeta >> 1
    assert r.u[1] == pytest.approx(math.exp(slow * 0.1), rel=1e-4)


# ---------------------------------------------------------------- MDOF, app. E, F, G

E_UNDAMPED = {"m1": 40, "m2": 40, "k1": 10000, "k2": 20000, "k3": 10000, "c1": 0, "c2": 0, "c3": 0}
E_CLASSICAL = {
    "m1": 40,
    "m2": 40,
    "k1": 10000,
    "k2": 20000,
    "k3": 10000,
    "c1": 100,
    "c2": 300,
    "c3": 100,
}
F_UNDAMPED = {
    "m": 80,
    "k1x": 1.0,
    "k1y": 3.0,
    "k2x": 2.0,
    "k2y": 1.0,
    "c1x": 0,
    "c2x": 0,
    "c1y": 0,
    "c2y": 0,
}
F_DAMPED = {
    "m": 80,
    "k1x": 8000,
    "k1y": 9000,
    "k2x": 5000,
    "k2y": 1000,
    "c1x": 200,
    "c2x": 100,
    "c1y": 200,
    "c2y": 100,
}
G1 = {
    "m1": 40,
    "m2": 40,
    "k1x": 8000,
    "k2x": 5000,
    "k3x": 8000,
    "k1y": 9000,
    "k2y": 1000,
    "k3y": 9000,
    "c1x": 200,
    "c2x": 100,
    "c3x": 200,
    "c1y": 200,
    "c2y": 100,
    "c3y": 200,
}

MDOF_CASES = [
    ("E.1 2dof undamped", "2dof", E_UNDAMPED, [3, 0], [1, 0], Forcing(), 1.0),
    ("E.2 2dof classical", "2dof", E_CLASSICAL, [3, 0], [1, 0], Forcing(), 1.0),
    (
        "2dof classical periodic on 1",
        "2dof",
        E_CLASSICAL,
        [3, 0],
        [1, 0],
        Forcing("periodic", 200.0, 10.0),
        1.0,
    ),
    ("F.1 2d undamped", "2d", F_UNDAMPED, [2, 1], [1, 0], Forcing(), 20.0),
    ("F.2 2d damped", "2d", F_DAMPED, [2, 1], [1, 0], Forcing(), 10.0),
    ("F.3 2d constant in y", "2d", F_DAMPED, [2, 1], [1, 0], Forcing("constant", 200.0), 10.0),
    (
        "F.4 2d periodic in y",
        "2d",
        F_DAMPED,
        [2, 1],
        [1, 0],
        Forcing("periodic", 200.0, 10.0),
        10.0,
    ),
    ("G.1 2d2dof damped", "2d2dof", G1, [3, 0, 3, 0], [1, 0, 1, 0], Forcing(), 1.0),
    (
        "2d2dof periodic on 1y",
        "2d2dof",
        G1,
        [3, 0, 3, 0],
        [1, 0, 1, 0],
        Forcing("periodic", 200.0, 10.0),
        1.0,
    ),
]


@pytest.mark.parametrize(
    "label,kind,params,u0,v0,forcing,t_end", MDOF_CASES, ids=[c[0] for c in MDOF_CASES]
)
def test_modal_closed_form_matches_numerical(label, kind, params, u0, v0, forcing, t_end):
    model = build(kind, params)
    pattern = model.force_pattern
    t, x, v = numerical(
        model.M,
        model.C,
        model.K,
        u0,
        v0,
        t_end=t_end,
        force=lambda s: forcing.signal(np.array(s)) * pattern,
    )
    r = modal_response(model, t, u0, v0, forcing)
    assert rel_err(r.u, x) < RTOL
    assert rel_err(r.v, v) < RTOL


def test_non_classical_has_no_modal_closed_form():
    model = build("2dof", {"k2": 30000, "c1": 200, "c2": 230, "c3": 300})  # app. E.3
    with pytest.raises(ParameterError, match="not classical"):
        modal_response(model, np.linspace(0, 1, 3), [3, 0], [1, 0])
