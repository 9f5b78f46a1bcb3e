"""One analysis window -> one door estimate: signal checks, SDOF fit, excitation, levels.

Pure function of the window's samples and the configuration, so the node and the CLI (which
both reach it through modal.analyzer.Analyzer) give the same numbers for the same data.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from busdoor_ros.core.dsp import Spectrum, half_power_band, parabolic_peak, smoothed_spectrum
from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.modal.fit import FitResult, fit_transmissibility, fit_whittle
from busdoor_ros.core.modal.sdof import TWO_PI, transmissibility
from busdoor_ros.core.quality import held_reason
from busdoor_ros.core.recording import G_MS2

# Quality flags, from best to worst. 'suspect': the fitted model fails its goodness-of-fit test
# on the window, so the estimate and its interval may be biased.
GOOD, UNCERTAIN, SUSPECT, NO_SIGNAL, FAULT = "good", "uncertain", "suspect", "no-signal", "fault"


@dataclass(frozen=True)
class AnalyzerConfig:
    """Every knob of the analysis (node parameters and CLI options map onto these)."""

    sensors: tuple[str, ...] = ("portal", "left", "right")
    reference: str = "portal"  # '' = output-only for every door sensor
    axis: str = "y"
    window_s: float = 60.0
    hop_s: float = 1.0
    min_window_s: float = 20.0  # no estimate before this much data is in the window
    fs_hz: float = 0.0  # 0 = derive from the stamps
    highpass_hz: float = 0.3  # removes gravity and drift
    highpass_order: int = 4
    bandpass_hz: tuple[float, float] | None = None  # optional extra band-pass (low, high)
    bandpass_order: int = 4
    decimate: int = 1  # >1: anti-alias low-pass, then keep every n-th sample
    # Where the eigenfrequency may be; AUTO_BAND: [AUTO_LO_HZ, AUTO_TOP_REL fs], the dominant
    # resonance of the transmissibility at any rate (the thesis' doors: 5-20 Hz, a prior
    # given with --search-band, not a wall).
    search_band_hz: tuple[float, float] = (0.0, 0.0)
    fit_band_rel: float = 0.35  # fit over f0_init * (1 -/+ this), widened for high damping
    excitation_band_hz: tuple[float, float] = (0.5, 5.0)
    noise_band_rel: tuple[float, float] = (0.6, 0.9)  # of Nyquist (or the band-pass' top):
    #                                                   white sensor noise level
    # How the portal acceleration behaves between samples, for the sampled transmissibility:
    # 'continuous' (band-limited: real sensors with anti-alias filters) or 'foh' (linear between
    # samples, as in our simulator's exact integration; H is then scaled by sinc^2(pi f / fs)).
    input_model: str = "continuous"
    spectrum_resolution_hz: float = 0.125  # Daniell smoothing: initial guesses, excitation
    #                                        peak and the published spectrum
    spectrum_max_hz: float = 30.0
    max_gap_fraction: float = 0.02
    # Saturation is what it looks like: flat tops (the window's extreme value reached in at
    # least FLAT_TOP_RUNS separate runs) or |a| at the sensor's full scale when it is known.
    clip_level_ms2: float = 0.0  # the sensor's full scale, m/s^2 (0 = unknown: flat tops only)
    max_clip_fraction: float = 0.001
    # |a| beyond spike_level_ms2 cannot come from a door accelerometer on a bus (a glitch,
    # e.g. a 500 g one-sample spike): the sample is treated as missing (counted), so its
    # broadband energy does not drown the spectrum ("no excitation") or the fit. 16 g: four
    # times the widest door sensor range we know of, far beyond any door's motion.
    spike_level_ms2: float = 16.0 * G_MS2
    max_stuck_fraction: float = 0.5  # share of zero sample-to-sample steps of a dead sensor
    min_snr: float = 3.0  # search-band power / noise floor below this: no excitation
    max_zeta: float = 0.3  # fitted damping above this: no resonance (door held?)
    max_rel_se_f0: float = 0.01  # wider than this: quality 'uncertain'
    max_rel_se_zeta: float = 0.3
    # Goodness of fit: 'suspect' when the p value is below gof_alpha AND the statistic (misfit
    # F over its mean under the fitted model, a parametric bootstrap: ~1 or below when the
    # model fits, 0.1-1.6 on simulated windows of 0.0002-0.05 g noise and 20-120 s) exceeds
    # gof_min_stat; a 3-12 ms delay left out gives 20-50, a second mode of 3 % weight 10-13.
    gof_alpha: float = 1e-3
    gof_min_stat: float = 3.0
    max_delay_s: float = 0.05  # |door - portal delay| a fit may find (beyond: suspect)
    fit_delay: bool = True  # False: delay held at 0, the estimator before delays were modelled

    def __post_init__(self) -> None:
        def check(ok: bool, name: str, why: str) -> None:
            if not ok:
                raise ParameterError(f"analyzer parameter {name} = {getattr(self, name)!r}: {why}")

        check(len(self.sensors) > 0, "sensors", "need at least one sensor")
        check(
            self.reference == "" or self.reference in self.sensors,
            "reference",
            "must be '' (output-only) or one of sensors",
        )
        check(self.axis in ("x", "y", "z"), "axis", "must be x, y or z")
        check(self.window_s > 0, "window_s", "must be > 0")
        check(0 < self.hop_s <= self.window_s, "hop_s", "must be in (0, window_s]")
        check(0 < self.min_window_s <= self.window_s, "min_window_s", "must be in (0, window_s]")
        check(self.fs_hz >= 0, "fs_hz", "must be >= 0 (0 = from the stamps)")
        check(self.highpass_hz >= 0, "highpass_hz", "must be >= 0 (0 = off)")
        for name in ("search_band_hz", "excitation_band_hz", "bandpass_hz"):
            band = getattr(self, name)
            check(band is None and name == "bandpass_hz" or len(band) == 2, name,
                  "needs [low, high]")  # fmt: skip
        if self.bandpass_hz is not None:
            check(0 <= self.bandpass_hz[0] < self.bandpass_hz[1], "bandpass_hz",
                  "needs 0 <= low < high")  # fmt: skip
        lo, hi = self.search_band_hz
        check((lo, hi) == AUTO_BAND or 0 < lo < hi, "search_band_hz",
              "needs 0 < low < high, or [0, 0] for the automatic band")  # fmt: skip
        elo, ehi = self.excitation_band_hz
        check(0 < elo < ehi, "excitation_band_hz", "needs 0 < low < high")
        check(0 < self.fit_band_rel < 1, "fit_band_rel", "must be in (0, 1)")
        check(self.decimate >= 1, "decimate", "must be >= 1")
        check(0 <= self.max_gap_fraction < 1, "max_gap_fraction", "must be in [0, 1)")
        check(self.clip_level_ms2 >= 0, "clip_level_ms2", "must be >= 0 (0 = unknown)")
        check(
            self.spike_level_ms2 > self.clip_level_ms2, "spike_level_ms2", "must exceed clip level"
        )
        check(self.input_model in ("continuous", "foh"), "input_model", "continuous or foh")
        check(0 < self.gof_alpha < 1, "gof_alpha", "must be in (0, 1)")
        check(self.gof_min_stat >= 1, "gof_min_stat", "must be >= 1 (its value under the model)")
        check(self.max_delay_s > 0, "max_delay_s", "must be > 0")

    @property
    def doors(self) -> tuple[str, ...]:
        return tuple(s for s in self.sensors if s != self.reference)


AUTO_BAND = (0.0, 0.0)
AUTO_LO_HZ = 1.0  # below: the high-pass and the window length leave no resonance to fit
AUTO_TOP_REL = 0.4  # of fs: above, the anti-alias filter and the noise band


def search_band(cfg: AnalyzerConfig, fs_hz: float,
                output_only: bool = False) -> tuple[tuple[float, float], str]:
    """(band in Hz, note): the configured band, or the automatic one; a band past Nyquist is
    clipped to AUTO_TOP_REL fs and the note says so. Output-only, the automatic band starts
    above the excitation band: without the portal a door PSD's road peak is no resonance."""
    top = AUTO_TOP_REL * fs_hz
    lo, hi = cfg.search_band_hz
    if (lo, hi) == AUTO_BAND:
        auto_lo = max(AUTO_LO_HZ, cfg.excitation_band_hz[1]) if output_only else AUTO_LO_HZ
        if cfg.bandpass_hz is not None:  # nothing to find where the band-pass removed it
            return (max(auto_lo, cfg.bandpass_hz[0]), min(top, cfg.bandpass_hz[1])), ""
        return (auto_lo, top), ""
    if hi <= fs_hz / 2.0:
        return (lo, hi), ""
    if lo >= top:
        return (AUTO_LO_HZ, top), (
            f"search band {lo:g}-{hi:g} Hz lies above Nyquist ({fs_hz / 2:g} Hz at "
            f"{fs_hz:g} Hz): searched {AUTO_LO_HZ:g}-{top:.3g} Hz instead")
    return (lo, top), (f"search band {lo:g}-{hi:g} Hz crosses Nyquist ({fs_hz / 2:g} Hz at "
                       f"{fs_hz:g} Hz): clipped to {lo:g}-{top:.3g} Hz")


