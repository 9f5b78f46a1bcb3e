"""Streaming signal processing: SOS Butterworth with carried state, ring buffers, spectra.

Pure numpy (the filters are core.iir's, not scipy.signal's, whose import alone took seconds).
Every filter keeps its state between calls, so a stream filtered sample by sample, in chunks of
any size, or all at once gives the same output (to rounding, ~1e-14).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.iir import SosFilter, butter_sos


class StreamingSOS:
    """A Butterworth filter in second-order sections whose state carries across calls.

    kind: 'highpass' | 'lowpass' | 'bandpass'; corner_hz a float (or a (low, high) pair for
    'bandpass'); order of the analogue prototype. The state starts at rest (zero), the same as
    scipy.signal.sosfilt without zi, so batch and streaming outputs agree exactly.
    """

    def __init__(self, kind: str, corner_hz, fs_hz: float, order: int = 4) -> None:
        nyquist_hz = fs_hz / 2.0
        corners = np.atleast_1d(np.asarray(corner_hz, dtype=float))
        if kind not in ("highpass", "lowpass", "bandpass"):
            raise ParameterError(f"filter kind must be highpass, lowpass or bandpass, got {kind!r}")
        if kind == "bandpass" and (corners.size != 2 or corners[0] >= corners[1]):
            raise ParameterError(f"bandpass needs corners (low, high), got {corner_hz!r}")
        if np.any(corners <= 0) or np.any(corners >= nyquist_hz):
            raise ParameterError(
                f"{kind} corner(s) {corners.tolist()} Hz must lie in (0, {nyquist_hz:g}) Hz"
            )
        if not 1 <= int(order) <= 12:
            raise ParameterError(f"filter order must be 1..12, got {order}")
        self.kind, self.fs_hz, self.order = kind, float(fs_hz), int(order)
        wn = corners if kind == "bandpass" else corners[0]
        self.sos = butter_sos(int(order), wn, kind, fs_hz)  # as scipy.signal.butter(..., 'sos')
        self._filter = SosFilter(self.sos)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.size == 0:
            return x.copy()
        return self._filter(x)

    def reset(self) -> None:
        self._filter.zi = np.zeros_like(self._filter.zi)

    def settle(self, x0: float) -> None:
        """Start in the steady state of a constant input x0 (no start-up transient)."""
        self._filter.zi = self._filter.steady_state(float(x0))


class StreamingDecimator:
    """Anti-alias low-pass (Butterworth, corner 0.8 x the new Nyquist) then keep every q-th."""

    def __init__(self, factor: int, fs_hz: float, order: int = 8) -> None:
        if int(factor) < 1:
            raise ParameterError(f"decimation factor must be >= 1, got {factor}")
        self.factor = int(factor)
        self.fs_out_hz = fs_hz / self.factor
        self._lowpass = (
            StreamingSOS("lowpass", 0.4 * self.fs_out_hz, fs_hz, order) if self.factor > 1 else None
        )
        self._phase = 0  # index within the current group of `factor` input samples

    def __call__(self, x: np.ndarray, *others: np.ndarray):
        """Filter and decimate x; `others` (same length) are decimated alongside, unfiltered.

        Returns the decimated x, or (x, *others) when others are given.
        """
        x = np.asarray(x, dtype=np.float64)
        y = self._lowpass(x) if self._lowpass is not None else x
        start = (-self._phase) % self.factor
        self._phase = (self._phase + y.size) % self.factor
        if not others:
            return y[start :: self.factor]
        return (y[start :: self.factor], *(np.asarray(o)[start :: self.factor] for o in others))


class RingBuffer:
    """The last `capacity` samples of several channels (rows = time)."""

    def __init__(self, capacity: int, n_channels: int = 1, dtype=np.float64) -> None:
        self.capacity = int(capacity)
        self._data = np.zeros((self.capacity, n_channels), dtype=dtype)
        self._head = 0  # next write position
        self.count = 0  # total samples ever written

    def extend(self, rows: np.ndarray) -> None:
        rows = np.asarray(rows, dtype=self._data.dtype).reshape(-1, self._data.shape[1])
        if rows.shape[0] >= self.capacity:
            self._data[:] = rows[-self.capacity :]
            self._head = 0
        else:
            end = self._head + rows.shape[0]
            if end <= self.capacity:
                self._data[self._head : end] = rows
            else:
                split = self.capacity - self._head
                self._data[self._head :] = rows[:split]
                self._data[: end - self.capacity] = rows[split:]
            self._head = end % self.capacity
        self.count += rows.shape[0]

    def __len__(self) -> int:
        return min(self.count, self.capacity)

    def latest(self, n: int | None = None) -> np.ndarray:
        """The newest n rows (all held rows when None), oldest first (a copy)."""
        n = len(self) if n is None else min(int(n), len(self))
        start = self._head - n
        if start >= 0:
            return self._data[start : self._head].copy()
        return np.concatenate([self._data[start:], self._data[: self._head]])


@dataclass
class Spectrum:
    """One-sided spectra of a window. psd in (unit)^2/Hz; csd is reference -> channel."""

    freq_hz: np.ndarray
    psd: np.ndarray  # (n_freq,) auto spectrum of the channel
    psd_ref: np.ndarray | None = None  # auto spectrum of the reference
    csd: np.ndarray | None = None  # cross spectrum S_ref,chan (complex)

    @property
    def transmissibility(self) -> np.ndarray | None:
        """H1 = S_xy / S_xx (absolute door over portal acceleration)."""
        return None if self.csd is None else self.csd / self.psd_ref

    @property
    def coherence(self) -> np.ndarray | None:
        if self.csd is None:
            return None
        power = self.psd_ref * self.psd  # 0 where a line is silent (a held sensor): coherence 0
        return np.divide(np.abs(self.csd) ** 2, power, out=np.zeros_like(power), where=power > 0)


@dataclass
class WelchSegments:
    """Hann-windowed FFTs of 50 %-overlapping, mean-removed segments of one channel."""

    freq_hz: np.ndarray
    ffts: np.ndarray  # (n_segments, n_freq) complex
    scale: float  # psd = scale * mean |fft|^2 (one-sided density, like scipy.signal.welch)
    nperseg: int


def welch_segments(x: np.ndarray, fs_hz: float, segment_s: float = 8.0) -> WelchSegments:
    x = np.asarray(x, dtype=np.float64)
    nperseg = min(x.size, max(16, int(round(segment_s * fs_hz))))
    step = max(1, nperseg // 2)
    starts = np.arange(0, x.size - nperseg + 1, step)
    segs = np.lib.stride_tricks.sliding_window_view(x, nperseg)[starts]
    window = np.hanning(nperseg + 1)[:-1]  # periodic Hann, as scipy's 'hann'
    ffts = np.fft.rfft((segs - segs.mean(axis=1, keepdims=True)) * window, axis=1)
    scale = 1.0 / (fs_hz * float(window @ window))
    return WelchSegments(np.fft.rfftfreq(nperseg, 1.0 / fs_hz), ffts, scale, nperseg)


def welch_spectrum(chan: WelchSegments, ref: WelchSegments | None = None) -> Spectrum:
    """Welch auto spectrum of `chan` and, with `ref`, the cross spectrum ref -> chan."""

    def density(a, b):
        d = chan.scale * np.mean(np.conj(a) * b, axis=0)
        d[1:] *= 2.0  # one-sided
        if chan.nperseg % 2 == 0:
            d[-1] /= 2.0  # the Nyquist bin has no mirror
        return d

    psd = density(chan.ffts, chan.ffts).real
    if ref is None:
        return Spectrum(chan.freq_hz, psd)
    return Spectrum(
        chan.freq_hz, psd, density(ref.ffts, ref.ffts).real, density(ref.ffts, chan.ffts)
    )


def smoothed_spectrum(
    dft: np.ndarray, n: int, fs_hz: float, bins: int, ref_dft: np.ndarray | None = None
) -> Spectrum:
    """Daniell spectrum: the window's periodogram (and cross-periodogram ref -> chan) averaged
    over `bins` adjacent DFT bins, one-sided density like welch_spectrum. It reuses the DFT the
    fits need, so a rolling update costs no extra FFT; resolution bins * fs / n.
    """
    bins = max(1, int(bins))
    scale = 2.0 / (fs_hz * n)

    def smooth(v):
        m = v.size // bins
        return v[: m * bins].reshape(m, bins).mean(axis=1)

    freq_hz = smooth(np.fft.rfftfreq(n, 1.0 / fs_hz))
    psd = smooth(dft.real**2 + dft.imag**2) * scale
    if ref_dft is None:
        return Spectrum(freq_hz, psd)
    psd_ref = smooth(ref_dft.real**2 + ref_dft.imag**2) * scale
    csd = smooth(np.conj(ref_dft) * dft) * scale
    return Spectrum(freq_hz, psd, psd_ref, csd)


def parabolic_peak(freq_hz: np.ndarray, values: np.ndarray, i: int) -> float:
    """Sub-bin peak location by a parabola through log values at i-1, i, i+1."""
    if i <= 0 or i >= len(values) - 1:
        return float(freq_hz[i])
    a, b, c = np.log(np.maximum(values[i - 1 : i + 2], 1e-300))
    denom = a - 2 * b + c
    shift = 0.0 if denom == 0 else 0.5 * (a - c) / denom
    return float(freq_hz[i] + np.clip(shift, -0.5, 0.5) * (freq_hz[1] - freq_hz[0]))


def half_power_band(freq_hz: np.ndarray, power: np.ndarray, i_peak: int) -> tuple[float, float]:
    """(f1, f2) where `power` falls to half its value at i_peak, linearly interpolated."""
    half = power[i_peak] / 2.0
    lo = i_peak
    while lo > 0 and power[lo] > half:
        lo -= 1
    hi = i_peak
    while hi < power.size - 1 and power[hi] > half:
        hi += 1
    f1 = np.interp(half, [power[lo], power[lo + 1]], [freq_hz[lo], freq_hz[lo + 1]])
    f2 = np.interp(half, [power[hi], power[hi - 1]], [freq_hz[hi], freq_hz[hi - 1]])
    return float(f1), float(f2)
