"""Each thesis erratum we list in docs/models.md, shown: the thesis' formula or code as written
against the numerical solution (solve_ivp), beside ours. Equation numbers are the thesis'."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from models_reference import APP_A, APP_D, RTOL, numerical, rel_err

from busdoor_ros.core.dsp import parabolic_peak
from busdoor_ros.core.models import build, modal_properties, modal_response, sdof_response
from busdoor_ros.core.models.closed_forms import Forcing

WRONG = 1e-3  # a thesis formula counts as wrong when it misses the reference by more than this


def _sdof_const(p):
    m, k, c = p["m"], p["k"], p["c"]
    w0 = math.sqrt(k / m)
    zeta = c / (2 * math.sqrt(k * m))
    return m, k, c, w0, zeta, w0 * math.sqrt(1 - zeta**2)


def test_app_a_velocity_multiplies_solution_by_decay_again():
    """App. A, def v(t): -w0 zeta e^{-zeta w0 t} u(t) + ... applies the decay to the whole u(t),
    steady state included; the derivative of the transient alone carries it."""
    p = APP_A
    m, k, c, w0, zeta, wd = _sdof_const(p)
    w, F, u0, v0 = p["omega"], p["F"], p["u0"], p["v0"]
    q = (m * w**2 - k) ** 2 + c**2 * w**2
    pp, b = (-m * w**2 * F + F * k) / q, F * c * w / q
    c1 = u0 - pp
    c2 = (v0 + zeta * w0 * c1 - w * b) / wd

    def u(t):
        e = np.exp(-zeta * w0 * t)
        return (
            e * c1 * np.cos(wd * t)
            + e * c2 * np.sin(wd * t)
            + pp * np.cos(w * t)
            + b * np.sin(w * t)
        )

    def v_thesis(t):
        e = np.exp(-zeta * w0 * t)
        return (
            -w0 * zeta * e * u(t)
            + e * wd * (-c1 * np.sin(wd * t) + c2 * np.cos(wd * t))
            - pp * w * np.sin(w * t)
            + w * b * np.cos(w * t)
        )

    t, x, v = numerical(m, c, k, u0, v0, force=lambda s: [F * math.cos(w * s)])
    assert rel_err(u(t), x[:, 0]) < RTOL  # its displacement is right ...
    assert rel_err(v_thesis(t), v[:, 0]) > WRONG  # ... its velocity is not
    ours = sdof_response(t, m, k, c, u0, v0, Forcing("periodic", F, w))
    assert rel_err(ours.v, v[:, 0]) < RTOL


def test_app_a_lfilter_on_the_spectrum_shifts_the_peak():
    """App. A filters the single-sided amplitude spectrum with lfilter (a causal IIR run along
    the frequency axis): the peak moves to higher frequency; the true peak stays put."""
    fs, f0 = 256.0, 10.44
    n = int(52.836 * fs)
    t = np.arange(n) / fs
    y = np.sin(2 * np.pi * f0 * t)
    P1 = np.abs(np.fft.rfft(y)) / n * 2
    xf = np.fft.rfftfreq(n, 1 / fs)
    b, a = scipy.signal.butter(4, 0.1)
    filtered = scipy.signal.lfilter(b, a, P1)
    true_peak = xf[np.argmax(P1)]
    assert abs(true_peak - f0) < fs / n
    shift_hz = xf[np.argmax(filtered)] - true_peak
    assert shift_hz > 5 * fs / n  # several bins (~0.17 Hz here): the filter delay along f
    # ours: no filter along frequency, a sub-bin peak of the unfiltered spectrum
    ours_hz = parabolic_peak(xf, P1, int(np.argmax(P1)))
    assert abs(ours_hz - f0) < 0.25 * fs / n  # parabolic bias on a rectangular window


def test_eq_6_77_sign_of_the_alpha3_term():
    """6.76/6.77 write +alpha3 s/(s^2 + w0^2) and alpha1 cos(wt) + alpha3 cos(w0 t); the
    decomposition F1 - F2 gives -alpha3. 6.78 (the end result) is right again."""
    m, k, _, w0, _, _ = _sdof_const(APP_D)
    F, w, u0, v0 = APP_D["F"], APP_D["omega"], APP_D["u0"], APP_D["v0"]
    a1 = a3 = m / (-m * w**2 + k)  # 6.71, 6.73
    t, x, _ = numerical(m, 0.0, k, u0, v0, force=lambda s: [F * math.cos(w * s)])
    eq_6_77 = (
        F / m * (a1 * np.cos(w * t) + a3 * np.cos(w0 * t))
        + u0 * np.cos(w0 * t)
        + v0 / w0 * np.sin(w0 * t)
    )
    eq_6_78 = (
        (u0 - F / (m * (w0**2 - w**2))) * np.cos(w0 * t)
        + v0 / w0 * np.sin(w0 * t)
        + F / (m * (w0**2 - w**2)) * np.cos(w * t)
    )
    assert rel_err(eq_6_77, x[:, 0]) > WRONG
    assert rel_err(eq_6_78, x[:, 0]) < RTOL
    ours = sdof_response(t, m, k, 0.0, u0, v0, Forcing("periodic", F, w))
    assert rel_err(ours.u, x[:, 0]) < RTOL


def test_eq_6_119_drops_the_steady_state():
    """6.118 mixes t into U(s); 6.119's u(t) keeps only the decaying part (read with the missing
    sin restored): the steady state p cos(wt) + (F c w/q) sin(wt) of 6.118 is lost."""
    m, k, c, w0, zeta, wd = _sdof_const(APP_D)
    F, w, u0, v0 = APP_D["F"], APP_D["omega"], APP_D["u0"], APP_D["v0"]
    q = c**2 * w**2 + k**2 - 2 * k * m * w**2 + m**2 * w**4
    p = (-m * w**2 + k) * F / q
    t, x, _ = numerical(m, c, k, u0, v0, force=lambda s: [F * math.cos(w * s)])
    transient = np.exp(-zeta * w0 * t) * (
        (u0 - p) * np.cos(wd * t)
        + (v0 + zeta * w0 * (u0 - p) - F * c * w**2 / q) / wd * np.sin(wd * t)
    )
    assert rel_err(transient, x[:, 0]) > WRONG
    whole = transient + p * np.cos(w * t) + F * c * w / q * np.sin(w * t)  # 4.48
    assert rel_err(whole, x[:, 0]) < RTOL
    ours = sdof_response(t, m, k, c, u0, v0, Forcing("periodic", F, w))
    assert rel_err(ours.u, x[:, 0]) < RTOL


E1 = {"m1": 40.0, "m2": 40.0, "k1": 10000.0, "k2": 20000.0, "k3": 10000.0}


def test_eq_7_12_coefficient_of_omega_squared():
    """7.11/7.12 write m1 (k1 + k3) + m2 (k1 + k2); expanding the determinant gives
    m1 (k2 + k3) + m2 (k1 + k2). With app. E.1's values the thesis' roots are not eigenvalues."""
    m1, m2, k1, k2, k3 = (E1[n] for n in ("m1", "m2", "k1", "k2", "k3"))
    exact = scipy.linalg.eigh(
        np.array([[k1 + k2, -k2], [-k2, k2 + k3]]), np.diag([m1, m2]), eigvals_only=True
    )
    const = k1 * k2 + k1 * k3 + k2 * k3
    thesis = np.sort(np.roots([m1 * m2, -(m1 * (k1 + k3) + m2 * (k1 + k2)), const]).real)
    ours = np.sort(np.roots([m1 * m2, -(m1 * (k2 + k3) + m2 * (k1 + k2)), const]).real)
    assert rel_err(thesis, exact) > WRONG
    assert rel_err(ours, exact) < 1e-12
    model = build("2dof", {**E1, "c1": 0.0, "c2": 0.0, "c3": 0.0})
    product = np.sort((2 * np.pi * modal_properties(model).f0_hz) ** 2)
    assert rel_err(product, exact) < 1e-12


def test_eq_7_14_square_root_placement():
    """7.14/7.15 put the root on the constant term only: 1/2 S +- 1/2 [S^2 - 4 sqrt(P)].
    The quadratic formula is w^2 = 1/2 S +- 1/2 sqrt(S^2 - 4 P)."""
    m1, m2, k1, k2, k3 = (E1[n] for n in ("m1", "m2", "k1", "k2", "k3"))
    S = ((k1 + k2) * m2 + (k2 + k3) * m1) / (m1 * m2)
    P = ((k1 + k2) * (k2 + k3) - k2**2) / (m1 * m2)
    exact = (
        np.sort(
            2 * np.pi * modal_properties(build("2dof", {**E1, "c1": 0, "c2": 0, "c3": 0})).f0_hz
        )
        ** 2
    )
    thesis = np.sort([S / 2 - (S**2 - 4 * math.sqrt(P)) / 2, S / 2 + (S**2 - 4 * math.sqrt(P)) / 2])
    ours = np.sort([S / 2 - math.sqrt(S**2 - 4 * P) / 2, S / 2 + math.sqrt(S**2 - 4 * P) / 2])
    assert rel_err(thesis, exact) > WRONG
    assert rel_err(ours, exact) < 1e-12


def _modal_2dof(params):
    model = build("2dof", params)
    Mh = np.diag(np.sqrt(np.diag(model.M)))
    Kt = np.linalg.inv(Mh) @ model.K @ np.linalg.inv(Mh)
    ev, P = np.linalg.eigh(Kt)
    Ct = P.T @ np.linalg.inv(Mh) @ model.C @ np.linalg.inv(Mh) @ P
    return model, Mh, ev, P, Ct


def test_ch7_initial_velocity_divided_per_coordinate():
    """Below 7.36: [c2, c4] = P^T M^1/2 [v01/w1, v02/w2] divides each physical velocity by a
    modal frequency; the modal velocity P^T M^1/2 v0 must be divided mode by mode (app. E.1's
    code does that right). With E.1's v0 = (1, 0) the text's version is wrong."""
    model, Mh, ev, P, _ = _modal_2dof({**E1, "c1": 0, "c2": 0, "c3": 0})
    w = np.sqrt(ev)
    u0, v0 = np.array([3.0, 0.0]), np.array([1.0, 0.0])
    t, x, _ = numerical(model.M, model.C, model.K, u0, v0)

    def u(cs, cc):
        r = cc[None, :] * np.cos(np.outer(t, w)) + cs[None, :] * np.sin(np.outer(t, w))
        return r @ (np.linalg.inv(Mh) @ P).T

    c_cos = P.T @ Mh @ u0
    text = u(P.T @ Mh @ (v0 / w), c_cos)
    right = u((P.T @ Mh @ v0) / w, c_cos)
    assert rel_err(text, x) > WRONG
    assert rel_err(right, x) < RTOL
    assert rel_err(modal_response(model, t, u0, v0).u, x) < RTOL


def test_app_e2_g1_code_divides_by_w0_not_wd():
    """App. E.2, E.3 and G.1: c2 = (rdot0 + r0 w zeta)/sqrt(ev1) divides by the undamped w0;
    the damped solution needs w_d = w0 sqrt(1 - zeta^2) (7.48 in the text has it right)."""
    model, Mh, ev, P, Ct = _modal_2dof({**E1, "c1": 100.0, "c2": 300.0, "c3": 100.0})  # E.2
    w0 = np.sqrt(ev)
    zeta = np.diag(Ct) / (2 * w0)
    wd = w0 * np.sqrt(1 - zeta**2)
    u0, v0 = np.array([3.0, 0.0]), np.array([1.0, 0.0])
    t, x, _ = numerical(model.M, model.C, model.K, u0, v0)
    r0, rd0 = P.T @ Mh @ u0, P.T @ Mh @ v0

    def u(divisor):
        cs = (rd0 + r0 * w0 * zeta) / divisor
        e = np.exp(-np.outer(t, zeta * w0))
        r = e * (r0 * np.cos(np.outer(t, wd)) + cs * np.sin(np.outer(t, wd)))
        return r @ (np.linalg.inv(Mh) @ P).T

    assert rel_err(u(w0), x) > 1e-5  # small because zeta is small, but far above the solver
    assert rel_err(u(wd), x) < RTOL
    assert rel_err(modal_response(model, t, u0, v0).u, x) < RTOL


F_DAMPED = {
    "m": 80.0,
    "k1x": 8000.0,
    "k1y": 9000.0,
    "k2x": 5000.0,
    "k2y": 1000.0,
    "c1x": 200.0,
    "c2x": 100.0,
    "c1y": 200.0,
    "c2y": 100.0,
}


def _f_consts():
    p = F_DAMPED
    m, kx, ky = p["m"], p["k1x"] + p["k2x"], p["k1y"] + p["k2y"]
    cx, cy = p["c1x"] + p["c2x"], p["c1y"] + p["c2y"]
    wx, wy = math.sqrt(kx / m), math.sqrt(ky / m)
    zx, zy = cx / (2 * math.sqrt(kx * m)), cy / (2 * math.sqrt(ky * m))
    return m, kx, ky, cx, cy, wx, wy, zx, zy, wx * math.sqrt(1 - zx**2), wy * math.sqrt(1 - zy**2)


def test_eq_8_42_decay_without_zeta_and_argument_without_t():
    """8.42 (x row, repeated in 8.45 and 8.3): e^{-w0x t} has lost zeta_x and the cos/sin
    arguments their t; app. F.2's code has exp(-wx zetax t) cos(wdx t), which is right."""
    m, kx, ky, cx, cy, wx, wy, zx, zy, wdx, wdy = _f_consts()
    u0, v0 = 2.0, 1.0
    t, x, _ = numerical(m, cx, kx, u0, v0, t_end=10.0)
    a1, a2 = u0, (v0 + u0 * wx * zx) / wdx
    text = np.exp(-wx * t) * (a1 * math.cos(wdx) + a2 * math.sin(wdx))
    code = np.exp(-wx * zx * t) * (a1 * np.cos(wdx * t) + a2 * np.sin(wdx * t))
    assert rel_err(text, x[:, 0]) > WRONG
    assert rel_err(code, x[:, 0]) < RTOL
    assert rel_err(sdof_response(t, m, kx, cx, u0, v0).u, x[:, 0]) < RTOL


