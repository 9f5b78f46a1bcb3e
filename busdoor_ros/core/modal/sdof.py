"""The base-excited SDOF door leaf in the frequency domain, with parameter derivatives.

Leaf displacement z relative to the portal: m z'' + c z' + k z = -m a_b. The measured leaf
acceleration a = a_b + z'' relates to the portal acceleration a_b by the transmissibility

    H(w) = (w0^2 + 2 i zeta w0 w) / (w0^2 - w^2 + 2 i zeta w0 w),

with w0 = 2 pi f0 = sqrt(k/m), zeta = c / (2 sqrt(k m)).
H(0) = 1 and |H(w0)| = sqrt(1 + 4 zeta^2) / (2 zeta).
"""

from __future__ import annotations

import numpy as np

TWO_PI = 2.0 * np.pi


def transmissibility(freq_hz: np.ndarray, f0_hz: float, zeta: float) -> np.ndarray:
    """H(f): absolute leaf acceleration over portal acceleration (complex)."""
    w, w0 = TWO_PI * np.asarray(freq_hz, dtype=float), TWO_PI * f0_hz
    damp = 2j * zeta * w0 * w
    return (w0 * w0 + damp) / (w0 * w0 - w * w + damp)


def transmissibility_terms(freq_hz: np.ndarray, f0_hz: float, zeta: float):
    """(H, 1/D, dH/df0, dH/dzeta, dD/df0 / D, dD/dzeta / D) where D is the denominator."""
    w, w0 = TWO_PI * np.asarray(freq_hz, dtype=float), TWO_PI * f0_hz
    damp = 2j * zeta * w0 * w
    num = w0 * w0 + damp
    inv_d = 1.0 / (w0 * w0 - w * w + damp)
    h = num * inv_d
    # num and D have the same derivative in w0 and in zeta.
    d_w0 = (2.0 * w0 + 2j * zeta * w) * TWO_PI  # per Hz of f0
    d_zeta = 2j * w0 * w
    dh_f0 = (d_w0 - h * d_w0) * inv_d
    dh_zeta = (d_zeta - h * d_zeta) * inv_d
    return h, inv_d, dh_f0, dh_zeta, d_w0 * inv_d, d_zeta * inv_d


def peak_gain(zeta: float) -> float:
    """|H| at f0."""
    return float(np.sqrt(1.0 + 4.0 * zeta * zeta) / (2.0 * zeta))
