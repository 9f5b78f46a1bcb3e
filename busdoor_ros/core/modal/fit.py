"""Maximum-likelihood SDOF fits whose damping is not limited by the frequency resolution.

Reference-based (portal and door): the rectangular-window DFTs satisfy
Y_k = exp(-i w tau) (H_k X_k + T_k) + E_k for a linear leaf whose sensor lags the portal's by
tau (clocks, filters, transport), where T_k = (a + b i w) / D(w) is the leakage (transient) term
of the window edges and E_k the noise. With white sensor noise of DFT variances s_y (door) and
s_x (portal), the errors-in-variables maximum-likelihood cost is

    V = sum_k |exp(i w tau) Y_k - H_k X_k - T_k|^2 / (s_y + |H_k|^2 s_x)

(Pintelon & Schoukens, System Identification, ch. 7), minimised by Levenberg-Marquardt over
(f0, zeta, tau, a, b). A delay is a phase ramp that a fit without tau reads as damping, so tau
is fitted jointly; its start is the phase slope of the Welch transmissibility against the
initial SDOF. The Gauss-Newton Hessian, scaled by the residual variance, gives the covariance.

Output-only (door alone): Whittle likelihood of the periodogram I_k with the spectrum
S_k = |H_k|^2 B(f_k) + s_y, where B = exp(b0 + b1 ln(f / f_c)) is the excitation's colour as a
local power law. Fisher scoring; the inverse Fisher information gives the covariance.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from busdoor_ros.core.modal.sdof import TWO_PI, transmissibility_terms

Z95 = 1.959963984540054  # two-sided 95 % normal quantile


@dataclass
class FitResult:
    """An SDOF fit over `band_hz`; *_se are standard errors from the curvature of the cost."""

    method: str
    f0_hz: float
    zeta: float
    f0_se_hz: float
    zeta_se: float
    band_hz: tuple[float, float]
    n_bins: int
    iterations: int
    converged: bool
    residual_ratio: float  # residual variance / its expectation under the noise model (~1)
    gof_stat: float  # goodness of fit: misfit statistic (F or chi^2 / dof; ~1 under the model)
    gof_p: float  # its p value: small = the model does not describe the window
    delay_s: float | None = None  # door minus portal (reference fit only)
    delay_se_s: float | None = None

    @property
    def delay_s_ci95(self) -> tuple[float, float] | None:
        if self.delay_s is None:
            return None
        return (self.delay_s - Z95 * self.delay_se_s, self.delay_s + Z95 * self.delay_se_s)

    @property
    def f0_hz_ci95(self) -> tuple[float, float]:
        return (self.f0_hz - Z95 * self.f0_se_hz, self.f0_hz + Z95 * self.f0_se_hz)

    @property
    def zeta_ci95(self) -> tuple[float, float]:
        return (max(0.0, self.zeta - Z95 * self.zeta_se), self.zeta + Z95 * self.zeta_se)


def _gram(jac: np.ndarray) -> np.ndarray:
    """J^T J of the real residual vector [Re r; Im r] (J complex) or of r itself (J real)."""
    # einsum, not BLAS: a threaded gemm on a busy 2-core machine costs milliseconds here.
    return np.einsum("ki,kj->ij", jac.conj(), jac).real


def _levenberg_marquardt(residual_jac, theta, valid, max_iter=40, tol=1e-10):
    """Minimise sum |r(theta)|^2 over real theta; residual_jac(theta) -> (r, J), complex or
    real (a complex residual is its real and imaginary parts); valid(theta) -> bool."""
    r, jac = residual_jac(theta)
    cost, lam, converged, it = float(np.vdot(r, r).real), 1e-3, False, 0
    for it in range(1, max_iter + 1):
        jtj, jtr = _gram(jac), np.einsum("ki,k->i", jac.conj(), r).real
        diag = np.diag(jtj).copy()
        diag[diag == 0] = 1.0
        while True:
            try:
                step = np.linalg.solve(jtj + lam * np.diag(diag), -jtr)
            except np.linalg.LinAlgError:
                step = None
            trial = theta + step if step is not None else theta
            if step is not None and valid(trial):
                r_new, jac_new = residual_jac(trial)
                cost_new = float(np.vdot(r_new, r_new).real)
                if cost_new <= cost:
                    break
            lam *= 10.0
            if lam > 1e12:
                return theta, r, jac, it, converged
        done = cost - cost_new <= tol * cost
        theta, r, jac, cost = trial, r_new, jac_new, cost_new
        lam = max(lam / 10.0, 1e-12)
        if done:
            converged = True
            break
    return theta, r, jac, it, converged


def fit_transmissibility(
    freq_hz: np.ndarray,
    x_k: np.ndarray,
    y_k: np.ndarray,
    f0_init_hz: float,
    zeta_init: float,
    noise_x: float,
    noise_y: float,
    band_hz: tuple[float, float],
    input_gain: np.ndarray | None = None,
    delay_init_s: float = 0.0,
    fit_delay: bool = True,
) -> FitResult:
    """EIV-ML fit of the base-excited SDOF transmissibility with a sensor delay (module doc).

    x_k, y_k: DFTs of portal and door (same window, same length); noise_x, noise_y: E|noise_k|^2
    of each DFT (white noise levels); band_hz: bins used; input_gain: a known real factor per
    bin applied to the portal before H (e.g. the first-order-hold spectrum sinc^2(pi f / fs) when
    the data come from a simulator that holds its input linearly between samples);
    delay_init_s: start of the door-minus-portal delay; fit_delay=False holds it there (the
    estimator before delays were modelled, kept for comparison).
    """
    sel = (freq_hz >= band_hz[0]) & (freq_hz <= band_hz[1])
    f, x, y = freq_hz[sel], x_k[sel], y_k[sel]
    w_ref = TWO_PI * f0_init_hz
    w = TWO_PI * f
    iw = 1j * w
    sx, sy = max(noise_x, 0.0), max(noise_y, 1e-300)
    if input_gain is not None:
        gain = np.asarray(input_gain, dtype=float)[sel]
        x, sx = x * gain, sx * gain * gain
    # tau is fitted in ms so that the Hessian is well scaled beside f0 (Hz) and zeta.
    ms = 1e-3

    jac = np.empty((f.size, 5), dtype=complex)

    free = [0, 1, 2, 3, 4] if fit_delay else [0, 1, 3, 4]
    tau_fixed_ms = delay_init_s / ms

    def residual_jac(theta):
        if not fit_delay:
            theta = np.insert(theta, 2, tau_fixed_ms)
        f0, zeta, tau_ms, ta, tb = theta
        h, inv_d, dh_f0, dh_z, dd_f0, dd_z = transmissibility_terms(f, f0, zeta)
        c1, c2 = (w_ref * w_ref) * inv_d, (w_ref * iw) * inv_d
        trans = ta * c1 + tb * c2
        y_adv = y * np.exp(iw * (tau_ms * ms))
        e = y_adv - h * x - trans
        inv_var = 1.0 / (sy + (h.real**2 + h.imag**2) * sx)
        inv_sig = np.sqrt(inv_var)
        # d(e / sig) = de / sig - e dsig / sig^2, dsig = sx Re(conj(h) dh) / sig
        e_w = e * (sx * inv_var * inv_sig)
        for col, dh, dd in ((0, dh_f0, dd_f0), (1, dh_z, dd_z)):
            dsig_sig = h.real * dh.real + h.imag * dh.imag
            jac[:, col] = (trans * dd - x * dh) * inv_sig - e_w * dsig_sig
        jac[:, 2] = (iw * ms) * y_adv * inv_sig
        jac[:, 3] = -c1 * inv_sig
        jac[:, 4] = -c2 * inv_sig
        return e * inv_sig, jac[:, free].copy()

    # Linear transient coefficients for the initial (f0, zeta, tau), then the full fit.
    theta0 = np.array([f0_init_hz, zeta_init, delay_init_s / ms, 0.0, 0.0])[free]
    r0, j0 = residual_jac(theta0)
    theta0[-2:] = np.linalg.solve(
        _gram(j0[:, -2:]), -np.einsum("ki,k->i", j0[:, -2:].conj(), r0).real
    )

    def valid(theta):
        return band_hz[0] < theta[0] < band_hz[1] and 1e-4 < theta[1] < 0.9

    theta, r, jac, it, ok = _levenberg_marquardt(residual_jac, theta0, valid)
    dof = max(2 * r.size - theta.size, 1)
    cost = float(np.vdot(r, r).real)
    ratio = cost / dof / 0.5  # each real part of a unit complex normal has variance 1/2
    cov = _covariance(jac) * (cost / dof)
    h = transmissibility_terms(f, theta[0], theta[1])[0]
    regressor = h * x / np.sqrt(sy + (h.real**2 + h.imag**2) * sx)
    null = _null_draws(h, x, sx, sy)
    stat, p_value = _misfit_test(f, r, regressor, theta, theta.size, null)
    if fit_delay:
        delay = (float(theta[2] * ms), float(np.sqrt(cov[2, 2]) * ms))
    else:
        delay = (float(delay_init_s), 0.0)
    return _result("transmissibility-eiv-ml", theta, cov, f, it, ok, ratio, stat, p_value, delay)


def _blocks(f: np.ndarray, f0_hz: float, zeta: float) -> np.ndarray:
    """Block index of each bin: blocks as wide as the half-power half-width f0 zeta (>= 8
    bins), the scale on which a wrong model's misfit hangs together."""
    df = float(f[1] - f[0]) if f.size > 1 else 1.0
    width = max(8, int(round(f0_hz * zeta / df)))
    return np.arange(f.size) // width


