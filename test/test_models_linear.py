"""Model building, validation, modal properties, transfer functions, decoupling (ch. 6, 7.1.1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from models_reference import RTOL, numerical, rel_err

from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.models import LinearModel, build, modal_properties, retune
from busdoor_ros.core.models.closed_forms import decoupling_error, exact_free_response
from busdoor_ros.core.models.linear import is_classically_damped, transfer_function

E2 = {"k1": 10000, "k2": 20000, "k3": 10000, "c1": 100, "c2": 300, "c3": 100}  # classical
E3 = {"k1": 10000, "k2": 30000, "k3": 10000, "c1": 200, "c2": 230, "c3": 300}  # non-classical


def test_sdof_defaults_are_the_thesis_door():
    props = modal_properties(build("sdof"))
    m, k, c = 80.0, 344531.52293809, 670.0
    w0 = math.sqrt(k / m)
    zeta = c / (2 * math.sqrt(k * m))
    assert props.f0_hz[0] == pytest.approx(w0 / (2 * math.pi), rel=1e-12)
    assert props.zeta[0] == pytest.approx(zeta, rel=1e-12)
    # poles -zeta w0 +- i w0 sqrt(1 - zeta^2) (4.18); |p| = w0 (ch. 6.5)
    wd = w0 * math.sqrt(1 - zeta**2)
    np.testing.assert_allclose(
        np.sort_complex(props.poles),
        np.sort_complex([-zeta * w0 - 1j * wd, -zeta * w0 + 1j * wd]),
        rtol=1e-12,
    )
    assert props.pole_f0_hz[0] == pytest.approx(w0 / (2 * math.pi), rel=1e-12)
    assert props.pole_zeta[0] == pytest.approx(zeta, rel=1e-10)


def test_modal_parameters_give_f0_and_zeta():
    props = modal_properties(build("sdof", {"f0_hz": 10.0, "zeta": 0.05, "m": 50.0}))
    assert props.f0_hz[0] == pytest.approx(10.0, rel=1e-12)
    assert props.zeta[0] == pytest.approx(0.05, rel=1e-12)
    props2 = modal_properties(build("2d", {"f0y_hz": 3.0, "zetay": 0.1}))
    y = int(np.argmax(np.abs(props2.mode_shapes[1])))
    assert props2.f0_hz[y] == pytest.approx(3.0, rel=1e-12)
    assert props2.zeta[y] == pytest.approx(0.1, rel=1e-12)


def test_sdof_transfer_function_has_no_zeros():
    """H(s) = 1/(m s^2 + c s + k) (6.121 per unit mass): no zeros, the two poles."""
    model = build("sdof")
    tf = transfer_function(model, "u", "u")
    assert tf.zeros.size == 0
    np.testing.assert_allclose(
        np.real_if_close(tf.den / tf.den[0]), [1, 670.0 / 80.0, 344531.52293809 / 80.0], rtol=1e-10
    )
    assert tf.gain == pytest.approx(1 / 80.0, rel=1e-10)


def test_chain_transfer_zeros_are_the_cofactor_roots():
    """H11 = (m2 s^2 + (c2+c3) s + k2+k3)/det, H21 = (c2 s + k2)/det."""
    model = build("2dof", E3)
    p = model.params
    z11 = np.sort_complex(transfer_function(model, "1", "1").zeros)
    expect = np.sort_complex(np.roots([p["m2"], p["c2"] + p["c3"], p["k2"] + p["k3"]]))
    np.testing.assert_allclose(z11, expect, rtol=1e-8)
    z21 = transfer_function(model, "2", "1").zeros
    np.testing.assert_allclose(z21, [-p["k2"] / p["c2"]], rtol=1e-8)
    # the poles are the roots of det(M s^2 + C s + K), the state matrix eigenvalues
    np.testing.assert_allclose(
        np.sort_complex(transfer_function(model, "2", "1").poles),
        np.sort_complex(modal_properties(model).poles),
        rtol=1e-8,
    )


def test_mode_shapes_are_mass_normalised_and_solve_the_eigenproblem():
    for kind in ("2dof", "2d", "2d2dof"):
        model = build(kind)
        props = modal_properties(model)
        phi, w2 = props.mode_shapes, (2 * np.pi * props.f0_hz) ** 2
        np.testing.assert_allclose(phi.T @ model.M @ phi, np.eye(model.n), atol=1e-12)
        np.testing.assert_allclose(
            model.K @ phi, model.M @ phi * w2, rtol=1e-9, atol=1e-9 * np.abs(model.K).max()
        )


def test_classical_damping_criterion():
    assert is_classically_damped(build("2dof", E2))
    assert not is_classically_damped(build("2dof", E3))
    model = build("2dof", E3)
    rayleigh = LinearModel(model.M, 0.3 * model.M + 2e-3 * model.K, model.K, model.coords)
    assert is_classically_damped(rayleigh)
    assert modal_properties(build("2d2dof")).classical  # app. G.1: symmetric chains
    props = modal_properties(build("2dof", E3))
    assert abs(props.modal_damping[0, 1]) > 1.0  # the coupling the approximation drops


def test_decoupling_error_against_exact_coupled_solution():
    """Ch. 7.1.1 with app. E.3's parameters and initial conditions."""
    t = np.linspace(0, 1, 401)
    model = build("2dof", E3)
    t_num, x, _ = numerical(model.M, model.C, model.K, [3, 0], [1, 0], n=401)
    exact = exact_free_response(model, [3, 0], [1, 0], t)
    assert rel_err(exact, x) < RTOL  # the exact coupled solution is exact
    err = decoupling_error(model, [3, 0], [1, 0], t)
    assert err.relative_error > 1e-3  # the approximation is visibly off ...
    assert err.relative_error < 0.2  # ... but close, as Adhikari says for light coupling
    classical = decoupling_error(build("2dof", E2), [3, 0], [1, 0], t)
    assert classical.relative_error < 1e-9  # nothing is dropped when D is diagonal


