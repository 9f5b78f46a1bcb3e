"""Streaming filters equal batch filtering; ring buffers; Welch spectra equal scipy's."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from busdoor_ros.core.dsp import (
    RingBuffer,
    StreamingDecimator,
    StreamingSOS,
    parabolic_peak,
    welch_segments,
    welch_spectrum,
)
from busdoor_ros.core.errors import ParameterError

FS = 256.0


def _cuts(n, rng):
    """Random cut points, some repeated (empty chunks) and some adjacent (single samples)."""
    cuts = rng.integers(0, n, size=60)
    return np.sort(np.concatenate([cuts, cuts[:5], cuts[5:10] + 1]).clip(0, n))


def _chunks(x, rng):
    return np.split(x, _cuts(x.size, rng))


@pytest.mark.parametrize(
    "kind, corner", [("highpass", 0.3), ("lowpass", 40.0), ("bandpass", (5.0, 20.0))]
)
def test_streaming_equals_batch(kind, corner):
    rng = np.random.default_rng(1)
    x = rng.standard_normal(5000) + 9.8  # with an offset like gravity
    batch = StreamingSOS(kind, corner, FS, 4)(x)
    chunked = StreamingSOS(kind, corner, FS, 4)
    out = np.concatenate([chunked(c) for c in _chunks(x, rng)])
    single = StreamingSOS(kind, corner, FS, 4)
    one_by_one = np.concatenate([single(x[i : i + 1]) for i in range(x.size)])
    assert np.max(np.abs(out - batch)) < 1e-12
    assert np.max(np.abs(one_by_one - batch)) < 1e-12
    # and it is scipy's filter: design and sosfilt agree to rounding (sosfilt itself is 2e-12
    # from an extended-precision run of the same recursion on this input with a 9.8 offset)
    scipy_batch = signal.sosfilt(signal.butter(4, corner, btype=kind, fs=FS, output="sos"), x)
    assert np.max(np.abs(batch - scipy_batch)) < 1e-10


def test_butterworth_corner_is_half_power_and_highpass_removes_gravity():
    flt = StreamingSOS("highpass", 0.3, FS, 4)
    _, h = signal.sosfreqz(flt.sos, worN=[0.3, 0.0, 10.0], fs=FS)
    assert abs(abs(h[0]) - 1 / np.sqrt(2)) < 1e-9  # Butterworth: -3 dB at the corner
    assert abs(h[1]) < 1e-12  # DC (gravity) removed
    assert abs(abs(h[2]) - 1) < 1e-6  # pass band flat (1 / sqrt(1 + (fc/f)^8))
    settled = StreamingSOS("highpass", 0.3, FS, 4)
    settled.settle(9.80665)
    assert np.max(np.abs(settled(np.full(1000, 9.80665)))) < 1e-9  # no start-up transient


def test_decimator_chunked_equals_batch_and_keeps_others_aligned():
    rng = np.random.default_rng(2)
    x = rng.standard_normal(3001)
    idx = np.arange(x.size)
    ref = StreamingDecimator(4, FS)
    want, want_idx = ref(x, idx)
    dec = StreamingDecimator(4, FS)
    cuts = _cuts(x.size, rng)
    parts = [dec(c, i) for c, i in zip(np.split(x, cuts), np.split(idx, cuts), strict=True)]
    got = np.concatenate([p[0] for p in parts])
    got_idx = np.concatenate([p[1] for p in parts])
    assert np.array_equal(want_idx, np.arange(0, x.size, 4))
    assert np.array_equal(got_idx, want_idx)
    assert np.max(np.abs(got - want)) < 1e-12
    # The anti-alias filter passes the new band and stops above its Nyquist (32 Hz).
    _, h = signal.sosfreqz(dec._lowpass.sos, worN=[10.0, 60.0], fs=FS)
    assert abs(abs(h[0]) - 1) < 1e-3 and abs(h[1]) < 1e-3


def test_ring_buffer_keeps_the_newest_rows_in_order():
    ring = RingBuffer(7, 2)
    rows = np.column_stack([np.arange(30), -np.arange(30)])
    written = 0
    for size in (3, 5, 1, 9, 2, 10):
        ring.extend(rows[written : written + size])
        written += size
        want = rows[max(0, written - 7) : written]
        assert np.array_equal(ring.latest(), want)
        assert np.array_equal(ring.latest(2), want[-2:])
    assert len(ring) == 7 and ring.count == 30


def test_welch_equals_scipy_including_cross_spectrum():
    rng = np.random.default_rng(3)
    ref = rng.standard_normal(15360)
    x = signal.lfilter([1, 0.5], [1, -0.3], ref) + 0.1 * rng.standard_normal(ref.size)
    spec = welch_spectrum(welch_segments(x, FS, 8.0), welch_segments(ref, FS, 8.0))
    kw = dict(fs=FS, nperseg=2048)
    _, psd = signal.welch(x, **kw)
    _, csd = signal.csd(ref, x, **kw)
    _, coh = signal.coherence(ref, x, **kw)
    assert np.allclose(spec.psd, psd, rtol=1e-10, atol=0)
    assert np.allclose(spec.csd, csd, rtol=1e-10, atol=1e-20)
    assert np.allclose(spec.coherence, coh, rtol=1e-9)


def test_parabolic_peak_is_sub_bin():
    f_true = 10.4 + 0.037
    t = np.arange(15360) / FS
    spec = welch_spectrum(welch_segments(np.sin(2 * np.pi * f_true * t), FS, 8.0))
    i = int(np.argmax(spec.psd))
    df = spec.freq_hz[1]
    assert abs(parabolic_peak(spec.freq_hz, spec.psd, i) - f_true) < 0.1 * df


@pytest.mark.parametrize(
    "args", [("highpass", 0.0), ("lowpass", 200.0), ("bandpass", (20.0, 5.0)), ("notch", 5.0)]
)
def test_bad_filters_are_parameter_errors(args):
    with pytest.raises(ParameterError):
        StreamingSOS(args[0], args[1], FS)