@dataclass
class Mode:
    """A resonance of the smoothed transmissibility (door PSD when output-only)."""

    f0_hz: float
    zeta: float  # from the half-power width of the smoothed peak (a descriptor)
    share: float  # its peak height over the sum of the listed peaks' heights


MAX_MODES = 4
MODE_PROMINENCE = 4.0  # a peak this many times above the valleys beside it (6 dB) is a mode
MODE_MIN_HEIGHT_REL = 0.1  # ... and at least this share of the highest peak's height
MODE_SEPARATION = 2.0  # ... and this many half-power bandwidths from every taller one


def find_modes(freq_hz, shape, band, min_coherence=None, coherence=None) -> list[Mode]:
    """The resonances in band, highest first (at most MAX_MODES): local maxima of `shape`
    standing MODE_PROMINENCE above the lower of the deepest valleys to the next higher peak on
    either side; bins with coherence below min_coherence are not peaks (noise over noise)."""
    sel = np.flatnonzero((freq_hz >= band[0]) & (freq_hz <= band[1]))
    if sel.size < 3:
        return []
    v = shape[sel]
    ok = np.ones(v.size, dtype=bool)
    if coherence is not None and min_coherence is not None:
        ok = coherence[sel] >= min_coherence
    inner = np.flatnonzero(ok[1:-1] & (v[1:-1] > v[:-2]) & (v[1:-1] >= v[2:])) + 1
    if inner.size == 0:
        return []
    # only peaks tall enough to be listed need their valleys (a noisy spectrum has hundreds)
    peaks = inner[v[inner] >= MODE_MIN_HEIGHT_REL * v[inner].max()]
    found = []
    for i in peaks:
        left = v[:i][::-1]
        higher = np.flatnonzero(left > v[i])
        lmin = left[: higher[0]].min() if higher.size else left.min()
        right = v[i + 1:]
        higher = np.flatnonzero(right > v[i])
        rmin = right[: higher[0]].min() if higher.size else right.min()
        if v[i] >= MODE_PROMINENCE * max(lmin, rmin, 1e-300):
            found.append(int(sel[i]))
    modes, heights = [], []
    for i in sorted(found, key=lambda i: -shape[i]):
        f0 = parabolic_peak(freq_hz, shape, i)
        h_lo, h_hi = half_power_band(freq_hz, shape, i)
        # a wiggle on a taller peak's flank (a noisy estimate) is no mode of its own
        if any(abs(f0 - m.f0_hz) < MODE_SEPARATION * 2 * m.zeta * m.f0_hz for m in modes):
            continue
        modes.append(Mode(f0, float((h_hi - h_lo) / (2.0 * f0)), 0.0))
        heights.append(float(shape[i]))
        if len(modes) == MAX_MODES:
            break
    total = sum(heights) or 1.0
    return [Mode(m.f0_hz, m.zeta, h / total) for m, h in zip(modes, heights, strict=True)]


