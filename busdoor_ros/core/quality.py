"""Sensor health of a whole recording: dead, stuck and spiking sensors, named with the evidence.

Used where one bad sensor would make the numbers silently wrong (the gap diagnosis divides by
a door's energy; a dead door gives a "perfect" fit): the caller excludes the sensor or refuses.

- dead: an axis whose values do not move (standard deviation below DEAD_STD_MS2, far under
  one LSB of any accelerometer);
- stuck: more than STUCK_FRACTION of the sample-to-sample steps of an axis are exactly zero;
- spiking: isolated samples beyond SPIKE_SIGMA robust standard deviations (1.4826 MAD) of the
  axis whose two neighbours are both within NEIGHBOUR_SIGMA: one-sample glitches, which an
  accelerometer behind its anti-alias filter cannot produce. A real shock rings for many
  samples and is not a spike.
"""

from __future__ import annotations

import numpy as np

from busdoor_ros.core.recording import AXES, Recording

DEAD_STD_MS2 = 1e-6
STUCK_FRACTION = 0.5
SPIKE_SIGMA = 30.0
NEIGHBOUR_SIGMA = 8.0


def spike_mask(values: np.ndarray) -> np.ndarray:
    """bool (n,): isolated one-sample spikes of one axis (see module doc)."""
    med = np.median(values)
    sigma = 1.4826 * np.median(np.abs(values - med))
    if not sigma > 0 or values.size < 3:
        return np.zeros(values.shape, dtype=bool)
    dev = np.abs(values - med) / sigma
    out = dev > SPIKE_SIGMA
    quiet = dev <= NEIGHBOUR_SIGMA
    left = np.concatenate(([True], quiet[:-1]))
    right = np.concatenate((quiet[1:], [True]))
    return out & left & right


def sensor_problems(rec: Recording, axes: tuple[str, ...] = AXES) -> dict[str, str]:
    """sensor -> what is wrong with it (first problem found on `axes`), for the sensors with
    one."""
    problems = {}
    for sensor in rec.sensors:
        values = rec.accel_ms2(sensor)
        for axis in axes:
            v = values[:, AXES.index(axis)]
            if float(np.std(v)) < DEAD_STD_MS2:
                problems[sensor] = f"dead: {axis} constant at {float(v[0]):.6g} m/s^2"
                break
            stuck = float(np.mean(v[1:] == v[:-1])) if v.size > 1 else 1.0
            if stuck > STUCK_FRACTION:
                problems[sensor] = f"stuck: {axis} unchanged in {100 * stuck:.0f} % of steps"
                break
            spikes = np.flatnonzero(spike_mask(v))
            if spikes.size:
                i = int(spikes[0])
                problems[sensor] = (
                    f"spiking: {spikes.size} one-sample spike(s) on {axis}, the first "
                    f"{float(v[i]):.6g} m/s^2 at t = {float(rec.time_s[i]):.6g} s"
                )
                break
    return problems