@pytest.mark.parametrize(
    "kind,params,match",
    [
        ("sdof", {"m": 0.0}, "m .mass. must be > 0"),
        ("sdof", {"k": -1.0}, "k .stiffness. must be > 0"),
        ("sdof", {"c": -0.1}, "c .damping. must be >= 0"),
        ("sdof", {"c": float("nan")}, "c must be finite"),
        ("2dof", {"k3": 0.0}, "k3"),
        ("2d", {"c2y": -1.0}, "c2y"),
        ("2d2dof", {"m2": float("inf")}, "m2 must be finite"),
        ("sdof", {"k1": 1.0}, "unknown parameter"),
        ("sdof", {"f0_hz": -1.0}, "f0_hz must be > 0"),
        ("sdof", {"m": "heavy"}, "must be a number"),
        ("chain", {}, "not one of"),
    ],
)
def test_bad_parameters_are_refused_with_the_reason(kind, params, match):
    with pytest.raises(ParameterError, match=match):
        build(kind, params)


def test_bad_matrices_are_refused_with_the_reason():
    eye = np.eye(2)
    with pytest.raises(ParameterError, match="singular"):
        LinearModel(np.diag([1.0, 0.0]), eye, eye, ("1", "2"))
    with pytest.raises(ParameterError, match="shape"):
        LinearModel(eye, np.eye(3), eye, ("1", "2"))
    with pytest.raises(ParameterError, match="NaN"):
        LinearModel(eye, eye * np.nan, eye, ("1", "2"))
    with pytest.raises(ParameterError, match="not symmetric"):
        LinearModel(eye, eye, np.array([[2.0, 1.0], [0.0, 2.0]]), ("1", "2"))
    with pytest.raises(ParameterError, match="negative eigenvalue"):
        LinearModel(eye, -eye, eye, ("1", "2"))


def test_retune_moves_the_dominant_mode():
    sdof = retune(build("sdof"), 9.5, 0.08)
    props = modal_properties(sdof)
    assert props.f0_hz[0] == pytest.approx(9.5, rel=1e-12)
    assert props.zeta[0] == pytest.approx(0.08, rel=1e-12)
    assert sdof.params["m"] == 80.0
    planar = retune(build("2d2dof"), 2.5, 0.03)
    props = modal_properties(planar)
    i = int(np.argmax(np.abs(props.mode_shapes.T @ planar.M @ planar.base_influence)))
    assert props.f0_hz[i] == pytest.approx(2.5, rel=1e-12)
    assert props.zeta[i] == pytest.approx(0.03, rel=1e-12)
    with pytest.raises(ParameterError, match="f0"):
        retune(build("sdof"), float("nan"), 0.05)