@dataclass
class ChannelWindow:
    """One sensor's samples in a window on the common time grid (m/s^2)."""

    filtered: np.ndarray  # high-passed (and band-passed / decimated) axis acceleration
    raw: np.ndarray  # as received; gap and NaN slots hold a neighbour's value
    valid: np.ndarray  # bool: a real, finite sample
    clipped: np.ndarray  # bool: |raw| at the configured full scale


@dataclass
class DoorEstimate:
    """What the analyzer says about one door sensor at window end t_end_s.

    f0_hz / zeta / excitation_hz are None when quality is 'no-signal' or 'fault'; `reason` says
    why. CIs are 95 % intervals; rms/peak are of the filtered axis acceleration in m/s^2.
    """

    sensor: str
    t_end_s: float
    window_s: float
    mode: str  # 'reference' (portal as input) | 'output-only'
    method: str
    quality: str
    reason: str = ""
    f0_hz: float | None = None
    f0_hz_ci95: tuple[float, float] | None = None
    zeta: float | None = None
    zeta_ci95: tuple[float, float] | None = None
    excitation_hz: float | None = None
    excitation_hz_ci95: tuple[float, float] | None = None
    delay_s: float | None = None  # door minus portal sensor delay (s; > 0: the door lags)
    delay_s_ci95: tuple[float, float] | None = None
    gof_stat: float | None = None  # goodness-of-fit statistic of the fit (~1 when it fits)
    gof_p: float | None = None  # its p value; below gof_alpha the quality is 'suspect'
    rms_ms2: float | None = None
    peak_ms2: float | None = None
    snr: float | None = None
    # resonances seen: the reported one first (with the fit's f0 and zeta), then by height
    modes: list[Mode] = field(default_factory=list)
    search_band_hz: tuple[float, float] | None = None  # the band searched (automatic, clipped)
    fs_hz: float = 0.0
    n_samples: int = 0
    spectrum: Spectrum | None = field(default=None, repr=False)

    @property
    def has_estimate(self) -> bool:
        return self.f0_hz is not None

    def as_dict(self) -> dict:
        out = {k: v for k, v in self.__dict__.items() if k != "spectrum"}
        out["modes"] = [dict(m.__dict__) for m in self.modes]
        for key in ("f0_hz_ci95", "zeta_ci95", "excitation_hz_ci95", "delay_s_ci95"):
            if out[key] is not None:
                out[key] = [float(out[key][0]), float(out[key][1])]
        return out


