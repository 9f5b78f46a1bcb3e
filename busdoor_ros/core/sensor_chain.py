"""The accelerometer chain: clean m/s^2 -> g with white noise and quantisation, a sensor's
delay, its saturation. Plain functions over arrays, below both the simulator (core.sim), which
makes readings with them, and the gap's measurement effects (core.effects.measurement), which
fit and undo them."""

from __future__ import annotations

import numpy as np

from busdoor_ros.core.recording import G_MS2


def measure_g(clean_ms2: np.ndarray, noise_g, quantum_g: float, rng) -> np.ndarray:
    """Reading in g: clean / g0 + N(0, noise_g^2), rounded to multiples of quantum_g (0 = none).
    noise_g: one level, or one per axis (x, y, z)."""
    out = np.asarray(clean_ms2, dtype=np.float64) / G_MS2
    if np.any(np.asarray(noise_g) > 0):
        out = out + noise_g * rng.standard_normal(out.shape)
    if quantum_g > 0:
        out = np.round(out / quantum_g) * quantum_g
    return out


def delay(signal: np.ndarray, delay_s: float, fs_hz: float, axis: int = 0) -> np.ndarray:
    """`signal` as a sensor that lags by delay_s (> 0; < 0 leads) reads it: x(t - delay_s).

    Band-limited fractional delay (a phase ramp exp(-i w delay_s) on the zero-padded FFT), so a
    sub-sample delay is exact for content below Nyquist; the padding keeps the record's ends
    from wrapping into each other. The first |delay_s| of the output is what the sensor read
    before the record began: callers simulate a pre-roll and cut it.
    """
    x = np.asarray(signal, dtype=np.float64)
    if delay_s == 0:
        return x.copy()
    n = x.shape[axis]
    pad = int(np.ceil(abs(delay_s) * fs_hz)) + 16
    n_fft = 1 << int(np.ceil(np.log2(n + 2 * pad)))
    spectrum = np.fft.rfft(x, n_fft, axis=axis)
    phase = np.exp(-2j * np.pi * np.fft.rfftfreq(n_fft, 1.0 / fs_hz) * delay_s)
    shape = [1] * x.ndim
    shape[axis] = phase.size
    out = np.fft.irfft(spectrum * phase.reshape(shape), n_fft, axis=axis)
    return np.take(out, np.arange(n), axis=axis)


def clip_g(values_g: np.ndarray, full_scale_g: float) -> np.ndarray:
    """A saturating sensor: readings pinned at +-full_scale_g (flat tops)."""
    return np.clip(np.asarray(values_g, dtype=np.float64), -full_scale_g, full_scale_g)
