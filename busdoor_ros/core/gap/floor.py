"""The noise floor of the held-out gap, estimated from the recording itself.

Why a floor: the gap counts sensor noise (door noise, and portal noise passed through the door's
transmissibility) and the scatter of a model fitted to finite noisy data, so even a perfect
linear door leaves a gap, and how large depends on the excitation's level and spectrum: 0.002
on one drive, 0.005 on another. A fixed threshold is either blind or alarms; the floor is
measured per recording.

How: a parametric bootstrap of the fitted baseline.
1. Noise spectra from the data (noise_spectra): per channel the PSD of 1 s Hann periodograms,
   the median over time (bursts such as impacts, in fewer than half of the seconds, do not
   count), smoothed over 5 Hz. A door's noise PSD is, per frequency, the smallest of its y axis'
   (above 0.3 fs only, where its motion has fallen away; a y-only file: that level, as white,
   below) and of its x / z axes' minus the portal's and minus the other leaf's (halved: two
   sensors' noise): a sensor's axes share one noise level, in x and z a door moves with the
   portal and the other leaf, while its y holds the door's motion, and broadband content of
   unmodelled effects (impacts, clipping), and a lagging door sensor leaves the portal's x / z
   content in door minus portal. Half a difference is each sensor's noise only when the two are
   equally noisy; the leaves' difference holds both their noises, and where the two doors'
   estimates add up to less, the noisier one takes the rest. A spectrum, not one white level: a
   real sensor's anti-alias filter empties the top of the band, and a level read there (0.3-0.48
   fs, as before) called a linear door's gap significant. The portal's own content may reach any
   band (a real bus floor does), so its noise PSD is the smaller of its own and the doors' mean
   (same sensor type).
   That is the sensors' noise. A door is also pushed by forces nobody measures, and real sensor
   chains colour their noise in ways no x / z difference shows (axes unequally noisy): the part
   of the baseline's residual that no model of the measured input predicts (disturbance.py,
   three cross-validated flexible models of it) holds both. As the door's law leaves it, less
   what the sensors' noise puts there, it is an unmeasured force (floor_spectra: where it
   stands FORCE_CLEAR_REL above that noise, its response at most FORCE_MAX_REL x the door y's
   unpredicted power); the replicates add the baseline door's response to a fresh force of
   that PSD. `parts` in the JSON says per door the sensor noise and the force, with shares.
2. Replicates: the baseline's simulated door response to the measured portal plus fresh door
   noise, and the measured portal plus fresh portal noise (white noise shaped to the PSDs),
   then the whole baseline procedure (fit on the training blocks, simulate on the held-out
   ones, gap) on the replicate. Its gap is what this recording's excitation, noise and split
   give a door that IS the linear model.
3. The test: a gap is consistent with the floor when it is below floor_mean + Z_SIGMA sd of
   the replicates, and at least (1 + MIN_REL) floor_mean (a few replicates underestimate the sd,
   and the floor is only as good as the noise spectra: MIN_REL covers their error).
4. With two leaves the same replicates give the floor of the difference mode's gap
   (metrics.Residual.diff_gap), tested the same way: a model is consistent with the noise when
   both its gaps are. The difference of in-phase leaves is mostly noise (its floor is often
   0.3-0.8), so only a gross change of it counts, but a coupling between the leaves changes
   little else.
5. Each held-out block's gap, the same way, the blocks one family at the total's rate
   (Bonferroni): a named effect `explained` fits every block (diagnose.verdict_of). The
   replicates' noise is steady while a drive is not: a quiet block's floor is high (noise
   over little motion) and weighs little in the total, a loud one's low and precise.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import norm

from busdoor_ros.core.gap import disturbance, metrics
from busdoor_ros.core.gap.fits import fit_baseline
from busdoor_ros.core.gap.models import Baseline, Memo, Problem, states_of
from busdoor_ros.core.gap.prepare import prepare
from busdoor_ros.core.gap.simulate import held_out_only, simulate_model
from busdoor_ros.core.recording import Recording

NOISE_SEGMENT_S = 1.0
NOISE_TIME_QUANTILE = 0.5
NOISE_SMOOTH_HZ = 5.0
Y_NOISE_FROM_REL = 0.3  # of fs: a door's y above this holds no modelled motion
Z_SIGMA = 3.0
MIN_REL = 0.3
MAX_FLOOR = 0.5
WHERE_KINDS = ("band", "window")  # the splits whose parts `where` weighs against the floor's
AXES_REL = 3.0  # a sensor's axes differ in noise by up to this factor (1.5-2 x seen)
FORCE_MAX_REL = 2.0  # the force's response over the door y's unpredicted power, at most
FORCE_CLEAR_REL = 0.2  # an unmeasured force: its residual this much above the sensors' noise


@dataclass
class Floor:
    gap_floor: float  # mean held-out gap of the replicates
    sd: float
    threshold: float  # a gap above this is significant
    replicates: list[float]
    noise_rms_ms2: dict[str, float]
    method: str = "parametric bootstrap of the fitted baseline with the measured noise spectra"
    diff_floor: float = float("nan")  # the same for the leaves' difference mode (two leaves)
    diff_sd: float = float("nan")
    diff_threshold: float = float("nan")
    diff_replicates: list[float] = field(default_factory=list)
    parts: dict = field(default_factory=dict)  # per door: sensor noise, unmeasured forcing
    part_gaps: dict = field(default_factory=dict)  # 'band' / 'window' -> replicates' mean gaps
    # each held-out block's gap: the replicates' mean and the same test's threshold
    block_floor: list[float] = field(default_factory=list)
    block_threshold: list[float] = field(default_factory=list)
    beside: str = ""  # the named effect whose linear door gave the floor (diagnose.usable_floor)

    @property
    def usable(self) -> bool:
        """A floor of MAX_FLOOR or more (noise alone leaving half the door's energy) says the
        baseline is degenerate (a sensor pinned at one rail, a diverging fit), not the noise."""
        return bool(np.isfinite(self.gap_floor) and self.gap_floor < MAX_FLOOR)

    def consistent(self, gap: float, gap_diff: float = float("nan")) -> bool:
        """The gaps are what noise alone would leave: never, when the floor is not usable."""
        return self.usable and gap <= self.threshold and not self.diff_significant(gap_diff)

    def blocks_consistent(self, block_gaps: np.ndarray) -> bool:
        """Each held-out block's gap within its own threshold (True without the blocks'
        replicates): an effect that explains the record as a whole may still miss one stretch
        of it (a drift fitted to a step leaves the blocks around the step)."""
        if len(self.block_threshold) != len(block_gaps):
            return True
        return bool(np.all(~(np.asarray(block_gaps) > np.asarray(self.block_threshold))))

    def diff_significant(self, gap_diff: float) -> bool:
        """The difference mode's gap is above its floor's threshold (False with one leaf)."""
        return bool(np.isfinite(self.diff_threshold) and np.isfinite(gap_diff)
                    and gap_diff > self.diff_threshold)

    def to_json(self) -> dict:
        return {
            "gap_floor": self.gap_floor, "sd": self.sd, "threshold": self.threshold,
            "replicates": self.replicates, "noise_rms_ms2": self.noise_rms_ms2,
            "usable": self.usable,
            "method": self.method,
            "test": f"gap significant when > max(floor + {Z_SIGMA:g} sd, "
                    f"{1 + MIN_REL:g} floor) over {len(self.replicates)} replicates",
            "noise": "per door the sensor noise (per-frequency minimum of the door y and "
                     "x / z difference spectra) and an unmeasured force: what no model of the "
                     "measured input predicts, passed through the door",
            "parts": self.parts,
            "difference_mode": {"gap_floor": self.diff_floor, "sd": self.diff_sd,
                                "threshold": self.diff_threshold,
                                "replicates": self.diff_replicates,
                                "what": "gap of the leaves' difference (left - right), "
                                        "the same test; null with one leaf"},
            "beside": self.beside or None,
            "blocks": {"gap_floor": self.block_floor, "threshold": self.block_threshold,
                       "what": "each held-out block's gap, the same test: an explained "
                               "model is within it in every block"},
        }



def noise_psd(x: np.ndarray, fs_hz: float, median: bool = True) -> np.ndarray:
    """One-sided PSD ((m/s^2)^2 / Hz) on the 1 s grid rfftfreq(fs): Hann periodograms of 1 s
    segments smoothed over NOISE_SMOOTH_HZ, the median over time (unbiased for noise; bursts
    of motion in fewer than half of the seconds do not count), else the mean."""
    n = int(round(NOISE_SEGMENT_S * fs_hz))
    k = x.shape[0] // n
    if k < 1:
        return np.full(n // 2 + 1, 2.0 * float(np.var(x)) / fs_hz)
    segs = x[: k * n].reshape(k, n)
    segs = segs - segs.mean(axis=1, keepdims=True)
    win = np.hanning(n)
    spec = np.abs(np.fft.rfft(segs * win, axis=1)) ** 2 * 2.0 / (fs_hz * np.sum(win**2))
    smooth = smoothed(spec)
    width = max(1, int(round(NOISE_SMOOTH_HZ * NOISE_SEGMENT_S)))
    if not median:
        return np.mean(smooth, axis=0)
    # the median over time of a chi^2 with 2 width dof, divided by its median / mean
    dof = 2 * width
    return np.quantile(smooth, NOISE_TIME_QUANTILE, axis=0) / (1 - 2 / (9 * dof)) ** 3


def smoothed(psd: np.ndarray) -> np.ndarray:
    """psd (last axis on the 1 s grid) averaged over NOISE_SMOOTH_HZ, as noise_psd smooths."""
    width = max(1, int(round(NOISE_SMOOTH_HZ * NOISE_SEGMENT_S)))
    pad = [(0, 0)] * (psd.ndim - 1) + [(width // 2, width - 1 - width // 2)]
    padded = np.pad(psd, pad, mode="edge")
    kernel = np.ones(width) / width
    return np.apply_along_axis(lambda row: np.convolve(row, kernel, mode="valid"), -1, padded)


def psd_rms(psd: np.ndarray) -> float:
    """RMS of noise with this PSD (1 s grid: bins 1 Hz apart)."""
    return float(np.sqrt(np.sum(psd) / NOISE_SEGMENT_S))


def noise_spectra(p: Problem) -> dict[str, np.ndarray]:
    """Per sensor its noise PSD (see the module doc)."""
    fs = p.data.fs_hz
    raw = p.raw
    doors = p.data.doors
    n_segments = int(p.data.n_samples // round(NOISE_SEGMENT_S * fs))
    f_hz = np.fft.rfftfreq(int(round(NOISE_SEGMENT_S * fs)), 1.0 / fs)
    high = f_hz >= Y_NOISE_FROM_REL * fs
    out, leaves_diff = {}, None
    for d in doors:
        y = noise_psd(p.data.accel_ms2[d], fs)
        est = []
        for other in ("portal", *(o for o in doors if o != d)):
            diffs = [raw[d][:, i] - raw[other][:, i] for i in (0, 2)
                     if np.ptp(raw[d][:, i]) > 0 and np.ptp(raw[other][:, i]) > 0]
            if diffs:  # axes that were measured (a y-only file has constant x / z)
                psd = np.mean([noise_psd(x, fs) for x in diffs], axis=0)
                est.append(psd / 2.0)
                leaves_diff = psd if other != "portal" else leaves_diff
        if est:  # the door's y holds its motion below Y_NOISE_FROM_REL fs: not noise there
            est.append(np.where(high, y, np.inf))
        else:  # y alone: its level there, taken as white below (a band-limited sensor's
            est.append(np.where(high, y, np.median(y[high])))  # is then underestimated)
        out[d] = _smallest(est, n_segments)
    if leaves_diff is not None:
        _share_the_leaves_difference(out, doors, leaves_diff)
    doors_mean = np.mean([out[d] for d in doors], axis=0)
    out["portal"] = _smallest([noise_psd(p.data.portal_ms2, fs), doors_mean],
                              n_segments)
    return out


def _share_the_leaves_difference(out: dict, doors, d_lr: np.ndarray) -> None:
    """The two leaves' x / z difference holds both their noises (the leaves move alike in x and
    z): where the two estimates add up to less, the larger one, half that difference (a sensor
    noisier than the other: its own y is above it), takes the rest. Half a difference is low
    for the noisier of two sensors (24 % for one three times as noisy as the others, and the
    leaves' difference mode, where the portal's noise cancels, read it as a gap). The sum never
    exceeds the difference, so motion in it (leaves that move apart) raises it at most to it."""
    a, b = (out[d] for d in doors)
    rest = np.maximum(d_lr - a - b, 0.0)
    out[doors[0]], out[doors[1]] = a + np.where(a >= b, rest, 0.0), b + np.where(a < b, rest, 0.0)


def _smallest(estimates: list[np.ndarray], n_segments: int) -> np.ndarray:
    """Per frequency the smallest estimate, averaged with those within 3 sd of it (the
    sampling scatter of noise_psd: the minimum of equal estimates would be biased low)."""
    est = np.sort(np.asarray(estimates), axis=0)
    dof = 2 * max(1, int(round(NOISE_SMOOTH_HZ * NOISE_SEGMENT_S)))
    rel_sd = 1.2533 * np.sqrt(2.0 / dof) / np.sqrt(max(n_segments, 1))  # sd of a median
    near = est <= est[0] * (1 + 3 * rel_sd)
    return np.sum(np.where(near, est, 0.0), axis=0) / np.sum(near, axis=0)


@dataclass(frozen=True)
class FloorSpectra:
    """What the replicates add: per sensor its noise PSD (on the 1 s grid), per door the PSD of
    an unmeasured force per unit mass ((m/s^2)^2 / Hz), and what they hold."""

    sensor: dict[str, np.ndarray]
    force: dict[str, np.ndarray]
    modal: dict[str, tuple[float, float]]  # per door the baseline's k/m, c/m
    parts: dict[str, dict]


def floor_spectra(p: Problem, b: Baseline, memo: Memo) -> FloorSpectra:
    """The sensors' noise (noise_spectra) and, per door, the unmeasured force: what no model of
    the input predicts (disturbance.py), as the door's law leaves it, less what the sensors'
    noise puts there; a force is smooth in frequency where its response is not, so its PSD is
    estimated as a force and the replicates pass it through the door (module doc)."""
    data, fs = p.data, p.data.fs_hz
    sensor = noise_spectra(p)
    raw = p.raw
    axes = {d: {f"{s}_{ax}": raw[s][:, i] for s in (d, "portal") for i, ax in ((0, "x"), (2, "z"))}
            for d in data.doors}
    _, measured, simulated = states_of(p, b, memo, b.none)
    left = disturbance.unpredictable(data, measured, simulated, b.fit.b_z, b.fit.b_zd, axes)
    f_hz = np.fft.rfftfreq(int(round(NOISE_SEGMENT_S * fs)), 1.0 / fs)
    s = 2j * np.pi * np.maximum(f_hz, 1e-3)  # the fit band's |H|^2 is 0 at 0 Hz
    band = (1.0 + (data.f_lo_hz / np.maximum(f_hz, 1e-9)) ** 4) ** -6  # |H|^2 of the fit band
    start = int(round(disturbance.WARM_S * fs))
    if len(data.doors) == 2:  # the portal's noise as the doors see it: their common residual
        sensor = dict(sensor)
        sensor["portal"] = _common_portal_noise(
            [left[d].residual[start:] for d in data.doors], fs,
            [(b.fit.b_z[d], b.fit.b_zd[d]) for d in data.doors], sensor["portal"])
    from_difference = None
    if len(data.doors) == 2:  # what each door's residual hides near the resonance
        from_difference = _difference_force(
            [left[d].equation_residual[start:] for d in data.doors], fs,
            [(b.fit.b_z[d], b.fit.b_zd[d]) for d in data.doors],
            [sensor[d] for d in data.doors], band)
    force, modal, parts = {}, {}, {}
    for d in data.doors:
        unpredictable, b_z, b_zd = left[d], b.fit.b_z[d], b.fit.b_zd[d]
        modal[d] = (b_z, b_zd)
        # the sensors' noise as the door's law leaves it: n_d D / s^2 - n_p (c s + k) / s^2,
        # smoothed as its estimate is (steep: f^-4 below the resonance)
        noise = smoothed(band * (sensor[d] * np.abs((s * s + b_zd * s + b_z) / (s * s)) ** 2
                                 + sensor["portal"] * np.abs((b_zd * s + b_z) / (s * s)) ** 2))
        eq = noise_psd(unpredictable.equation_residual[start:], fs)
        inside = band >= 0.5
        # a force where the residual clearly stands above the sensors' noise there (the
        # baseline's own misfit of a noisy record, which the replicates make anew, is not)
        clear = inside & (eq > (1.0 + FORCE_CLEAR_REL) * noise)
        force[d] = np.where(clear, (eq - noise) / np.maximum(band, 1e-12), 0.0)
        if from_difference is not None:
            force[d] = np.maximum(force[d], from_difference)
        # its response at most FORCE_MAX_REL x what the door y holds unpredicted beside the
        # sensors' noise where the force is (a resonance with little damping, zeta 0.004 on a
        # shake table, amplifies any error of the force's estimate there 100-fold); in its
        # bins only: over the whole band a white sensor noise a few % off its estimate took
        # the whole force away (a force 11 % of a door's response read 0)
        y_noise = smoothed(sensor[d] + sensor["portal"]
                           * np.abs(_transmissibility(b_z, b_zd)(f_hz)) ** 2)
        excess = np.maximum(noise_psd(unpredictable.residual[start:], fs) - y_noise, 0.0)
        left_ms2 = psd_rms(np.where(clear, excess, 0.0)) ** 2
        forced = _response_power(force[d], fs, _door_gain(b_z, b_zd))
        if forced > FORCE_MAX_REL * max(left_ms2, 0.0):
            force[d] = force[d] * FORCE_MAX_REL * max(left_ms2, 0.0) / forced
        sensor_ms2 = psd_rms(sensor[d])
        forced_ms2 = math.sqrt(_response_power(force[d], fs, _door_gain(b_z, b_zd)))
        total = sensor_ms2 ** 2 + forced_ms2 ** 2
        parts[d] = {
            "sensor_noise_rms_ms2": sensor_ms2,
            "unmeasured_forcing_rms_ms2": forced_ms2,
            "sensor_noise_share": sensor_ms2 ** 2 / total if total > 0 else 1.0,
            "unmeasured_forcing_share": forced_ms2 ** 2 / total if total > 0 else 0.0,
            "residual_predictable_share": unpredictable.predictable_share,
            "residual_line_share": unpredictable.line_share,
            "lines_hz": list(unpredictable.lines_hz),
        }
    return FloorSpectra(sensor, force, modal, parts)


def _difference_force(eq_residuals, fs_hz: float, modal, door_noise, band) -> np.ndarray:
    """An unmeasured force per unit mass on each leaf, the same PSD on both, from the leaves'
    difference of what the door's law leaves. eq_d = F_d + n_d D_d / s^2 - n_p N_d / s^2
    (N = (c/m) s + k/m, D = s^2 + N): scaled by s^2 / N_d (smooth: no resonance in it) the
    portal's noise is -n_p in both and cancels in their difference, whose PSD (noise_psd) is
    S_F sum |s^2 / N_d|^2 + sum S_nd |D_d / N_d|^2. Near the resonance each door's own
    residual holds the portal's noise passed through the door, several times the force (the
    force gated out there: a linear door's difference mode then read 1.3-1.7 x its floor on
    the bus floor); the difference does not."""
    n = min(r.size for r in eq_residuals)
    s_n = 2j * np.pi * np.maximum(np.fft.rfftfreq(n, 1.0 / fs_hz), 1e-3)
    u = np.fft.irfft(sum(sign * np.fft.rfft(r[:n]) * s_n * s_n / (b_zd * s_n + b_z)
                         for sign, r, (b_z, b_zd) in zip((1, -1), eq_residuals, modal,
                                                          strict=True)), n)
    s_diff = noise_psd(u, fs_hz)
    f_hz = np.fft.rfftfreq(int(round(NOISE_SEGMENT_S * fs_hz)), 1.0 / fs_hz)
    s = 2j * np.pi * np.maximum(f_hz, 1e-3)
    gain2 = [np.abs(s * s / (b_zd * s + b_z)) ** 2 for b_z, b_zd in modal]
    own = smoothed(band * sum(n_d * g * np.abs((s * s + b_zd * s + b_z) / (s * s)) ** 2
                              for n_d, g, (b_z, b_zd) in zip(door_noise, gain2, modal,
                                                             strict=True)))
    weight = band * sum(gain2)
    clear = (band >= 0.5) & (s_diff > (1.0 + FORCE_CLEAR_REL) * own)
    return np.where(clear, (s_diff - own) / np.maximum(weight, 1e-30), 0.0)


def _common_portal_noise(residuals, fs_hz: float, modal, fallback: np.ndarray) -> np.ndarray:
    """The portal noise PSD that both doors' unpredictable residuals share: each holds -T n_p
    (T the leaf's transmissibility) beside its own independent sensor noise and force, so
    their cross-spectrum is T_l conj(T_r) S_p. Per 1 s Hann segment X_l conj(X_r) / (T_l
    conj(T_r)), the mean over the segments (independent parts average out), smoothed as
    noise_psd smooths; used where both doors pass the portal (|T_l T_r| >= 1: below about
    1.4 f0, where it sets their residuals' correlation and so the difference mode's floor),
    `fallback` (noise_spectra's) elsewhere."""
    n = int(round(NOISE_SEGMENT_S * fs_hz))
    k = min(r.size for r in residuals) // n
    if k < 2:
        return fallback
    f_hz = np.fft.rfftfreq(n, 1.0 / fs_hz)
    s = 2j * np.pi * f_hz
    t = [(b_zd * s + b_z) / (s * s + b_zd * s + b_z) for b_z, b_zd in modal]
    win = np.hanning(n)
    x = [np.fft.rfft((r[: k * n].reshape(k, n) - r[: k * n].reshape(k, n).mean(axis=1,
                                                                              keepdims=True))
                     * win, axis=1) for r in residuals]
    scale = 2.0 / (fs_hz * np.sum(win ** 2))
    ratio = np.real(x[0] * np.conj(x[1]) / (t[0] * np.conj(t[1]))) * scale
    # at most AXES_REL^2 of noise_spectra's (taken from the x / z axes: a MEMS part's axes
    # differ by 1.5-2 x): both leaves' misfit of one effect (stops on both) is common too
    cross = np.clip(smoothed(np.mean(ratio, axis=0)), 0.0, AXES_REL ** 2 * fallback)
    return np.where(np.abs(t[0] * t[1]) >= 1.0, cross, fallback)


def _door_gain(b_z: float, b_zd: float):
    """f_hz -> s^2 / (s^2 + (c/m) s + k/m): a force per unit mass -> the door's y."""
    def gain(f_hz):
        s = 2j * np.pi * f_hz
        return s * s / (s * s + b_zd * s + b_z)
    return gain


def _transmissibility(b_z: float, b_zd: float):
    """f_hz -> ((c/m) s + k/m) / (s^2 + (c/m) s + k/m): the portal's y -> the door's y."""
    def gain(f_hz):
        s = 2j * np.pi * f_hz
        return (b_zd * s + b_z) / (s * s + b_zd * s + b_z)
    return gain


def _response_power(psd: np.ndarray, fs_hz: float, gain) -> float:
    """Mean square door y (m/s^2)^2 of an input with this PSD (1 s grid) through gain(f_hz), on
    a fine grid (the resonance is narrower than 1 Hz)."""
    grid = np.fft.rfftfreq(int(round(NOISE_SEGMENT_S * fs_hz)), 1.0 / fs_hz)
    fine = np.linspace(0.0, grid[-1], 64 * grid.size)
    p = np.interp(fine, grid, psd) * np.abs(gain(fine)) ** 2
    return float(np.sum(p) * (fine[1] - fine[0]))


def forced_response(rng: np.random.Generator, n: int, fs_hz: float, force_psd: np.ndarray,
                    b_z: float, b_zd: float) -> np.ndarray:
    """n samples of the door's y response to a Gaussian force per unit mass with this PSD."""
    grid = np.fft.rfftfreq(int(round(NOISE_SEGMENT_S * fs_hz)), 1.0 / fs_hz)
    f = np.fft.rfftfreq(n, 1.0 / fs_hz)
    gain = np.sqrt(np.interp(f, grid, force_psd) * fs_hz / 2.0) * _door_gain(b_z, b_zd)(f)
    return np.fft.irfft(np.fft.rfft(rng.standard_normal(n)) * gain, n)


def noise_levels(p: Problem) -> dict[str, float]:
    """RMS of each sensor's noise spectrum, m/s^2."""
    return {s: psd_rms(psd) for s, psd in noise_spectra(p).items()}


def shaped_noise(rng: np.random.Generator, n: int, fs_hz: float, psd: np.ndarray) -> np.ndarray:
    """n samples of Gaussian noise with this PSD (white noise shaped in the frequency domain)."""
    grid = np.fft.rfftfreq(int(round(NOISE_SEGMENT_S * fs_hz)), 1.0 / fs_hz)
    gain = np.sqrt(np.interp(np.fft.rfftfreq(n, 1.0 / fs_hz), grid, psd) * fs_hz / 2.0)
    return np.fft.irfft(np.fft.rfft(rng.standard_normal(n)) * gain, n)


def estimate_floor(p: Problem, b: Baseline, memo: Memo, settings, seed: int = 0) -> Floor:
    """The bootstrap above on the recording: settings.n_boot replicates, a fixed seed (the same
    data give the same floor). A floor the unmeasured force makes unusable (MAX_FLOOR: half the
    door's energy unpredictable) is no disturbance of a working door but a model error the
    flexible models miss: then the floor of the sensors' noise alone, said in `parts`."""
    spectra = floor_spectra(p, b, memo)
    floor = _bootstrap(p, b, settings, spectra, seed)
    if not floor.usable and any(np.any(f > 0) for f in spectra.force.values()):
        quiet = {d: np.zeros_like(f) for d, f in spectra.force.items()}
        parts = {d: {**part, "unmeasured_forcing_counted": False}
                 for d, part in spectra.parts.items()}
        floor = _bootstrap(p, b, settings, dataclasses.replace(spectra, force=quiet,
                                                               parts=parts), seed)
    return floor


def _bootstrap(p: Problem, b: Baseline, settings, spectra: FloorSpectra, seed: int) -> Floor:
    rng = np.random.default_rng(seed)
    data, split = p.data, p.split
    clean = b.sim.accel_ms2
    n, fs = data.n_samples, data.fs_hz
    gaps, diffs, block_gaps, part_gaps = [], [], [], {kind: [] for kind in WHERE_KINDS}
    for _ in range(settings.n_boot):
        portal = data.portal_ms2 + shaped_noise(rng, n, fs, spectra.sensor["portal"])
        accel = {"portal": _y_only(portal)}
        for d in data.doors:
            forced = forced_response(rng, n, fs, spectra.force[d], *spectra.modal[d])
            accel[d] = _y_only(clean[d] + forced + shaped_noise(rng, n, fs, spectra.sensor[d]))
        rec = Recording(p.rec.time_s, accel, "m/s^2", "bootstrap")
        rep = prepare(rec, data.f_lo_hz, other_axes=False)
        fit = fit_baseline(rep, p.train)
        pred = held_out_only(simulate_model(fit, rep).accel_ms2, split, fs)
        # over the recording's own door energy: a replicate's baseline leaves a clean leaves'
        # difference of their own (the difference mode's energy, not its noise, differs)
        res = metrics.residual(rep, pred, split, ref=b.none.residual.ref)
        gaps.append(res.gap())
        diffs.append(res.diff_gap())
        block_gaps.append(metrics.block_gaps(res.block_energies(split),
                                             res.ref_block_energies(split)))
        parts = metrics.splits(rep, res, split, settings.band_hz, settings.window_s)
        for kind in WHERE_KINDS:
            part_gaps[kind].append([p["gap"] for p in parts[kind]])
    mean, sd, threshold, gaps = _test(gaps)
    floor = Floor(mean, sd, threshold, gaps, {k: psd_rms(p) for k, p in spectra.sensor.items()},
                  parts=spectra.parts,
                  part_gaps={k: np.nanmean(v, axis=0).tolist() for k, v in part_gaps.items()})
    # the blocks tested as one family at the total's rate (Bonferroni): 3.4 sd for 4 blocks
    z_block = float(norm.isf(norm.sf(Z_SIGMA) / max(1, len(split.held_out))))
    per_block = [_test(list(col), z_block) for col in np.array(block_gaps, dtype=float).T]
    floor.block_floor = [m for m, *_ in per_block]
    floor.block_threshold = [t for _, _, t, _ in per_block]
    if len(data.doors) == 2:
        floor.diff_floor, floor.diff_sd, floor.diff_threshold, floor.diff_replicates = \
            _test(diffs)
    return floor


def _test(gaps: list[float], z: float = Z_SIGMA) -> tuple[float, float, float, list[float]]:
    """mean, sd and threshold (z sd) of the finite replicate gaps."""
    gaps = [float(g) for g in gaps if np.isfinite(g)]
    if not gaps:
        return math.nan, math.nan, math.nan, []
    mean = float(np.mean(gaps))
    sd = float(np.std(gaps, ddof=1)) if len(gaps) > 1 else 0.0
    return mean, sd, max(mean + z * sd, (1 + MIN_REL) * mean), gaps


def _y_only(y: np.ndarray) -> np.ndarray:
    out = np.zeros((y.shape[0], 3))
    out[:, 1] = y
    return out