def check_channel(win: ChannelWindow, fs_hz: float, cfg: AnalyzerConfig) -> tuple[str, str]:
    """(quality, reason) of a sensor's window before any fitting: '' reason when usable."""
    n = win.valid.size
    if n < round(cfg.min_window_s * fs_hz):
        return NO_SIGNAL, f"warming up: {n / fs_hz:.1f} of {cfg.min_window_s:g} s"
    gaps = 1.0 - np.count_nonzero(win.valid) / n
    if gaps > cfg.max_gap_fraction:
        return FAULT, f"too many gaps: {100 * gaps:.1f} % of the window missing or NaN"
    raw = win.raw if gaps == 0 else win.raw[win.valid]
    pinned, where = flat_tops(raw)
    full_scale = np.count_nonzero(win.clipped)
    if full_scale > pinned:
        pinned, where = full_scale, f"at the full scale {cfg.clip_level_ms2:g} m/s^2"
    if pinned > cfg.max_clip_fraction * n:
        return FAULT, f"saturated: {100 * pinned / n:.2f} % of samples pinned {where}"
    held = held_reason(raw, cfg.max_stuck_fraction)
    if held:
        return FAULT, f"sensor {held[0]}: {held[1]}"
    return GOOD, ""


FLAT_TOP_RUNS = 3  # separate runs at the very same extreme value: a ceiling, not a peak