def test_eq_8_3_misplaced_parenthesis_in_the_denominator():
    """8.3's solution divides by (m w^2 - (k1y + k2y)^2 + (c1y + c2y)^2 w^2); the steady state
    of 4.47 needs ((m w^2 - (k1y + k2y))^2 + (c1y + c2y)^2 w^2), as its own alpha3 has."""
    m, kx, ky, cx, cy, wx, wy, zx, zy, wdx, wdy = _f_consts()
    F, w, u0, v0 = 200.0, 10.0, 1.0, 0.0

    def uy(den):
        p, b = (-m * w**2 * F + F * ky) / den, F * cy * w / den
        c3 = u0 - p
        c4 = (v0 + wy * zy * c3 - F * cy * w**2 / den) / wdy
        e = np.exp(-wy * zy * t)
        return (
            e * (c3 * np.cos(wdy * t) + c4 * np.sin(wdy * t))
            + p * np.cos(w * t)
            + b * np.sin(w * t)
        )

    t, x, _ = numerical(m, cy, ky, u0, v0, t_end=10.0, force=lambda s: [F * math.cos(w * s)])
    assert rel_err(uy(m * w**2 - ky**2 + cy**2 * w**2), x[:, 0]) > WRONG
    assert rel_err(uy((m * w**2 - ky) ** 2 + cy**2 * w**2), x[:, 0]) < RTOL
    ours = sdof_response(t, m, ky, cy, u0, v0, Forcing("periodic", F, w))
    assert rel_err(ours.u, x[:, 0]) < RTOL


