"""The noise floor of the held-out gap, estimated from the recording itself.

Why a floor: the gap counts sensor noise (door noise, and portal noise passed through the door's
transmissibility) and the scatter of a model fitted to finite noisy data, so even a perfect
linear door leaves a gap, and how large depends on the excitation's level and spectrum: 0.002
on one drive, 0.005 on another. A fixed threshold is either blind or alarms; the floor is
measured per recording.

How: a parametric bootstrap of the fitted baseline.
1. Noise levels from the data: per channel the white-noise PSD level in the band 0.3-0.48 fs
   (where the door's response to the portal has fallen by (f0 / f)^2 and no modelled motion
   remains), as the mean over that band of 1 s Hann periodograms, the median over time (bursts
   such as impacts, in fewer than half of the seconds, do not count); a door's level is the
   smallest of its y axis' and its x / z axes' relative to the portal and to the other leaf
   (noise_levels). The
   portal's own content
   may reach that band (a real bus floor does), so its noise is taken as the smaller of its
   estimate and the doors' mean (same sensor type).
2. Replicates: the baseline's simulated door response to the measured portal plus fresh door
   noise, and the measured portal plus fresh portal noise, then the whole baseline procedure
   (fit on the training blocks, simulate on the held-out ones, gap) on the replicate. Its gap is
   what this recording's excitation, noise and split give a door that IS the linear model.
3. The test: a gap is consistent with the floor when it is below floor_mean + Z_SIGMA sd of
   the replicates, and at least (1 + MIN_REL) floor_mean (a few replicates underestimate the sd).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from busdoor_ros.core.gap import metrics
from busdoor_ros.core.gap.candidates import fit_baseline
from busdoor_ros.core.gap.prepare import prepare
from busdoor_ros.core.recording import Recording

NOISE_BAND_REL = (0.3, 0.48)  # of fs
NOISE_SEGMENT_S = 1.0
NOISE_TIME_QUANTILE = 0.5
Z_SIGMA = 3.0
MIN_REL = 0.3


@dataclass
class Floor:
    gap_floor: float  # mean held-out gap of the replicates
    sd: float
    threshold: float  # a gap above this is significant
    replicates: list[float]
    noise_rms_ms2: dict[str, float]
    method: str = "parametric bootstrap of the fitted baseline with the measured noise levels"

    def consistent(self, gap: float) -> bool:
        return gap <= self.threshold

    def to_json(self) -> dict:
        return {
            "gap_floor": self.gap_floor, "sd": self.sd, "threshold": self.threshold,
            "replicates": self.replicates, "noise_rms_ms2": self.noise_rms_ms2,
            "method": self.method,
            "test": f"gap significant when > max(floor + {Z_SIGMA:g} sd, "
                    f"{1 + MIN_REL:g} floor) over {len(self.replicates)} replicates",
            "noise_band_hz": [NOISE_BAND_REL[0], NOISE_BAND_REL[1]],
        }


def white_noise_rms(x: np.ndarray, fs_hz: float) -> float:
    """RMS of the white part of x: its PSD level in 0.3-0.48 fs (mean over frequency of 1 s
    Hann periodograms, median over time) times the Nyquist band."""
    n = int(round(NOISE_SEGMENT_S * fs_hz))
    k = x.shape[0] // n
    if k < 1:
        return float(np.std(x))
    segs = x[: k * n].reshape(k, n)
    segs = segs - segs.mean(axis=1, keepdims=True)
    win = np.hanning(n)
    spec = np.abs(np.fft.rfft(segs * win, axis=1)) ** 2 * 2.0 / (fs_hz * np.sum(win**2))
    f_hz = np.fft.rfftfreq(n, 1.0 / fs_hz)
    band = (f_hz >= NOISE_BAND_REL[0] * fs_hz) & (f_hz <= NOISE_BAND_REL[1] * fs_hz)
    level = np.quantile(np.mean(spec[:, band], axis=1), NOISE_TIME_QUANTILE)
    return float(np.sqrt(level * fs_hz / 2.0))


def noise_levels(engine) -> dict[str, float]:
    """Per door: the smallest of its y estimate, that of its x and z axes minus the portal's and
    that of its x and z minus the other leaf's (differences divided by sqrt 2: two sensors'
    noise). A sensor's axes share one noise level, and in that band a door moves with the
    portal and the other leaf in x and z, while its y may carry broadband content of an
    unmodelled effect (impacts, clipping) that is not noise, and a door sensor's lag behind the
    portal leaves the portal's x and z content in their difference. Portal: see the module
    doc."""
    fs = engine.data.fs_hz
    raw = engine.raw
    doors = engine.data.doors
    out = {}
    for d in doors:
        est = [white_noise_rms(engine.data.accel_ms2[d], fs)]
        for other in ("portal", *(o for o in doors if o != d)):
            pair = [white_noise_rms(raw[d][:, i] - raw[other][:, i], fs) / np.sqrt(2.0)
                    for i in (0, 2)]
            est.append(float(np.median(pair)))
        out[d] = float(min(est))
    doors_mean = float(np.mean(list(out.values())))
    out["portal"] = min(white_noise_rms(engine.data.portal_ms2, fs), doors_mean)
    return out


def estimate_floor(engine, n_boot: int = 8, seed: int = 0) -> Floor:
    """The bootstrap above on the engine's recording (fixed seed: the same data give the same
    floor)."""
    from busdoor_ros.core.gap.engine import simulate_model

    rng = np.random.default_rng(seed)
    data, split = engine.data, engine.split
    noise = noise_levels(engine)
    clean = engine.base_sim.accel_ms2
    gaps = []
    for _ in range(n_boot):
        portal = data.portal_ms2 + noise["portal"] * rng.standard_normal(data.n_samples)
        accel = {"portal": _y_only(portal)}
        for d in data.doors:
            accel[d] = _y_only(clean[d] + noise[d] * rng.standard_normal(data.n_samples))
        rec = Recording(engine.rec.time_s, accel, "m/s^2", "bootstrap")
        rep = prepare(rec, data.f_lo_hz, other_axes=False)
        fit = fit_baseline(rep, engine.train)
        pred = _predict_held(fit, rep, split, simulate_model)
        gaps.append(metrics.residual(rep, pred, split).gap())
    gaps = [float(g) for g in gaps if np.isfinite(g)]
    mean = float(np.mean(gaps))
    sd = float(np.std(gaps, ddof=1)) if len(gaps) > 1 else 0.0
    threshold = max(mean + Z_SIGMA * sd, (1 + MIN_REL) * mean)
    return Floor(mean, sd, threshold, gaps, noise)


def _y_only(y: np.ndarray) -> np.ndarray:
    out = np.zeros((y.shape[0], 3))
    out[:, 1] = y
    return out


def _predict_held(fit, data, split, simulate_model, warm_s: float = 2.0) -> dict:
    warm = int(round(warm_s * data.fs_hz))
    out = {d: np.full(data.n_samples, np.nan) for d in data.doors}
    for i0, i1 in split.held_out:
        start = max(0, i0 - warm)
        resp = simulate_model(fit, data, start, i1)
        for d in data.doors:
            out[d][start:i1] = resp.accel_ms2[d]
    return out
