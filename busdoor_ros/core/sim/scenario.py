"""Scenario -> a simulated Ventura-style recording (portal, left, right; x/y/z in g) + truth."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import scipy.signal

from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.recording import G_MS2, Recording
from busdoor_ros.core.sensor_chain import measure_g
from busdoor_ros.core.sim.body import PortalMotion, portal_motion, portal_y_psd_model
from busdoor_ros.core.sim.door import LEAVES, Effect, LeafParams, respond
from busdoor_ros.core.sim.road import class_roughness_m3

# left 3 % below, right 3 % above (thesis: "approximately 10 Hz" in both; coupled_leaf needs
# a difference between the leaves to show at all)
DETUNE_REL = 0.03
PREROLL_S = 2.0  # door settles from the periodic excitation's tail (time constant 0.24 s)
DISTURBANCE_BAND_HZ = (2.0, 30.0)  # unmeasured forces: gusts, steps, the latch's knocks
EXCITATION_BAND_HZ = (0.5, 5.0)


def default_leaves() -> dict[str, LeafParams]:
    """The thesis leaf (core.thesis: m = 80 kg, k = 344531.52 N/m, c = 670 N s/m, f0 = 10.44 Hz)
    with f0 -/+ 3 %."""
    thesis = LeafParams()
    return {
        leaf: LeafParams(
            thesis.m_kg, thesis.k_n_per_m * (1 + sign * DETUNE_REL) ** 2, thesis.c_ns_per_m
        )
        for leaf, sign in zip(LEAVES, (-1, 1), strict=True)
    }


@dataclass
class Scenario:
    """One test drive. Units in the names; accelerations of the sensors come out in g.

    base_accel_ms2: external portal acceleration at fs_hz, gravity and mean removed; 1-D (y only)
      or (n, 3) x/y/z. It replaces the road + body model and is used verbatim as portal y; its
      length sets the recording's length (duration_s is then ignored).
    tonal_portal: (freq_hz, amplitude_ms2) pairs added to the portal y excitation (random phase),
      e.g. a line near f0 to stress estimators; the door sees it through the portal.
    disturbance_rel: forces nobody measures (wind, passengers leaning, the latch, the other
      leaf's hardware): an independent band-limited random force on each leaf
      (DISTURBANCE_BAND_HZ), scaled so that the linear leaf's y response to it alone is this
      share (rms) of its response to the portal alone. The portal does not see it.
    The sensor chain, in a real logger's order: the element reads the motion plus white noise
    (noise_g, times noise_axes_rel per axis x/y/z: MEMS axes differ by 1.5-2 x), saturates
    (the reading-stage effects, sensor_clipping), the sensor's own digital low-pass
    (lowpass_hz: 4th-order Butterworth, causal; None = none) filters it, and the word rounds it
    to quantum_g (full range / 2^bits). Without a low-pass the word comes before the clip, as a
    logger that clips its stored words.
    """

    duration_s: float = 52.836
    fs_hz: float = 256.0
    road_class: str = "C"
    speed_kmh: float = 40.0
    body_f_hz: float = 1.7
    body_zeta: float = 0.2
    lateral_gain: float = 0.3  # portal y (roll) per vertical bounce, same road statistics
    longitudinal_gain: float = 0.1  # portal x per vertical bounce
    leaves: dict[str, LeafParams] = field(default_factory=default_leaves)
    noise_g: float = 0.002
    quantum_g: float = 1.0 / 1024  # 12-bit converter over +-2 g
    effects: tuple[Effect, ...] = ()
    base_accel_ms2: np.ndarray | None = None
    tonal_portal: tuple[tuple[float, float], ...] = ()
    disturbance_rel: float = 0.0
    noise_axes_rel: tuple[float, float, float] = (1.0, 1.0, 1.0)
    lowpass_hz: float | None = None

    def validate(self) -> None:
        def need(ok: bool, what: str) -> None:
            if not ok:
                raise ParameterError(f"Scenario: {what}")

        need(self.fs_hz > 0, f"fs_hz must be > 0, got {self.fs_hz}")
        need(
            self.base_accel_ms2 is not None or self.duration_s * self.fs_hz >= 16,
            f"duration_s * fs_hz must give >= 16 samples, got {self.duration_s} s",
        )
        class_roughness_m3(self.road_class)
        need(self.speed_kmh > 0, f"speed_kmh must be > 0, got {self.speed_kmh}")
        need(
            0 < self.body_f_hz < self.fs_hz / 2,
            f"body_f_hz must be in (0, fs/2), got {self.body_f_hz}",
        )
        need(self.body_zeta > 0, f"body_zeta must be > 0, got {self.body_zeta}")
        need(self.noise_g >= 0 and self.quantum_g >= 0, "noise_g and quantum_g must be >= 0")
        need(self.disturbance_rel >= 0 and math.isfinite(self.disturbance_rel),
             f"disturbance_rel must be finite and >= 0, got {self.disturbance_rel}")
        need(len(self.noise_axes_rel) == 3 and all(
            math.isfinite(r) and r >= 0 for r in self.noise_axes_rel),
             f"noise_axes_rel must be 3 finite numbers >= 0 (x, y, z), got {self.noise_axes_rel}")
        need(self.lowpass_hz is None or 0 < self.lowpass_hz < self.fs_hz / 2,
             f"lowpass_hz must be in (0, fs/2 = {self.fs_hz / 2:g}), got {self.lowpass_hz}")
        need(set(self.leaves) == set(LEAVES), f"leaves must be {LEAVES}, got {sorted(self.leaves)}")
        for freq, amp in self.tonal_portal:
            need(0 < freq < self.fs_hz / 2, f"tonal_portal frequency {freq} Hz not in (0, fs/2)")
            need(math.isfinite(amp), f"tonal_portal amplitude {amp} not finite")


@dataclass
class Truth:
    """What the simulator knows and an estimator should find."""

    leaves: dict[str, LeafParams]
    f0_hz: dict[str, float]
    zeta: dict[str, float]
    effects: tuple[Effect, ...]
    excitation_hz: float  # dominant portal y frequency in 0.5-5 Hz (model peak, else Welch peak)
    excitation_freq_hz: np.ndarray  # Welch PSD of the clean portal y acceleration
    excitation_psd: np.ndarray  # (m/s^2)^2 / Hz
    excitation_model_psd: np.ndarray | None  # the road + body model's expected PSD (None: external)
    time_s: np.ndarray
    portal_accel_ms2: np.ndarray  # clean portal y
    door_accel_ms2: dict[str, np.ndarray]  # clean leaf y (absolute)
    z_m: dict[str, np.ndarray]  # leaf displacement relative to the portal
    v_m_per_s: dict[str, np.ndarray]
    seed: int
    integrator: str  # 'exact' or 'rk4'
    n_substeps: int


@dataclass
class SimResult:
    recording: Recording  # units 'g', sensors portal/left/right
    truth: Truth


def simulate(scenario: Scenario, seed: int) -> SimResult:
    """Simulate the drive; the same scenario and seed give the same numbers."""
    scenario.validate()
    rng = np.random.default_rng(seed)
    fs = float(scenario.fs_hz)
    pre = 0
    if scenario.base_accel_ms2 is None:
        n = int(round(scenario.duration_s * fs))
        motion = portal_motion(
            n,
            fs,
            scenario.road_class,
            scenario.speed_kmh,
            scenario.body_f_hz,
            scenario.body_zeta,
            scenario.lateral_gain,
            scenario.longitudinal_gain,
            rng,
        )
        pre = min(n, int(round(PREROLL_S * fs)))  # the synthesis is periodic: wrap its tail
    else:
        motion = _external_motion(scenario.base_accel_ms2)
        n = motion.y_ms2.size
    # pre-roll (and, for the periodic synthesis, as much post-roll): the door settles, and a
    # measurement delay reads samples from before / after the record
    post = pre
    t_ext = (np.arange(-pre, n + post)) / fs
    if pre:
        base_ext = np.concatenate([motion.y_ms2[n - pre :], motion.y_ms2, motion.y_ms2[:post]])
    else:
        base_ext = motion.y_ms2
    if scenario.tonal_portal:
        base_ext = base_ext.copy()
        for freq, amp in scenario.tonal_portal:
            base_ext += amp * np.sin(2 * np.pi * freq * t_ext + rng.uniform(0, 2 * np.pi))
    force = unmeasured_force(base_ext, fs, scenario.leaves, scenario.disturbance_rel, seed)
    door = respond(
        base_ext, fs, scenario.leaves, tuple(scenario.effects), t0_s=-pre / fs, duration_s=n / fs,
        force_n=force,
    )
    sl = slice(pre, pre + n)
    portal_y = base_ext[sl]
    door_y = {leaf: door.accel_ms2[leaf][sl] for leaf in LEAVES}
    time_s = np.arange(n) / fs
    ext = lambda x: np.concatenate([x[n - pre:], x, x[:post]]) if pre else x  # noqa: E731
    mx, mz = ext(motion.x_ms2), ext(motion.z_ms2) + G_MS2
    clean = {"portal": np.column_stack([mx, base_ext, mz])}
    for leaf in LEAVES:
        clean[leaf] = np.column_stack([mx, door.accel_ms2[leaf], mz])
    measurement = [e for e in scenario.effects if e.spec.kind == "measurement"]
    for e in measurement:  # the sensors' own errors on the clean motion (delay, tilt)
        if e.spec.stage == "clean":
            clean = e.spec.measure(clean, e.params, fs, e.leaves)
    clean = {s: v[sl] for s, v in clean.items()}
    noise_g = scenario.noise_g * np.asarray(scenario.noise_axes_rel, dtype=np.float64)
    word_first = scenario.lowpass_hz is None
    quantum = scenario.quantum_g if word_first else 0.0
    accel_g = {s: measure_g(v, noise_g, quantum, rng) for s, v in clean.items()}
    for e in measurement:  # ... and on the readings (saturation)
        if e.spec.stage == "reading":
            accel_g = e.spec.measure(accel_g, e.params, fs, e.leaves)
    if not word_first:
        accel_g = {s: lowpass_word(v, scenario.lowpass_hz, fs, scenario.quantum_g)
                   for s, v in accel_g.items()}
    rec = Recording(time_s, accel_g, "g", f"sim(seed={seed})")
    freq, psd = scipy.signal.welch(portal_y, fs=fs, nperseg=min(n, int(16 * fs)))
    model_psd = None
    if scenario.base_accel_ms2 is None:
        model_psd = portal_y_psd_model(
            freq,
            scenario.road_class,
            scenario.speed_kmh,
            scenario.body_f_hz,
            scenario.body_zeta,
            scenario.lateral_gain,
        )
    excitation_hz = _excitation_hz(scenario, freq, psd)
    truth = Truth(
        leaves=dict(scenario.leaves),
        f0_hz={leaf: p.f0_hz for leaf, p in scenario.leaves.items()},
        zeta={leaf: p.zeta for leaf, p in scenario.leaves.items()},
        effects=tuple(scenario.effects),
        excitation_hz=excitation_hz,
        excitation_freq_hz=freq,
        excitation_psd=psd,
        excitation_model_psd=model_psd,
        time_s=time_s,
        portal_accel_ms2=portal_y,
        door_accel_ms2=door_y,
        z_m={leaf: door.z_m[leaf][sl] for leaf in LEAVES},
        v_m_per_s={leaf: door.v_m_per_s[leaf][sl] for leaf in LEAVES},
        seed=seed,
        integrator=door.method,
        n_substeps=door.n_substeps,
    )
    return SimResult(rec, truth)


def unmeasured_force(base_ms2: np.ndarray, fs_hz: float, leaves: dict[str, LeafParams],
                     rel: float, seed: int) -> dict[str, np.ndarray] | None:
    """Per leaf an independent band-limited Gaussian force (N) whose linear response is `rel`
    (rms) of that leaf's response to the portal alone; None when rel is 0. Its own random
    stream (seed, 1): the rest of the recording is the same with and without it."""
    if rel <= 0:
        return None
    rng = np.random.default_rng([seed, 1])
    lo, hi = DISTURBANCE_BAND_HZ
    sos = scipy.signal.butter(2, [lo, min(hi, 0.45 * fs_hz)], "bandpass", fs=fs_hz,
                              output="sos")
    raw = {leaf: scipy.signal.sosfilt(sos, rng.standard_normal(base_ms2.size)) for leaf in LEAVES}
    by_base = respond(base_ms2, fs_hz, leaves).accel_ms2
    by_force = respond(np.zeros_like(base_ms2), fs_hz, leaves, force_n=raw).accel_ms2
    return {leaf: raw[leaf] * rel * _rms(by_base[leaf]) / max(_rms(by_force[leaf]), 1e-300)
            for leaf in LEAVES}


def lowpass_word(reading_g: np.ndarray, lowpass_hz: float, fs_hz: float,
                 quantum_g: float) -> np.ndarray:
    """The sensor's digital low-pass (causal, started at rest on the first reading: gravity
    gives no transient), then its word (multiples of quantum_g; 0 = none)."""
    sos = scipy.signal.butter(4, lowpass_hz, fs=fs_hz, output="sos")
    zi = scipy.signal.sosfilt_zi(sos)[:, :, None] * reading_g[0][None, None, :]
    out = scipy.signal.sosfilt(sos, reading_g, axis=0, zi=zi)[0]
    return np.round(out / quantum_g) * quantum_g if quantum_g > 0 else out


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _excitation_hz(scenario: Scenario, freq: np.ndarray, psd: np.ndarray) -> float:
    """Peak of the portal y spectrum in 0.5-5 Hz: of the model when it is known (the realisation's
    Welch peak scatters across the broad bounce peak), else of the Welch PSD."""
    lo, hi = EXCITATION_BAND_HZ
    if scenario.base_accel_ms2 is None and not scenario.tonal_portal:
        fine = np.linspace(lo, hi, 4501)
        model = portal_y_psd_model(
            fine,
            scenario.road_class,
            scenario.speed_kmh,
            scenario.body_f_hz,
            scenario.body_zeta,
            scenario.lateral_gain,
        )
        return float(fine[np.argmax(model)])
    band = (freq >= lo) & (freq <= hi)
    return float(freq[band][np.argmax(psd[band])]) if band.any() else float("nan")


def _external_motion(base: np.ndarray) -> PortalMotion:
    base = np.asarray(base, dtype=np.float64)
    if base.ndim == 1:
        zeros = np.zeros_like(base)
        motion = PortalMotion(zeros, base, zeros)
    elif base.ndim == 2 and base.shape[1] == 3:
        motion = PortalMotion(base[:, 0], base[:, 1], base[:, 2])
    else:
        raise ParameterError(f"base_accel_ms2 must be (n,) or (n, 3), got shape {base.shape}")
    if motion.y_ms2.size < 16 or not np.all(np.isfinite(base)):
        raise ParameterError("base_accel_ms2 needs >= 16 finite samples")
    return motion


def resample_base(
    accel_ms2: np.ndarray,
    fs_in_hz: float,
    fs_out_hz: float = 256.0,
    highpass_hz: float | None = None,
) -> np.ndarray:
    """External acceleration (n,) or (n, 3) -> fs_out_hz, mean (and with it gravity) removed.

    Polyphase resampling (scipy.signal.resample_poly, its anti-alias FIR) at the rational ratio
    fs_out / fs_in, e.g. 500 Hz -> 256 Hz is up 64, down 125. highpass_hz optionally removes
    quasi-static content (cornering, braking) with a zero-phase 2nd-order Butterworth.
    """
    a = np.asarray(accel_ms2, dtype=np.float64)
    if a.ndim not in (1, 2) or a.shape[0] < 16 or not np.all(np.isfinite(a)):
        raise ParameterError(f"resample_base: need >= 16 finite samples, got shape {a.shape}")
    if not (fs_in_hz > 0 and fs_out_hz > 0):
        raise ParameterError(f"resample_base: rates must be > 0, got {fs_in_hz}, {fs_out_hz}")
    ratio = Fraction(fs_out_hz / fs_in_hz).limit_denominator(1000)
    a = a - a.mean(axis=0)
    out = scipy.signal.resample_poly(a, ratio.numerator, ratio.denominator, axis=0)
    if highpass_hz:
        if not 0 < highpass_hz < fs_out_hz / 2:
            raise ParameterError(f"resample_base: highpass_hz {highpass_hz} not in (0, fs/2)")
        sos = scipy.signal.butter(2, highpass_hz, "highpass", fs=fs_out_hz, output="sos")
        out = scipy.signal.sosfiltfilt(sos, out, axis=0)
    return out


def read_floor_csv(
    path, fs_in_hz: float = 500.0, fs_out_hz: float = 256.0, highpass_hz: float | None = None
) -> np.ndarray:
    """A bus floor recording ('x y z' header, m/s^2, gravity on z) -> (n, 3) base at fs_out_hz.

    Our choice of axes: the file's y (horizontal, across the bus on these boards) drives the door
    as portal y; x and z are kept as portal x and vertical.
    """
    try:
        data = np.loadtxt(path, skiprows=1, dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as exc:
        raise ParameterError(f"{path}: cannot read floor accelerations ({exc})") from None
    if data.shape[1] != 3:
        raise ParameterError(f"{path}: expected 3 columns x y z, got {data.shape[1]}")
    return resample_base(data, fs_in_hz, fs_out_hz, highpass_hz)
