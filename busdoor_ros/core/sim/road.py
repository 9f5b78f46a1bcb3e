"""ISO 8608 road roughness seen at the wheel as a random vertical displacement in time.

Displacement PSD over spatial frequency n (cycles/m): G_d(n) = G_d(n0) (n / n0)^-2, n0 = 0.1
cycles/m, G_d(n0) the geometric mean of the class (ISO 8608:2016, table 2). Driven at speed v
the temporal frequency is f = v n and the one-sided temporal PSD is G_d(f / v) / v (m^2/Hz).
"""

from __future__ import annotations

import numpy as np

from busdoor_ros.core.errors import ParameterError

N0_CYCLES_PER_M = 0.1
# G_d(n0) in m^3, geometric mean of each class: 16e-6 (A) times 4 per class.
ROAD_CLASSES = {c: 16e-6 * 4.0**i for i, c in enumerate("ABCDEFGH")}


def road_psd_m2_per_hz(freq_hz: np.ndarray, road_class: str, speed_m_s: float) -> np.ndarray:
    """One-sided temporal displacement PSD of the road profile at the wheel (0 at f = 0)."""
    g0 = class_roughness_m3(road_class)
    if not speed_m_s > 0:
        raise ParameterError(f"speed must be > 0, got {speed_m_s} m/s")
    f = np.asarray(freq_hz, dtype=np.float64)
    n = f / speed_m_s
    with np.errstate(divide="ignore"):
        psd = np.where(n > 0, g0 * (n / N0_CYCLES_PER_M) ** -2.0 / speed_m_s, 0.0)
    return psd


def class_roughness_m3(road_class: str) -> float:
    try:
        return ROAD_CLASSES[road_class.upper()]
    except (KeyError, AttributeError):
        raise ParameterError(
            f"road_class must be one of ISO 8608 {''.join(ROAD_CLASSES)}, got {road_class!r}"
        ) from None


def gaussian_spectrum(psd: np.ndarray, n: int, fs_hz: float, rng: np.random.Generator):
    """rfft coefficients of a real Gaussian process of n samples with one-sided PSD `psd`.

    np.fft.irfft(X, n) then has variance sum(psd) * fs / n, i.e. the integral of the PSD.
    """
    sigma = np.sqrt(np.asarray(psd) * fs_hz * n / 2.0)
    coeffs = sigma * (rng.standard_normal(sigma.size) + 1j * rng.standard_normal(sigma.size))
    coeffs /= np.sqrt(2.0)
    coeffs[0] = 0.0
    if n % 2 == 0:  # the Nyquist bin of a real signal is real
        coeffs[-1] = coeffs[-1].real * np.sqrt(2.0)
    return coeffs
