"""From a Recording to the signals the gap fit needs: door motion relative to the portal.

z'' = a_leaf - a_portal (y axes) is integrated twice in the frequency domain (exact 1/(i w), no
trapezoid gain error, which would bias f0 by ~0.5 %) under a zero-phase high-pass H that removes
the band where double-integrated sensor noise beats the motion (below fit_lo_hz). The same H is
applied to every fit signal, so they obey the same linear equation of motion as the raw ones:
a_f = H a_leaf, z_f = H z, z'_f = H z'. The record is mirrored before the FFT (no wrap jump).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.fft import irfft, next_fast_len, rfft
from scipy.signal import butter, sosfiltfilt

from busdoor_ros.core.errors import RecordingError
from busdoor_ros.core.recording import Recording

PORTAL = "portal"


@dataclass
class GapData:
    """y-axis signals of one recording in m/s^2, m/s, m; time from 0 s."""

    fs_hz: float
    t_s: np.ndarray
    portal_ms2: np.ndarray  # raw portal y, mean removed (drives the simulations)
    accel_ms2: dict[str, np.ndarray]  # raw door y, mean removed
    a_f: dict[str, np.ndarray]  # H applied: fit target
    z_f: dict[str, np.ndarray]
    zd_f: dict[str, np.ndarray]
    doors: tuple[str, ...]
    f_lo_hz: float
    other_axes: dict[str, np.ndarray]  # "<door>_<x|z>" -> door minus portal axis, H applied
    other_ref: dict[str, np.ndarray]  # "<door>_<x|z>" -> door axis, H applied

    @property
    def n_samples(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.fs_hz

    def fit_band(self, x: np.ndarray) -> np.ndarray:
        """H applied to a full-length signal (the fit's high-pass)."""
        return _spectral(x, self.fs_hz, self.f_lo_hz, 0)


def highpass(x: np.ndarray, fs_hz: float, f_lo_hz: float) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth high-pass (4th order in magnitude)."""
    return sosfiltfilt(_highpass_sos(float(f_lo_hz), float(fs_hz)), x, padtype="even")


@functools.lru_cache(maxsize=16)
def _highpass_sos(f_lo_hz: float, fs_hz: float) -> np.ndarray:
    return butter(2, f_lo_hz, "highpass", fs=fs_hz, output="sos")


def _spectral(x: np.ndarray, fs_hz: float, f_lo_hz: float, n_int: int) -> np.ndarray:
    """H x integrated n_int times, H = (1 + (f_lo/f)^4)^-3 (a zero-phase 6th-order high-pass).

    The record is extended by its mirror image at both ends (>= 4 s, so H's memory never reaches
    the wrap of the FFT) to a fast FFT length: the same as filtering the record's symmetric
    periodic extension, at a fraction of the cost of a prime-length FFT."""
    n = x.shape[0]
    pad = min(n - 1, int(4 * fs_hz))
    length = next_fast_len(n + 2 * pad, real=True)
    left = min(n - 1, pad + (length - n - 2 * pad) // 2)
    right = length - n - left
    if right > n - 1:  # very short records: plain mirror, as long as needed
        left, right, length = n, n, 3 * n
    padded = np.pad(x, (left, right), mode="symmetric")
    spec = rfft(padded)
    f_hz = np.fft.rfftfreq(length, 1.0 / fs_hz)
    gain = np.zeros_like(f_hz)
    nz = f_hz > 0
    gain[nz] = (1.0 + (f_lo_hz / f_hz[nz]) ** 4) ** -3
    if n_int:
        gain = gain.astype(complex)
        gain[nz] /= (2j * np.pi * f_hz[nz]) ** n_int
    return irfft(spec * gain, length)[left:left + n]


def prepare(rec: Recording, f_lo_hz: float = 3.0, other_axes: bool = True) -> GapData:
    """The fit signals of `rec`; other_axes=False skips the x/z axes (a fit needs only y)."""
    where = rec.source or "recording"
    if PORTAL not in rec.sensors:
        raise RecordingError(f"{where}: no 'portal' sensor; the gap needs the base motion")
    doors = tuple(s for s in rec.sensors if s != PORTAL)
    if not doors:
        raise RecordingError(f"{where}: no door sensor besides 'portal'")
    if len(doors) > 2:
        raise RecordingError(f"{where}: at most two door leaves, got {list(doors)}")
    fs = rec.fs_hz
    if rec.n_samples < int(15 * fs):
        raise RecordingError(f"{where}: {rec.duration_s:.3g} s is too short, need >= 15 s")
    t = np.arange(rec.n_samples) / fs
    portal = rec.axis_ms2(PORTAL, "y")
    portal = portal - portal.mean()
    hp = lambda x: highpass(x, fs, 0.5)  # noqa: E731
    accel, a_f, z_f, zd_f, other, other_ref = {}, {}, {}, {}, {}, {}
    for door in doors:
        a = rec.axis_ms2(door, "y")
        a = a - a.mean()
        accel[door] = a
        a_f[door] = _spectral(a, fs, f_lo_hz, 0)
        zd_f[door] = _spectral(a - portal, fs, f_lo_hz, 1)
        z_f[door] = _spectral(a - portal, fs, f_lo_hz, 2)
        for i, axis in ((0, "x"), (2, "z")) if other_axes else ():
            d = rec.accel_ms2(door)[:, i]
            p = rec.accel_ms2(PORTAL)[:, i]
            other[f"{door}_{axis}"] = hp(d - p)
            other_ref[f"{door}_{axis}"] = hp(d)
    return GapData(fs, t, portal, accel, a_f, z_f, zd_f, doors, f_lo_hz, other, other_ref)