def flat_tops(raw: np.ndarray) -> tuple[int, str]:
    """(samples pinned at a ceiling, where) of a window: the top or bottom value counts as a
    ceiling when at least FLAT_TOP_RUNS separate runs of samples sit exactly on it. A large but
    free peak is reached once; a saturated sensor returns to its rail again and again."""
    pinned, where = 0, ""
    if raw.size < 2:
        return pinned, where
    for value, side in ((raw.max(), "+"), (raw.min(), "-")):
        at = raw == value
        runs = int(np.count_nonzero(at[1:] & ~at[:-1])) + int(at[0])
        if runs >= FLAT_TOP_RUNS:
            pinned += int(np.count_nonzero(at))
            rail = f"at {side}{abs(float(value)):.4g} m/s^2 ({runs} flat tops)"
            where = f"{where} and {rail}" if where else rail
    return pinned, where


@dataclass
class PreparedChannel:
    """A window's per-channel spectra, computed once and shared by every door that uses it."""

    win: ChannelWindow
    quality: str
    reason: str
    freq_hz: np.ndarray | None = None  # DFT bins of the whole window
    dft: np.ndarray | None = None  # rectangular-window DFT of the mean-removed filtered axis
    periodogram: np.ndarray | None = None  # |dft|^2
    noise: float = 0.0  # mean |dft|^2 in the noise band (white sensor noise)

    @property
    def usable(self) -> bool:
        return not self.reason


def prepare_channel(win: ChannelWindow, fs_hz: float, cfg: AnalyzerConfig) -> PreparedChannel:
    quality, reason = check_channel(win, fs_hz, cfg)
    if reason:
        return PreparedChannel(win, quality, reason)
    y = win.filtered
    freq_hz = np.fft.rfftfreq(y.size, 1.0 / fs_hz)
    dft = np.fft.rfft(y - y.mean())
    per = dft.real**2 + dft.imag**2
    # The noise band lies below the top of what the filters pass (Nyquist, or the band-pass).
    top = fs_hz / 2.0 if cfg.bandpass_hz is None else min(fs_hz / 2.0, cfg.bandpass_hz[1])
    sel = (freq_hz >= cfg.noise_band_rel[0] * top) & (freq_hz <= cfg.noise_band_rel[1] * top)
    noise = float(np.mean(per[sel])) if np.any(sel) else 0.0
    return PreparedChannel(win, quality, reason, freq_hz, dft, per, noise)


NOISE_SLIDE_REL = 0.1  # width of the bands searched for the floor, of Nyquist


def noise_level(ch: PreparedChannel, fit_band, fs_hz: float, cfg: AnalyzerConfig) -> float:
    """White noise level E|noise_k|^2 of a channel: the noise band's mean (0.6-0.9 Nyquist),
    unless the resonance's fit band reaches into it (low rates: at 30 Hz a 10 Hz door sits
    there); then the quietest band of NOISE_SLIDE_REL Nyquist outside the fit band, which
    over-states the floor where no band is noise only (a conservative SNR)."""
    freq_hz, per = ch.freq_hz, ch.periodogram
    top = fs_hz / 2.0 if cfg.bandpass_hz is None else min(fs_hz / 2.0, cfg.bandpass_hz[1])
    lo, hi = cfg.noise_band_rel[0] * top, cfg.noise_band_rel[1] * top
    if fit_band[1] < lo or fit_band[0] > hi:
        return ch.noise
    width = NOISE_SLIDE_REL * top
    outside = (freq_hz < fit_band[0]) | (freq_hz > fit_band[1])
    best = ch.noise
    for start in np.arange(0.05 * top, top - width, width / 2):
        sel = outside & (freq_hz >= start) & (freq_hz < start + width)
        if np.count_nonzero(sel) >= 8:
            best = min(best, float(np.mean(per[sel])))
    return best