NULL_DRAWS = 32  # parametric-bootstrap draws of the misfit statistic under the fitted model


def _misfit_test(f, r, u, theta, n_params, null) -> tuple[float, float]:
    """Does the residual still go with the input? (statistic, p value).

    Under the model the standardised residuals r_k are independent complex normal, whatever
    their level. A wrong transmissibility leaves r_k = (dH_k / H_k) u_k + noise with dH smooth
    in frequency: a local regression of r on u = H X / sigma, in blocks, explains a share of
    the residual, F = (explained / 2B) / (rest / (2n - 2B - p)) (Pintelon & Schoukens' residual
    tests). The portal's own noise sits in both r and u, which inflates F under the model by an
    amount that grows with the noise and the bins per block; so F is compared with its own
    distribution under the fitted model, `null` = (r, u) draws of the same noise levels
    (parametric bootstrap, a fixed seed): the statistic is F over the null's mean (~1 when the
    model fits) and p the normal tail of F against the null's mean and spread.
    """
    block = _blocks(f, theta[0], theta[1])
    starts = np.flatnonzero(np.diff(block, prepend=-1))  # blocks are contiguous bin ranges
    stat = float(_block_f(r[None, :], u[None, :], starts, n_params)[0])
    if not np.isfinite(stat):
        return float("nan"), float("nan")
    draws = _block_f(*null, starts, n_params)
    draws = draws[np.isfinite(draws)]
    if draws.size < 8:
        return float("nan"), float("nan")
    mean, spread = float(draws.mean()), float(draws.std(ddof=1))
    z = (stat - mean) / max(spread, 1e-12)
    return stat / mean, 0.5 * math.erfc(z / math.sqrt(2.0))


