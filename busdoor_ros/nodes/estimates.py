"""Core results -> busdoor_interfaces messages (typed, stamped estimates).

One function per message, so every node fills a message the same way: a value the core does
not have is NaN (an interval: NaN, NaN), never a made-up number.
"""

from __future__ import annotations

import math

import numpy as np
from busdoor_interfaces.msg import GapDiagnosis, ModalEstimate, ModelInfo, Spectrum

NAN = math.nan
NAN2 = (NAN, NAN)


def _f(value) -> float:
    return NAN if value is None else float(value)


def _pair(ci) -> tuple[float, float]:
    return NAN2 if ci is None else (float(ci[0]), float(ci[1]))


def modal_estimate(stamp, frame: str, est) -> ModalEstimate:
    """A core.modal DoorEstimate (NaN where it has no value)."""
    msg = ModalEstimate()
    msg.header.stamp, msg.header.frame_id = stamp, frame
    msg.sensor, msg.mode, msg.method = est.sensor, est.mode, est.method
    msg.window_s, msg.fs_hz = float(est.window_s), float(est.fs_hz)
    msg.f0_hz, msg.f0_hz_ci95 = _f(est.f0_hz), _pair(est.f0_hz_ci95)
    msg.zeta, msg.zeta_ci95 = _f(est.zeta), _pair(est.zeta_ci95)
    msg.delay_s, msg.delay_s_ci95 = _f(est.delay_s), _pair(est.delay_s_ci95)
    msg.excitation_hz = _f(est.excitation_hz)
    msg.excitation_hz_band = _pair(est.excitation_hz_ci95)
    msg.rms_ms2, msg.snr = _f(est.rms_ms2), _f(est.snr)
    msg.gof_stat, msg.gof_p = _f(est.gof_stat), _f(est.gof_p)
    msg.quality, msg.reason = est.quality, est.reason
    return msg


def spectrum(stamp, frame: str, sensor: str, spec) -> Spectrum:
    """A core.dsp Spectrum: PSD and, with a reference, |transmissibility| per bin."""
    msg = Spectrum()
    msg.header.stamp, msg.header.frame_id = stamp, frame
    msg.sensor = sensor
    msg.freq_hz = np.asarray(spec.freq_hz, dtype=np.float64)
    msg.psd_m2s4_per_hz = np.asarray(spec.psd, dtype=np.float64)
    trans = spec.transmissibility
    if trans is not None:
        msg.transmissibility_abs = np.abs(trans).astype(np.float64)
    return msg


def gap_diagnosis(stamp, frame: str, diag) -> GapDiagnosis:
    """A core.gap Diagnosis; verdict, floor and unexplained share where the core has them."""
    msg = GapDiagnosis()
    msg.header.stamp, msg.header.frame_id = stamp, frame
    msg.verdict = str(getattr(diag, "verdict", "") or "")
    msg.effect, msg.baseline = diag.effect, diag.baseline
    msg.gap_before, msg.gap_after = float(diag.gap_before), float(diag.gap_after)
    msg.gap_floor = _f(getattr(diag, "gap_floor", getattr(diag, "floor", None)))
    msg.unexplained_share = _f(getattr(diag, "unexplained_share", None))
    msg.effects = [c.name for c in diag.ranking]
    msg.effect_gaps = [float(c.gap) for c in diag.ranking]
    bands = [w for w in diag.where if w["kind"] == "band"]
    msg.band_hz = _pair(bands[0]["range"]) if bands else NAN2
    msg.band_share = float(bands[0]["share"]) if bands else NAN
    msg.window_s = float(diag.split.n_samples / diag.split.fs_hz)
    return msg


def model_info(
    stamp, sensor: str, model, props, mode: str, twin: tuple[float, float] | None
) -> ModelInfo:
    """A core.models LinearModel with its ModalProperties; twin = (f0_hz, zeta) or None."""
    msg = ModelInfo()
    msg.header.stamp, msg.sensor = stamp, sensor
    msg.model, msg.mode = model.kind, mode
    scalars = {k: float(v) for k, v in model.params.items() if np.ndim(v) == 0}
    msg.param_names, msg.param_values = list(scalars), list(scalars.values())
    msg.coords = list(props.coords)
    for name in ("f0_hz", "zeta", "pole_f0_hz", "pole_zeta"):
        setattr(msg, name, np.asarray(getattr(props, name), dtype=np.float64))
    msg.classical_damping = bool(props.classical)
    msg.twin = twin is not None
    msg.twin_f0_hz, msg.twin_zeta = twin if twin is not None else NAN2
    return msg
