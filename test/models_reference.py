"""Shared by the model tests: a tight numerical reference (solve_ivp) and the thesis' parameters."""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

RTOL = 1e-6  # the bar: closed form vs numerical solution, relative to the signal's peak

# App. D (ch. 4): m, k from app. A, c = 870 (sic, ch. 5 has 670), F = 3000 N, omega = 60 rad/s.
APP_D = {
    "m": 80.0,
    "k": 344531.52293809,
    "c": 870.0,
    "F": 3000.0,
    "omega": 60.0,
    "u0": 3.0,
    "v0": 0.0,
}
# App. A (ch. 5): the door model compared with the measurements.
APP_A = {
    "m": 80.0,
    "k": 344531.52293809,
    "c": 670.0,
    "F": 25.0,
    "omega": 10.730746216426404,
    "u0": 0.035,
    "v0": 0.0,
}


def numerical(M, C, K, u0, v0, force=None, t_end=1.0, n=2001, base=None):
    """solve_ivp (DOP853, rtol 1e-10) of M x'' + C x' + K x = force(t) - M 1 base(t)."""
    M, C, K = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (M, C, K))
    n_dof = M.shape[0]
    Minv = np.linalg.inv(M)
    zero = np.zeros(n_dof)

    def rhs(t, s):
        x, v = s[:n_dof], s[n_dof:]
        f = zero if force is None else np.asarray(force(t), dtype=float)
        a = Minv @ (f - C @ v - K @ x)
        if base is not None:
            a = a - base(t)
        return np.concatenate([v, a])

    s0 = np.concatenate([np.atleast_1d(u0), np.atleast_1d(v0)]).astype(float)
    t = np.linspace(0.0, t_end, n)
    scale = max(np.abs(s0).max(), 1e-3)
    sol = solve_ivp(
        rhs, (0.0, t_end), s0, method="DOP853", t_eval=t, rtol=1e-10, atol=1e-14 * scale
    )
    assert sol.success, sol.message
    return t, sol.y[:n_dof].T, sol.y[n_dof:].T


def rel_err(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.abs(a - b).max() / np.abs(b).max())
