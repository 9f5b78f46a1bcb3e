"""Accelerometer model: clean m/s^2 -> g, plus white noise and quantisation."""

from __future__ import annotations

import numpy as np

from busdoor_ros.core.recording import G_MS2


def measure_g(clean_ms2: np.ndarray, noise_g: float, quantum_g: float, rng) -> np.ndarray:
    """Reading in g: clean / g0 + N(0, noise_g^2), rounded to multiples of quantum_g (0 = none)."""
    out = np.asarray(clean_ms2, dtype=np.float64) / G_MS2
    if noise_g > 0:
        out = out + noise_g * rng.standard_normal(out.shape)
    if quantum_g > 0:
        out = np.round(out / quantum_g) * quantum_g
    return out
