"""Bus body between road and door portal: one bounce mode near 1.7 Hz (thesis ch. 5.1).

The body is a base-excited SDOF on its suspension, so its acceleration spectrum is the road's
acceleration spectrum times T_b(f) = (1 + i 2 zeta r) / (1 - r^2 + i 2 zeta r), r = f / f_b.
The portal's y (door-normal) motion comes from roll of the body, excited by the difference of the
two wheel tracks: we draw it as an independent road realisation through the same mode, scaled by
lateral_gain; z (vertical) is the bounce response to another realisation, x (longitudinal, pitch)
a small share of the bounce. The tyre's contact patch low-passes the road input (first order
at v / CONTACT_LENGTH_M). Periodic synthesis in the frequency domain: the signals wrap
seamlessly, which lets the door simulation start in steady state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from busdoor_ros.core.sim.road import gaussian_spectrum, road_psd_m2_per_hz

CONTACT_LENGTH_M = 0.25  # tyre patch: averages out road wavelengths shorter than this


@dataclass
class PortalMotion:
    """Portal accelerations (m/s^2, gravity excluded) along x, y, z."""

    x_ms2: np.ndarray
    y_ms2: np.ndarray
    z_ms2: np.ndarray


def body_transmissibility(freq_hz: np.ndarray, body_f_hz: float, body_zeta: float) -> np.ndarray:
    r = np.asarray(freq_hz, dtype=np.float64) / body_f_hz
    return (1 + 2j * body_zeta * r) / (1 - r**2 + 2j * body_zeta * r)


def portal_y_psd_model(
    freq_hz: np.ndarray,
    road_class: str,
    speed_kmh: float,
    body_f_hz: float,
    body_zeta: float,
    lateral_gain: float,
) -> np.ndarray:
    """Expected one-sided PSD of the portal y acceleration, (m/s^2)^2 / Hz."""
    return (
        road_psd_m2_per_hz(freq_hz, road_class, speed_kmh / 3.6)
        * np.abs(lateral_gain * _accel_per_disp(freq_hz, speed_kmh, body_f_hz, body_zeta)) ** 2
    )


def _accel_per_disp(freq_hz, speed_kmh, body_f_hz, body_zeta):
    """Body acceleration per road displacement: (i w)^2 T_b, low-passed by the tyre patch."""
    freq = np.asarray(freq_hz, dtype=np.float64)
    accel = -((2 * np.pi * freq) ** 2) * body_transmissibility(freq, body_f_hz, body_zeta)
    return accel / (1 + 1j * freq * CONTACT_LENGTH_M / (speed_kmh / 3.6))


def portal_motion(
    n: int,
    fs_hz: float,
    road_class: str,
    speed_kmh: float,
    body_f_hz: float,
    body_zeta: float,
    lateral_gain: float,
    longitudinal_gain: float,
    rng: np.random.Generator,
) -> PortalMotion:
    freq = np.fft.rfftfreq(n, 1.0 / fs_hz)
    psd = road_psd_m2_per_hz(freq, road_class, speed_kmh / 3.6)
    accel_per_disp = _accel_per_disp(freq, speed_kmh, body_f_hz, body_zeta)
    bounce = np.fft.irfft(gaussian_spectrum(psd, n, fs_hz, rng) * accel_per_disp, n)
    roll = np.fft.irfft(gaussian_spectrum(psd, n, fs_hz, rng) * accel_per_disp, n)
    return PortalMotion(longitudinal_gain * bounce, lateral_gain * roll, bounce)