def _peak_and_half_power(freq_hz, values, band):
    """(sub-bin peak frequency, (low, high) half-power frequencies) of `values` in band."""
    sel = np.flatnonzero((freq_hz >= band[0]) & (freq_hz <= band[1]))
    i = sel[int(np.argmax(values[sel]))]
    return parabolic_peak(freq_hz, values, i), half_power_band(freq_hz, values, i)


def estimate_door(
    sensor: str,
    door: PreparedChannel,
    ref: PreparedChannel | None,
    fs_hz: float,
    t_end_s: float,
    cfg: AnalyzerConfig,
) -> DoorEstimate:
    """Checks, then the reference-based fit (portal usable) or the output-only Whittle fit."""
    n = door.win.valid.size
    base = dict(sensor=sensor, t_end_s=t_end_s, window_s=n / fs_hz, fs_hz=fs_hz, n_samples=n)
    if not door.usable:
        return DoorEstimate(mode="", method="", quality=door.quality, reason=door.reason, **base)
    use_ref = ref is not None and ref.usable
    mode = "reference" if use_ref else "output-only"
    note = "" if use_ref or ref is None else f"reference unusable ({ref.reason}); "

    y = door.win.filtered
    y_ok = y if door.win.valid.all() else y[door.win.valid]
    rms = float(np.sqrt(np.sum(y_ok * y_ok) / y_ok.size))  # no BLAS: its threads stall here
    peak = float(np.max(np.abs(y_ok)))
    bins = int(round(cfg.spectrum_resolution_hz * n / fs_hz))
    spec = smoothed_spectrum(door.dft, n, fs_hz, bins, ref.dft if use_ref else None)
    keep = spec.freq_hz <= cfg.spectrum_max_hz
    published = Spectrum(
        spec.freq_hz[keep],
        spec.psd[keep],
        None if spec.psd_ref is None else spec.psd_ref[keep],
        None if spec.csd is None else spec.csd[keep],
    )
    base.update(rms_ms2=rms, peak_ms2=peak, spectrum=published, mode=mode)

    freq_hz, per_y = door.freq_hz, door.periodogram
    band, band_note = search_band(cfg, fs_hz, output_only=not use_ref)
    note += f"{band_note}; " if band_note else ""
    base["search_band_hz"] = band
    # Initial guess from the Welch transmissibility (or door PSD), then the ML fit.
    shape = np.abs(spec.transmissibility) ** 2 if use_ref else spec.psd
    coherence = spec.coherence if use_ref else None
    modes = find_modes(spec.freq_hz, shape, band, MIN_MODE_COHERENCE, coherence)
    base["modes"] = modes
    if modes:  # the dominant resonance; the others are listed beside it
        f_init = modes[0].f0_hz
        i = int(np.argmin(np.abs(spec.freq_hz - f_init)))
        h_lo, h_hi = half_power_band(spec.freq_hz, shape, i)
    else:
        f_init, (h_lo, h_hi) = _peak_and_half_power(spec.freq_hz, shape, band)
    zeta_init = float(np.clip((h_hi - h_lo) / (2.0 * f_init), 0.01, 0.3))
    rel = max(cfg.fit_band_rel, 6.0 * zeta_init)
    fit_band = (max(band[0], f_init * (1 - rel)), min(band[1], f_init * (1 + rel)))
    noise_y = noise_level(door, fit_band, fs_hz, cfg)
    noise_x = noise_level(ref, fit_band, fs_hz, cfg) if use_ref else 0.0

    in_band = (freq_hz >= band[0]) & (freq_hz <= band[1])
    snr = float(np.mean(per_y[in_band]) / noise_y) if noise_y > 0 else float("inf")
    base["snr"] = snr
    if snr < cfg.min_snr:
        return DoorEstimate(
            method="",
            quality=NO_SIGNAL,
            reason=f"{note}no excitation on {cfg.axis}: search-band power only {snr:.1f} x the "
            "noise floor (bus standing?)",
            **base,
        )
    # Excitation: the portal's dominant low-frequency peak (the door's own when output-only);
    # not reported when the optional band-pass removes the excitation band.
    if cfg.bandpass_hz is None or cfg.bandpass_hz[0] <= cfg.excitation_band_hz[0]:
        exc_psd = spec.psd_ref if use_ref else spec.psd
        exc_hz, exc_ci = _peak_and_half_power(spec.freq_hz, exc_psd, cfg.excitation_band_hz)
        base.update(excitation_hz=exc_hz, excitation_hz_ci95=exc_ci)

    try:
        if use_ref:
            gain = np.sinc(freq_hz / fs_hz) ** 2 if cfg.input_model == "foh" else None
            tau0 = 0.0
            if cfg.fit_delay:
                tau0 = _delay_init_s(spec, f_init, zeta_init, fit_band, 10 * cfg.max_delay_s)
            fit = fit_transmissibility(
                freq_hz,
                ref.dft,
                door.dft,
                f_init,
                zeta_init,
                noise_x,
                noise_y,
                fit_band,
                gain,
                tau0,
                cfg.fit_delay,
            )
        else:
            fit = fit_whittle(freq_hz, per_y, f_init, zeta_init, noise_y, fit_band)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
        return DoorEstimate(method="", quality=UNCERTAIN, reason=f"fit failed: {exc}", **base)

    if fit.zeta > cfg.max_zeta:
        return DoorEstimate(
            method=fit.method,
            quality=NO_SIGNAL,
            reason=f"{note}no resonance in {band[0]:.3g}-{band[1]:.3g} Hz "
            f"(fitted zeta {fit.zeta:.2f} > {cfg.max_zeta:g}; door held?)",
            **base,
        )
    quality, why = _fit_quality(fit, cfg, band)
    if modes:  # the reported resonance first, with the fit's numbers
        base["modes"] = [Mode(fit.f0_hz, fit.zeta, modes[0].share)] + modes[1:]
    if len(modes) > 1:
        why += ("; " if why else "") + "further resonance(s) at " + ", ".join(
            f"{m.f0_hz:.3g} Hz" for m in modes[1:]) + " (listed in modes)"
    return DoorEstimate(
        method=fit.method,
        quality=quality,
        reason=note + why,
        f0_hz=fit.f0_hz,
        f0_hz_ci95=fit.f0_hz_ci95,
        zeta=fit.zeta,
        zeta_ci95=fit.zeta_ci95,
        delay_s=fit.delay_s,
        delay_s_ci95=fit.delay_s_ci95,
        gof_stat=fit.gof_stat,
        gof_p=fit.gof_p,
        **base,
    )