def _block_f(r, u, starts, n_params) -> np.ndarray:
    """F of each row of r, u (draws, bins): the blocks' regression of r on u, all at once."""
    ru = r * u.conj()
    cross = np.add.reduceat(ru, starts, axis=1)
    power_u = np.add.reduceat(u.real**2 + u.imag**2, starts, axis=1)
    explained = np.sum((cross.real**2 + cross.imag**2) / np.maximum(power_u, 1e-300), axis=1)
    total = np.sum(r.real**2 + r.imag**2, axis=1)
    n_blocks = starts.size
    dof_rest = 2 * r.shape[1] - 2 * n_blocks - n_params
    with np.errstate(divide="ignore", invalid="ignore"):
        f = (explained / (2 * n_blocks)) / ((total - explained) / dof_rest)
    return np.where((dof_rest > 0) & (total > explained), f, np.nan)


def _null_draws(h, x, sx, sy):
    """(r, u) draws (NULL_DRAWS, bins) as the fitted model makes them: door and portal noise
    of the measured levels on the measured input (which stands in for the true one)."""
    sig = np.sqrt(sy + (h.real**2 + h.imag**2) * sx)
    unit_x, unit_y = _unit_noise(h.size)
    nx, ny = np.sqrt(sx) * unit_x, np.sqrt(sy) * unit_y
    return (ny - h * nx) / sig, h * (x + nx) / sig


