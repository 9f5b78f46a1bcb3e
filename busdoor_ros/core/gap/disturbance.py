"""What no model of the measured input can predict: the disturbance part of the noise floor.

The residual analysis of system identification (Ljung, ch. 16; MATLAB `resid`): a residual
that the past input predicts is a model error, one uncorrelated with it is a disturbance. A
door is also pushed by forces nobody measures (wind, passengers, the latch) and read by sensors
with their own coloured, filtered, quantised noise; both leave a residual that no model driven
by the portal can remove, so both belong to the floor, not to the gap.

How, per door, on the baseline's equation error in the fit band (what the door's own law
leaves: eps = a + (c/m) z' + (k/m) z, measured states; an unmeasured force F enters it as F / m
directly, an unmodelled force term f(z, z', t) as -f / m, a sensor error as itself):
1. A flexible model of eps: static functions of the measured states (z, z', the door y, powers
   odd and even, friction-like saturations, hinges at quantiles of |z| and of the door y, the
   states scaled by time and by late-time steps, the other leaf's states, the door's and the
   portal's x / z readings, the door y's derivative). Measured states carry the response to the
   unmeasured force, so a least-squares fit would take part of it; the fit is by instrumental
   variables instead (Soederstroem & Stoica, ch. 8): the instruments are the same functions of
   the baseline's simulated states, driven by the measured portal alone, which no unmeasured
   force and no sensor noise reaches. Ridge-regularised, cross-validated over FOLDS contiguous
   blocks (each block predicted by a fit on the others).
2. What is left, passed through the door's own dynamics s^2 / (s^2 + (c/m) s + k/m), is the
   output residual that no model of the input predicts (for a linear door this is exactly the
   output-error residual: measured door y less the simulated one).
3. Deterministic lines (a tone the portal does not see) are model content, not disturbance:
   the strongest narrow lines (LINE_RATIO above the median spectrum within +-LINE_HALF_HZ,
   which a resonance through the door's damping is not) are fitted as sinusoids and removed.
floor.py turns that into the disturbance's PSD.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.ndimage
import scipy.signal

from busdoor_ros.core.gap.prepare import GapData, _spectral, highpass

WARM_S = 2.0
FOLDS = 8
GUARD_S = 0.5  # left out of the training rows on each side of a predicted block
RIDGE_REL = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)  # of the mean diagonal of the standardised Gram
HINGE_QUANTILES = (0.5, 0.7, 0.8, 0.9, 0.95, 0.98, 0.995)
CLIP_QUANTILES = (0.3, 0.5, 0.7, 0.85, 0.95, 0.99)
STEP_AT = tuple(np.arange(1, 8) / 8)  # of the record: a stiffness that changes once
LINE_SEGMENT_S = 8.0
LINE_HALF_HZ = 1.5
LINE_RATIO = 25.0
MAX_LINES = 4
LINE_BINS = 3  # a line's power falls by LINE_RATIO this many Welch bins away (Hann: 2)
BAND_LO_HZ = 0.5


@dataclass(frozen=True)
class Unpredictable:
    """Per door the residual's part that no model of the input predicts, and what was not."""

    residual: np.ndarray  # door y (m/s^2) over the whole record, zeros over the first WARM_S
    equation_residual: np.ndarray  # the same as the door's law leaves it (m/s^2, fit band)
    predictable_share: float  # of the output residual's energy, cross-validated (model error)
    line_share: float  # of the output residual's energy, in deterministic lines (model error)
    lines_hz: tuple[float, ...]


def unpredictable(data: GapData, measured: dict, simulated: dict, b_z: dict, b_zd: dict,
                  axes: dict[str, dict[str, np.ndarray]]) -> dict[str, Unpredictable]:
    """Per door. measured / simulated: door -> (z, z', door y) full band (measured: the
    model's below the fit band, gap.fits.nonlinear_states); b_z, b_zd: the baseline's
    k/m, c/m; axes: per door its own and the portal's x / z readings (m/s^2)."""
    fs, n, doors = data.fs_hz, data.n_samples, data.doors
    start = min(n - 1, int(round(WARM_S * fs)))
    out = {}
    for d in doors:
        r = highpass(measured[d][2] - simulated[d][2], fs, BAND_LO_HZ)
        r[:start] = 0.0
        sensor = _sensor_features(simulated[d][2], axes[d], fs)
        force = {k: _force_features(d, doors, states, n)
                 for k, states in (("measured", measured), ("simulated", simulated))}
        best = min((*_equation_error_models(data, d, force, sensor, b_z[d], b_zd[d], start),
                    _output_error_model(r, [*force["simulated"][0], *force["simulated"][1],
                                            *sensor], b_z[d], b_zd[d], fs, start)),
                   key=lambda m: float(np.sum(m[0] ** 2)))
        e, e_all, lines = best
        energy = float(np.sum(r ** 2)) or 1e-300
        out[d] = Unpredictable(
            e, _law_applied(data, e, b_z[d], b_zd[d]),
            max(0.0, 1.0 - float(np.sum(e_all ** 2)) / energy),
            max(0.0, float(np.sum(e_all ** 2) - np.sum(e ** 2))) / energy, lines)
    return out