def _delay_init_s(spec: Spectrum, f0_hz, zeta, band, max_delay_s) -> float:
    """Start for the joint delay: the slope of the unwrapped phase of the smoothed
    transmissibility over the initial SDOF across the fit band, weighted by coherence. The
    slope, not the phase itself: the band's first phase is known only modulo 2 pi (a 100 ms
    delay turns it by 4 rad at 6.5 Hz), so the line has its own intercept."""
    sel = (spec.freq_hz >= band[0]) & (spec.freq_hz <= band[1])
    if np.count_nonzero(sel) < 3:
        return 0.0
    f = spec.freq_hz[sel]
    phase = np.unwrap(np.angle(spec.transmissibility[sel] / transmissibility(f, f0_hz, zeta)))
    weight = spec.coherence[sel]
    w = TWO_PI * f
    w_mean = np.sum(weight * w) / max(np.sum(weight), 1e-300)
    p_mean = np.sum(weight * phase) / max(np.sum(weight), 1e-300)
    dw = w - w_mean
    tau = -float(np.sum(weight * dw * (phase - p_mean)) / max(np.sum(weight * dw * dw), 1e-300))
    return float(np.clip(tau, -max_delay_s, max_delay_s))


MIN_MODE_COHERENCE = 0.5  # a transmissibility peak where the door hardly follows the portal
#                          is noise over noise, not a resonance


