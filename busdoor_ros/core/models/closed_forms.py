"""Closed-form responses of every case the thesis solves (ch. 4, 6, 7, 8, 9), derived afresh.

SDOF m u'' + c u' + k u = f(t) with f = 0, F or F cos(omega t), for undamped, under-, critically
and over-damped motion and the undamped resonance omega = omega0 (secular term t sin). Classically
damped MDOF models are the same SDOF solutions per undamped mode (u = Phi r, Phi^T M Phi = I).
The homogeneous part is written with
    S(t) = e^{-s t} sin(wd t)/wd    (wd^2 = k/m - s^2 > 0, s = c/2m),
    S(t) = e^{-s t} t              (critical),
    S(t) = e^{-s t} sinh(g t)/g     (g^2 = s^2 - k/m > 0),
and E(t) the matching e^{-s t} (cos | 1 | cosh), so that u = u0 E + (v0 + s u0) S is one formula
for all three regimes, free of the 0/0 of the textbook forms near critical damping and of
overflow for stiff over-damped parameters. Ch. 7.1.1's decoupling approximation (each mode an
exact SDOF, off-diagonal modal damping dropped) is measured here against the exact coupled
free response.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.models.linear import LinearModel, modal_properties

FORCINGS = ("free", "constant", "periodic")


@dataclass(frozen=True)
class Forcing:
    """A force signal: free (none), constant F (N) or periodic F cos(omega t)."""

    kind: str = "free"
    F_n: float = 0.0
    omega_rad_s: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in FORCINGS:
            raise ParameterError(f"forcing: {self.kind!r} is not one of {FORCINGS}")
        for name in ("F_n", "omega_rad_s"):
            if not np.isfinite(getattr(self, name)):
                raise ParameterError(f"forcing: {name} must be finite")
        if self.kind == "periodic" and self.omega_rad_s < 0:
            raise ParameterError("forcing: omega must be >= 0 rad/s")

    def signal(self, time_s: np.ndarray) -> np.ndarray:
        t = np.asarray(time_s, dtype=float)
        if self.kind == "free":
            return np.zeros_like(t)
        if self.kind == "constant":
            return np.full_like(t, self.F_n)
        return self.F_n * np.cos(self.omega_rad_s * t)


@dataclass(frozen=True)
class Response:
    """Displacement (m), velocity (m/s) and acceleration (m/s^2) at time_s (s)."""

    time_s: np.ndarray
    u: np.ndarray
    v: np.ndarray
    a: np.ndarray


def _kernels(t: np.ndarray, m: float, k: float, c: float) -> tuple[np.ndarray, np.ndarray]:
    """(E, S): E = e^{-s t} * (cos | 1 | cosh) and S as in the module docstring."""
    s = c / (2 * m)
    disc = k / m - s * s
    if disc >= 0:
        wd = np.sqrt(disc)
        decay = np.exp(-s * t)
        return decay * np.cos(wd * t), decay * t * np.sinc(wd * t / np.pi)
    g = np.sqrt(-disc)
    slow = np.exp((g - s) * t)  # g < s: both exponents negative, no overflow when stiff
    E = 0.5 * slow * (1.0 + np.exp(-2 * g * t))
    S = slow * (-np.expm1(-2 * g * t)) / (2 * g)
    return E, S


def _check_sdof(m: float, k: float, c: float) -> None:
    for name, value in (("m", m), ("k", k), ("c", c)):
        if not np.isfinite(value):
            raise ParameterError(f"sdof: {name} must be finite, got {value}")
    if m <= 0 or k <= 0:
        raise ParameterError(f"sdof: m and k must be > 0, got m={m}, k={k}")
    if c < 0:
        raise ParameterError(f"sdof: c must be >= 0, got {c}")


def sdof_free(time_s, m: float, k: float, c: float, u0: float, v0: float) -> Response:
    """m u'' + c u' + k u = 0 from u(0) = u0, u'(0) = v0 (ch. 4.1, 4.1.1, 6.2, 6.2.1)."""
    _check_sdof(m, k, c)
    t = np.asarray(time_s, dtype=float)
    s, w02 = c / (2 * m), k / m
    E, S = _kernels(t, m, k, c)
    u = u0 * E + (v0 + s * u0) * S
    v = v0 * E - (s * v0 + w02 * u0) * S
    return Response(t, u, v, -(c * v + k * u) / m)


def sdof_response(
    time_s, m: float, k: float, c: float, u0: float, v0: float, forcing: Forcing = Forcing()
) -> Response:
    """Any thesis SDOF case: free, constant F (4.2, 6.3) or F cos(omega t) (4.3, 6.4)."""
    _check_sdof(m, k, c)
    t = np.asarray(time_s, dtype=float)
    f = forcing.signal(t)
    if forcing.kind == "free":
        return sdof_free(t, m, k, c, u0, v0)
    if forcing.kind == "constant":
        us = forcing.F_n / k  # static deflection: the particular solution
        h = sdof_free(t, m, k, c, u0 - us, v0)
        u, v = h.u + us, h.v
        return Response(t, u, v, (f - c * v - k * u) / m)
    w, F = forcing.omega_rad_s, forcing.F_n
    w0 = np.sqrt(k / m)
    if c == 0 and abs(w - w0) <= 1e-12 * w0:
        # Resonance (4.39, 6.81): particular solution F/(2 m w0) t sin(w0 t), zero at t = 0
        # with zero slope, so the homogeneous part keeps u0, v0.
        h = sdof_free(t, m, k, 0.0, u0, v0)
        amp = F / (2 * m * w0)
        u = h.u + amp * t * np.sin(w0 * t)
        v = h.v + amp * (np.sin(w0 * t) + w0 * t * np.cos(w0 * t))
        return Response(t, u, v, (f - k * u) / m)
    X = F / (k - m * w * w + 1j * c * w)  # complex amplitude of the steady state (4.44)
    up = X.real * np.cos(w * t) - X.imag * np.sin(w * t)
    vp = -w * X.real * np.sin(w * t) - w * X.imag * np.cos(w * t)
    h = sdof_free(t, m, k, c, u0 - X.real, v0 + w * X.imag)
    u, v = h.u + up, h.v + vp
    return Response(t, u, v, (f - c * v - k * u) / m)


def modal_response(
    model: LinearModel, time_s, u0, v0, forcing: Forcing = Forcing(), decoupled: bool = False
) -> Response:
    """Classically damped MDOF (ch. 7, 8, 9): an SDOF closed form per undamped mode.

    The force acts along model.force_pattern. With non-classical damping this raises, unless
    decoupled=True asks for the decoupling approximation of ch. 7.1.1 (off-diagonal modal
    damping dropped), which is then an approximation, not the solution.
    """
    props = modal_properties(model)
    if not props.classical and not decoupled:
        raise ParameterError(
            f"model {model.kind}: damping is not classical (C M^-1 K not symmetric); no modal "
            "closed form, use the discrete-time simulation or decoupled=True"
        )
    if np.any(props.f0_hz <= 0):
        raise ParameterError(
            f"model {model.kind}: a rigid-body mode (K singular) has no closed form"
        )
    t = np.asarray(time_s, dtype=float)
    phi, D = props.mode_shapes, props.modal_damping
    r0 = phi.T @ model.M @ np.asarray(u0, dtype=float)
    rd0 = phi.T @ model.M @ np.asarray(v0, dtype=float)
    gain = phi.T @ model.force_pattern  # modal participation of the force
    w2 = (2 * np.pi * props.f0_hz) ** 2
    modes = [
        sdof_response(
            t,
            1.0,
            w2[i],
            max(D[i, i], 0.0),
            r0[i],
            rd0[i],
            Forcing(forcing.kind, forcing.F_n * gain[i], forcing.omega_rad_s),
        )
        for i in range(model.n)
    ]
    u, v, a = (np.column_stack([getattr(r, q) for r in modes]) @ phi.T for q in "uva")
    return Response(t, u, v, a)


# ---------------------------------------------------------------- decoupling (ch. 7.1.1)


@dataclass(frozen=True)
class DecouplingError:
    """Free response from u0, v0: the decoupling approximation against the exact solution."""

    time_s: np.ndarray
    exact_m: np.ndarray  # (n_t, n) displacements
    decoupled_m: np.ndarray
    max_abs_error_m: float
    relative_error: float  # max |decoupled - exact| / max |exact|


def decoupled_free_response(model: LinearModel, u0, v0, time_s: np.ndarray) -> np.ndarray:
    """Ch. 7.1.1: keep only the diagonal of Phi^T C Phi; each mode an exact SDOF free motion."""
    props = modal_properties(model)
    phi = props.mode_shapes
    r0 = phi.T @ model.M @ np.asarray(u0, dtype=float)
    rd0 = phi.T @ model.M @ np.asarray(v0, dtype=float)
    w0 = 2 * np.pi * props.f0_hz
    r = np.column_stack(
        [
            sdof_free(time_s, 1.0, w0[i] ** 2, props.modal_damping[i, i], r0[i], rd0[i]).u
            for i in range(model.n)
        ]
    )
    return r @ phi.T


def exact_free_response(model: LinearModel, u0, v0, time_s: np.ndarray) -> np.ndarray:
    """x(t) = [e^{A t} s0]_x of the coupled first-order system (exact, no modal truncation)."""
    t = np.asarray(time_s, dtype=float)
    A = model.state_space()[0]
    s0 = np.concatenate([np.asarray(u0, dtype=float), np.asarray(v0, dtype=float)])
    steps = np.diff(t)
    if t.size > 2 and t[0] == 0 and np.allclose(steps, steps[0], rtol=1e-12, atol=0):
        step = scipy.linalg.expm(A * steps[0])  # uniform grid: powers of one exponential
        out = np.empty((t.size, s0.size))
        out[0] = s0
        for i in range(1, t.size):
            out[i] = step @ out[i - 1]
        return out[:, : model.n]
    return np.array([scipy.linalg.expm(A * ti) @ s0 for ti in t])[:, : model.n]


def decoupling_error(model: LinearModel, u0, v0, time_s: np.ndarray) -> DecouplingError:
    time_s = np.asarray(time_s, dtype=float)
    exact = exact_free_response(model, u0, v0, time_s)
    approx = decoupled_free_response(model, u0, v0, time_s)
    err = float(np.abs(approx - exact).max())
    scale = max(float(np.abs(exact).max()), np.finfo(float).tiny)
    return DecouplingError(time_s, exact, approx, err, err / scale)