def _equation_error_models(data, door, force, sensor, b_z, b_zd, start):
    """The door's equation error fitted two ways, each what it leaves as the door's y shows it
    (without lines, with them, the lines' frequencies): by instrumental variables (module
    doc), and by least squares on the measured states' nonlinear terms made orthogonal to
    their linear ones: under a linear door every signal is Gaussian, and a function of a
    Gaussian state orthogonal to its linear span is uncorrelated with anything linear in it,
    the unmeasured force's equation noise too (Wiener's orthogonal series), while a strong
    nonlinearity (stops the door hits hard) moves the measured states far from the linear
    model's, where instruments made of the latter are weak."""
    fs, n = data.fs_hz, data.n_samples
    eps = data.a_f[door] + b_zd * data.zd_f[door] + b_z * data.z_f[door]
    eps_lines, lines = remove_lines(eps, fs, start)
    x, z = (_equation_error_columns(data, [*force[k][0], *force[k][1]], sensor, b_z, b_zd)
            for k in ("measured", "simulated"))
    lin = _equation_error_columns(data, force["measured"][0], [], b_z, b_zd)[start:]
    nonlinear = _equation_error_columns(data, force["measured"][1], [], b_z, b_zd)[start:]
    nonlinear -= lin @ np.linalg.lstsq(lin, nonlinear, rcond=None)[0]
    out = []
    for fit in (_cross_validated(x[start:], z[start:], eps_lines[start:], fs),
                _cross_validated(nonlinear, nonlinear, eps_lines[start:], fs)):
        full = np.zeros(n)
        full[start:] = fit
        out.append((*(_output(u, b_z, b_zd, fs, start) for u in (eps_lines - full, eps - full)),
                    lines))
    return out


def _output_error_model(r, features, b_z, b_zd, fs_hz, start):
    """The output residual regressed on the simulated features, each as it is and through the
    door's resonance (a force error f moves the door y by exactly that span); where the
    measured states mislead the equation error (a saturating sensor integrated)."""
    x = np.column_stack(features)
    x = np.column_stack([x, *_resonated(x, b_z, b_zd, fs_hz)])
    r_lines, lines = remove_lines(r, fs_hz, start)
    fit = np.zeros(r.size)
    fit[start:] = _cross_validated(x[start:], x[start:], r_lines[start:], fs_hz)
    return r_lines - fit, r - fit, lines


def _resonated(x: np.ndarray, b_z: float, b_zd: float, fs_hz: float) -> list[np.ndarray]:
    """x through w^2 / D(s) and w s / D(s), D = s^2 + (c/m) s + k/m, standardised."""
    w = float(np.sqrt(max(b_z, 1e-6)))
    out = []
    for num in ([w * w], [w, 0.0]):
        b, a = scipy.signal.bilinear(num, [1.0, b_zd, b_z], fs=fs_hz)
        y = scipy.signal.lfilter(b, a, x, axis=0)
        sd = np.std(y, axis=0)
        out.append(y / np.where(sd > 0, sd, 1.0))
    return out


def _law_applied(data: GapData, y: np.ndarray, b_z: float, b_zd: float) -> np.ndarray:
    """y + (c/m) int y + (k/m) int int y in the fit band: what the door's law leaves of a
    door y content (the inverse of _output)."""
    fs, f_lo = data.fs_hz, data.f_lo_hz
    return np.real(_spectral(y, fs, f_lo, 0) + b_zd * _spectral(y, fs, f_lo, 1)
                   + b_z * _spectral(y, fs, f_lo, 2))


def _output(u: np.ndarray, b_z: float, b_zd: float, fs_hz: float, start: int) -> np.ndarray:
    """An equation error as the door's y shows it: through s^2 / (s^2 + (c/m) s + k/m)."""
    b, a = scipy.signal.bilinear([1.0, 0.0, 0.0], [1.0, b_zd, b_z], fs=fs_hz)
    e = highpass(scipy.signal.lfilter(b, a, u), fs_hz, BAND_LO_HZ)
    e[:start] = 0.0
    return e


def _force_features(door, doors, states, n) -> tuple[list, list]:
    """Functions of the states that the door's law could hold: (linear in the states, the
    rest)."""
    z, v = (_unit(s) for s in states[door][:2])
    t_rel = np.arange(n) / n
    linear = [z, v, t_rel * z, t_rel * v, *((t_rel >= at) * z for at in STEP_AT)]
    for other in doors:
        if other != door:
            linear += [_unit(s) for s in states[other][:2]]
    nonlinear = [z * z, z ** 3, z * np.abs(z), v * np.abs(v), v ** 3, z * v * v, z * z * v,
                 np.tanh(v / 0.3), np.tanh(v / 0.05)]
    for q in np.quantile(np.abs(z), HINGE_QUANTILES):
        nonlinear.append(np.maximum(np.abs(z) - q, 0.0) * np.sign(z))
    return linear, nonlinear