def test_app_f3_f4_code_multiplies_by_u0y_again():
    """App. F.3/F.4: c4 = (v0[2] + u0[2] wy zetay c3 ...)/wdy has an extra factor u0[2]. The
    thesis' u0 = (2, 1) has u0[2] = 1, which hides it; with u0y = 2 the curve is wrong."""
    m, kx, ky, cx, cy, wx, wy, zx, zy, wdx, wdy = _f_consts()
    F = 200.0
    for u0y, hidden in ((1.0, True), (2.0, False)):
        t, x, _ = numerical(m, cy, ky, u0y, 0.0, t_end=10.0, force=lambda s: [F])
        c3 = u0y - F / ky
        e = np.exp(-wy * zy * t)

        def uy(c4, c3=c3, e=e, t=t):
            return e * (c3 * np.cos(wdy * t) + c4 * np.sin(wdy * t)) + F / ky

        code = uy((0.0 + u0y * wy * zy * c3) / wdy)
        text = uy((0.0 + wy * zy * c3) / wdy)  # 8.45's alpha4
        assert rel_err(text, x[:, 0]) < RTOL
        assert (rel_err(code, x[:, 0]) < RTOL) == hidden
        ours = sdof_response(t, m, ky, cy, u0y, 0.0, Forcing("constant", F))
        assert rel_err(ours.u, x[:, 0]) < RTOL