@functools.lru_cache(maxsize=8)
def _unit_noise(n_bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit complex normal draws (NULL_DRAWS, n_bins), made once per window size (fixed
    seed): every window of a stream reuses them, so the null costs two products, no RNG."""
    rng = np.random.default_rng(20261216)
    draws = rng.standard_normal((4, NULL_DRAWS, n_bins)) * math.sqrt(0.5)
    return draws[0] + 1j * draws[1], draws[2] + 1j * draws[3]


def f_sf(x: float, d1: float, d2: float) -> float:
    """P(F(d1, d2) > x) by Paulson's normal approximation of the cube root of F (d2 = inf:
    chi^2(d1) / d1, Wilson-Hilferty). Within 1 % of the exact tail at p = 0.01 and 8 % at
    p = 1e-3 for d1 >= 8, erring high (conservative) further out (test/test_modal.py checks
    it against scipy); it keeps scipy out of the import path of every `busdoor analyze`."""
    if not x > 0:
        return 1.0
    a, b = 2.0 / (9.0 * d1), 2.0 / (9.0 * d2)
    cube = x ** (1.0 / 3.0)
    z = ((1.0 - b) * cube - (1.0 - a)) / math.sqrt(a + b * cube * cube)
    return 0.5 * math.erfc(z / math.sqrt(2.0))


def _whittle_test(f, ratio, f0_hz, zeta) -> tuple[float, float]:
    """Periodogram over fitted spectrum, I_k / S_k, is Exp(1) under the model: block means
    m (mean - 1)^2 summed over blocks ~ chi^2(B). (statistic / B, p value)."""
    block = _blocks(f, f0_hz, zeta)
    n_blocks = int(block[-1]) + 1
    counts = np.bincount(block, minlength=n_blocks)
    means = np.bincount(block, ratio, n_blocks) / np.maximum(counts, 1)
    stat = float(np.sum(counts * (means - 1.0) ** 2))
    return stat / n_blocks, f_sf(stat / n_blocks, n_blocks, math.inf)


def fit_whittle(
    freq_hz: np.ndarray,
    periodogram: np.ndarray,
    f0_init_hz: float,
    zeta_init: float,
    noise_y: float,
    band_hz: tuple[float, float],
) -> FitResult:
    """Whittle ML fit of S = |H|^2 exp(b0 + b1 ln(f/f_c)) + noise to I_k = |Y_k|^2 (module doc)."""
    sel = (freq_hz >= band_hz[0]) & (freq_hz <= band_hz[1])
    f, per = freq_hz[sel], periodogram[sel]
    u = np.log(f / f0_init_hz)
    noise = max(noise_y, 0.0)

    def model(theta):
        f0, zeta, b0, b1 = theta
        h, _, dh_f0, dh_z, _, _ = transmissibility_terms(f, f0, zeta)
        h2 = h.real**2 + h.imag**2
        colour = np.exp(b0 + b1 * u)
        s = h2 * colour + noise
        ds = np.stack(
            [
                2 * (h.real * dh_f0.real + h.imag * dh_f0.imag) * colour,
                2 * (h.real * dh_z.real + h.imag * dh_z.imag) * colour,
                h2 * colour,
                h2 * colour * u,
            ],
            axis=1,
        )
        return s, ds

    h0 = transmissibility_terms(f, f0_init_hz, zeta_init)[0]
    h2 = h0.real**2 + h0.imag**2
    b0 = float(np.log(max(np.mean(np.maximum(per - noise, 0.0) / h2), 1e-300)))
    theta0 = np.array([f0_init_hz, zeta_init, b0, 0.0])

    def valid(theta):
        return band_hz[0] < theta[0] < band_hz[1] and 1e-4 < theta[1] < 0.9

    def whittle(theta):
        s, _ = model(theta)
        return float(np.sum(np.log(s) + per / s))

    theta, it, ok = _scoring(model, per, theta0, valid, whittle)
    s, ds = model(theta)
    jac = ds / s[:, None]
    cov = _covariance(jac)
    ratio = float(np.mean(per / s))
    stat, p_value = _whittle_test(f, per / s, theta[0], theta[1])
    return _result("whittle-ml", theta, cov, f, it, ok, ratio, stat, p_value)


def _result(
    method, theta, cov, f, iterations, converged, ratio, gof_stat, gof_p, delay=(None, None)
) -> FitResult:
    """f0 and zeta are the first two parameters; their standard errors from `cov`."""
    return FitResult(
        method,
        float(theta[0]),
        float(theta[1]),
        float(np.sqrt(cov[0, 0])),
        float(np.sqrt(cov[1, 1])),
        (float(f[0]), float(f[-1])),
        int(f.size),
        iterations,
        converged,
        float(ratio),
        gof_stat,
        gof_p,
        *delay,
    )


def _scoring(model, per, theta, valid, objective, max_iter=60, tol=1e-10):
    """Fisher scoring with Levenberg damping on the Whittle objective."""
    value, lam, it = objective(theta), 1e-3, 0
    for it in range(1, max_iter + 1):
        s, ds = model(theta)
        g = ds / s[:, None]
        fisher = _gram(g)
        score = np.einsum("ki,k->i", g, per / s - 1.0)
        diag = np.diag(fisher).copy()
        diag[diag == 0] = 1.0
        while True:
            try:
                step = np.linalg.solve(fisher + lam * np.diag(diag), score)
            except np.linalg.LinAlgError:
                step = None
            trial = theta + step if step is not None else theta
            if step is not None and valid(trial):
                new = objective(trial)
                if new <= value:
                    break
            lam *= 10.0
            if lam > 1e12:
                return theta, it, False
        done = value - new <= tol * abs(value)
        theta, value, lam = trial, new, max(lam / 10.0, 1e-12)
        if done:
            return theta, it, True
    return theta, it, False


def _covariance(jac: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.inv(_gram(jac))
    except np.linalg.LinAlgError:
        return np.full((jac.shape[1], jac.shape[1]), np.inf)