def _fit_quality(fit: FitResult, cfg: AnalyzerConfig, band) -> tuple[str, str]:
    problems = []
    if not fit.converged:
        problems.append("fit did not converge")
    if not np.isfinite(fit.f0_se_hz) or fit.f0_se_hz > cfg.max_rel_se_f0 * fit.f0_hz:
        problems.append("wide f0 interval")
    if not np.isfinite(fit.zeta_se) or fit.zeta_se > cfg.max_rel_se_zeta * fit.zeta:
        problems.append("wide zeta interval")
    edge = 0.02 * (fit.band_hz[1] - fit.band_hz[0])
    for side, end, dist in (("lower", band[0], fit.f0_hz - fit.band_hz[0]),
                            ("upper", band[1], fit.band_hz[1] - fit.f0_hz)):  # fmt: skip
        if dist >= edge:
            continue
        if abs(fit.band_hz[0 if side == "lower" else 1] - end) <= edge:
            problems.append(f"f0 at the search band's {side} edge ({end:.3g} Hz): move it "
                            "with --search-band LO HI (search_band_hz)")
        else:
            problems.append("f0 at the edge of the fit band")
    misfit = []
    if np.isfinite(fit.gof_p) and fit.gof_p < cfg.gof_alpha and fit.gof_stat > cfg.gof_min_stat:
        misfit.append(
            f"model misfit: goodness-of-fit statistic {fit.gof_stat:.1f} > {cfg.gof_min_stat:g}, "
            f"p = {fit.gof_p:.2g}"
        )
    if fit.delay_s is not None and abs(fit.delay_s) > cfg.max_delay_s:
        misfit.append(f"implausible sensor delay {1e3 * fit.delay_s:.1f} ms")
    if misfit:
        return SUSPECT, "; ".join(misfit + problems)
    return (UNCERTAIN, "; ".join(problems)) if problems else (GOOD, "")


def diagnostic_level(
    est: DoorEstimate, baseline_f0_hz: float, warn_band_rel: float, delay_warn_s: float = 0.002
) -> tuple[str, str]:
    """(level, message) for /diagnostics: 'ERROR' on a fault; 'WARN' when f0 left baseline *
    (1 -/+ warn_band_rel), the door sensor's delay exceeds delay_warn_s, the fit is suspect or
    there is no resonance; else 'OK'."""
    if est.quality == FAULT:
        return "ERROR", f"no estimate: {est.reason}"
    if not est.has_estimate:
        level = "WARN" if est.quality == NO_SIGNAL and "no resonance" in est.reason else "OK"
        return level, f"no estimate: {est.reason}"
    warnings = []
    if baseline_f0_hz > 0 and abs(est.f0_hz - baseline_f0_hz) > warn_band_rel * baseline_f0_hz:
        warnings.append(
            f"f0 {est.f0_hz:.3f} Hz outside {baseline_f0_hz:g} Hz +- {100 * warn_band_rel:g} %"
        )
    if est.delay_s is not None and abs(est.delay_s) > delay_warn_s:
        lags = "lags" if est.delay_s > 0 else "leads"
        warnings.append(
            f"{est.sensor} sensor {lags} the portal by {1e3 * abs(est.delay_s):.1f} ms "
            f"(> {1e3 * delay_warn_s:g} ms)"
        )
    if est.quality == SUSPECT:
        warnings.append(f"suspect fit: {est.reason}")
    if warnings:
        return "WARN", "; ".join(warnings)
    return "OK", f"f0 {est.f0_hz:.3f} Hz, zeta {est.zeta:.4f} ({est.quality})"