def test_app_f1_code_stiffness_matrix_typo():
    """App. F.1: K = [k1x+k2x 0; 0 k2x+k2y] (k2x for k1y). Unused there (wx, wy are right), but
    its y frequency would be sqrt((k2x + k2y)/m), not sqrt((k1y + k2y)/m)."""
    p = {"m": 80.0, "k1x": 1.0, "k1y": 3.0, "k2x": 2.0, "k2y": 1.0}
    K_code = np.diag([p["k1x"] + p["k2x"], p["k2x"] + p["k2y"]])
    ours = build("2d", {**p, "c1x": 0, "c2x": 0, "c1y": 0, "c2y": 0})
    f_code = np.sqrt(np.diag(K_code) / p["m"]) / (2 * np.pi)
    f_ours = modal_properties(ours).f0_hz  # ascending: x (3 N/m) then y (4 N/m)
    assert f_code[1] != pytest.approx(f_ours[1], rel=WRONG)
    assert f_ours[1] == pytest.approx(
        math.sqrt((p["k1y"] + p["k2y"]) / p["m"]) / (2 * np.pi), rel=1e-12
    )


def test_eq_9_4_stiffness_entry_and_9_1_ordering():
    """9.4 has -c_ky (a damping symbol) where K needs -k2y; 9.1 orders (1x, 1y, 2x, 2y) but 9.3
    multiplies (1x, 2x, 1y, 2y). Our 2d2dof uses 9.3's order and a symmetric K with -k2y."""
    model = build("2d2dof")
    assert model.coords == ("1x", "2x", "1y", "2y")
    assert model.K[3, 2] == model.K[2, 3] == -model.params["k2y"]
    # G.1's own check passes through our modal closed form (classical: symmetric chains)
    t = np.linspace(0, 1, 201)
    r = modal_response(model, t, [3, 0, 3, 0], [1, 0, 1, 0])
    t2, x, _ = numerical(model.M, model.C, model.K, [3, 0, 3, 0], [1, 0, 1, 0], n=201)
    assert rel_err(r.u, x) < RTOL