def _sensor_features(predicted: np.ndarray, axes: dict, fs_hz: float) -> list[np.ndarray]:
    """Errors of the reading itself (gain, lag, saturation, cross-axis): functions of the
    motion the sensor sees, the simulated one (a clipped reading no longer shows how far
    past the rail the door went; the reading's error does not move the door), and of the
    other axes as read."""
    a = _unit(predicted)
    sensor = [a, _unit(np.gradient(a))]
    for q in np.quantile(np.abs(a), CLIP_QUANTILES):
        sensor.append(np.maximum(np.abs(a) - q, 0.0) * np.sign(a))
    sensor += [_unit(highpass(x - x.mean(), fs_hz, BAND_LO_HZ)) for x in axes.values()
               if np.ptp(x) > 0]
    return sensor


def _equation_error_columns(data: GapData, force: list, sensor: list, b_z: float,
                            b_zd: float) -> np.ndarray:
    """The features as the equation error holds them, in the fit band, standardised: a force
    term as it is; an error d of the reading as d + (c/m) int d + (k/m) int int d (the door's
    law applied to the reading, integrated as prepare integrates the door's motion)."""
    cols = [data.fit_band(c) for c in force]
    cols += [_law_applied(data, c, b_z, b_zd) for c in sensor]
    return np.column_stack([_unit(c) for c in cols])


def _unit(x: np.ndarray) -> np.ndarray:
    sd = float(np.std(x))
    return (x - float(np.mean(x))) / sd if sd > 0 and np.isfinite(sd) else np.zeros_like(x)


def _cross_validated(x: np.ndarray, z: np.ndarray, r: np.ndarray, fs_hz: float) -> np.ndarray:
    """Ridge-regularised instrumental-variable prediction of r on x (instruments z), each of
    FOLDS contiguous blocks predicted by a fit on the rest (GUARD_S away); the ridge chosen by
    that cross-validated error."""
    n = r.size
    x = np.column_stack([x, np.ones(n)])
    z = np.column_stack([z, np.ones(n)])
    guard = int(round(GUARD_S * fs_hz))
    edges = np.linspace(0, n, FOLDS + 1).astype(int)
    gram, xr = z.T @ x, z.T @ r
    scale = float(np.mean(np.abs(np.diag(gram)))) or 1.0
    best, best_err = np.zeros(n), float(np.sum(r ** 2))  # no fit: nothing predictable
    for rel in RIDGE_REL:
        pred = np.zeros(n)
        for i0, i1 in zip(edges[:-1], edges[1:], strict=True):
            lo, hi = max(0, i0 - guard), min(n, i1 + guard)
            g = gram - z[lo:hi].T @ x[lo:hi]
            b = xr - z[lo:hi].T @ r[lo:hi]
            theta = np.linalg.solve(g + rel * scale * np.eye(g.shape[0]), b)
            pred[i0:i1] = x[i0:i1] @ theta
        err = float(np.sum((r - pred) ** 2))
        if err < best_err:
            best, best_err = pred, err
    return best


def remove_lines(e: np.ndarray, fs_hz: float, start: int = 0) -> tuple[np.ndarray, tuple]:
    """e without its strongest narrow spectral lines (least-squares sinusoids at each line's
    refined frequency), and the lines' frequencies."""
    out, lines = e.copy(), []
    seg = e[start:]
    nper = min(seg.size, int(LINE_SEGMENT_S * fs_hz))
    if nper < 64:
        return out, ()
    t = np.arange(e.size) / fs_hz
    for _ in range(MAX_LINES):
        f_hz, p = scipy.signal.welch(out[start:], fs=fs_hz, nperseg=nper)
        df = f_hz[1] - f_hz[0]
        half = max(2, int(round(LINE_HALF_HZ / df)))
        local = scipy.ndimage.median_filter(p, 2 * half + 1, mode="nearest")
        ratio = np.where((f_hz >= 1.0) & (f_hz <= 0.45 * fs_hz), p / (local + 1e-300), 0.0)
        k = int(np.argmax(ratio))
        side = p[[max(0, k - LINE_BINS), min(p.size - 1, k + LINE_BINS)]]
        if ratio[k] < LINE_RATIO or np.max(side) > p[k] / LINE_RATIO:
            break  # none, or a resonance (its width is the door's damping, not the window's)
        freq = _refine(out[start:], t[start:], f_hz[k], df)
        basis = np.column_stack([np.sin(2 * np.pi * freq * t), np.cos(2 * np.pi * freq * t)])
        coef = np.linalg.lstsq(basis[start:], out[start:], rcond=None)[0]
        out[start:] -= basis[start:] @ coef
        lines.append(float(freq))
    return out, tuple(lines)


def _refine(x: np.ndarray, t: np.ndarray, f_hz: float, df: float) -> float:
    """The frequency near f_hz (+- one Welch bin) of the largest Fourier amplitude of x."""
    grid = f_hz + np.linspace(-df, df, 81)
    amp = [abs(np.dot(x, np.exp(-2j * np.pi * f * t))) for f in grid]
    return float(grid[int(np.argmax(amp))])
