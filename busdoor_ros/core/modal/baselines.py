"""Peer estimators for comparison: the thesis' app. A method and Welch + half-power bandwidth.

Both take the door's y acceleration alone and return (f0_hz, zeta). The half-power damping is
zeta = (f2 - f1) / (2 f0) at the -3 dB points, which a spectrum of resolution df cannot resolve
below zeta ~ df / f0.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from busdoor_ros.core.dsp import half_power_band, welch_segments, welch_spectrum


def half_power_zeta(freq_hz: np.ndarray, power: np.ndarray, i_peak: int) -> float:
    """(f2 - f1) / (2 f_peak) from the -3 dB crossings of `power`."""
    f1, f2 = half_power_band(freq_hz, power, i_peak)
    return (f2 - f1) / (2.0 * float(freq_hz[i_peak]))


def thesis_app_a(
    door_y: np.ndarray, fs_hz: float, band_hz: tuple[float, float] = (5.0, 20.0)
) -> tuple[float, float]:
    """The thesis' app. A: |FFT| single-sided amplitude, lfilter(butter(4, 0.1)) OVER THE
    SPECTRUM (a causal filter along frequency: it smooths and shifts the peak upward), arg-max
    in band; half-power width of the filtered amplitude (power = amplitude^2) for zeta.

    The thesis takes the global arg-max; here it is restricted to band_hz so that the body
    mode at ~1.7 Hz is not picked (the thesis' own plots show the door peak is the largest).
    """
    x = np.asarray(door_y, dtype=float)
    n = x.size
    p1 = np.abs(np.fft.fft(x) / n)[: n // 2 + 1]
    p1[1:] *= 2.0
    b, a = signal.butter(4, 0.1, btype="low", analog=False)
    smooth = signal.lfilter(b, a, p1)
    freq_hz = np.arange(smooth.size) * fs_hz / n
    sel = np.flatnonzero((freq_hz >= band_hz[0]) & (freq_hz <= band_hz[1]))
    i = sel[int(np.argmax(smooth[sel]))]
    return float(freq_hz[i]), half_power_zeta(freq_hz, smooth**2, i)


def welch_half_power(
    door_y: np.ndarray,
    fs_hz: float,
    band_hz: tuple[float, float] = (5.0, 20.0),
    segment_s: float = 8.0,
) -> tuple[float, float]:
    """scipy-style Welch PSD (Hann, 50 % overlap), arg-max in band, half-power zeta."""
    spec = welch_spectrum(welch_segments(door_y, fs_hz, segment_s))
    sel = np.flatnonzero((spec.freq_hz >= band_hz[0]) & (spec.freq_hz <= band_hz[1]))
    i = sel[int(np.argmax(spec.psd[sel]))]
    return float(spec.freq_hz[i]), half_power_zeta(spec.freq_hz, spec.psd, i)
