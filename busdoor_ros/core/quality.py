"""Sensor health of a whole recording: dead, stuck and spiking sensors, named with the evidence.

Used where one bad sensor would make the numbers silently wrong (the gap diagnosis divides by
a door's energy; a dead door gives a "perfect" fit): the caller excludes the sensor or refuses.

- dead: an axis whose values do not move (standard deviation below DEAD_STD_MS2, far under
  one LSB of any accelerometer);
- stuck: more than STUCK_FRACTION of the sample-to-sample steps of an axis are exactly zero and
  the value, when it moves, jumps: a held reading. A coarse word read faster than the signal
  changes (12 bits behind a 40 Hz low-pass at 500 Hz) also repeats most samples but moves by
  one quantum at a time (median moving step within SMOOTH_STEPS quanta): no fault while the
  axis spans RESOLVED_QUANTA quanta (standard deviation; its rounding then adds under 8 % of
  noise), `unresolved` below (the word cannot resolve the motion);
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
SMOOTH_STEPS = 1.5  # a word's repeats move on by about one quantum (the smallest step)
RESOLVED_QUANTA = 4.0  # std in quanta above which rounding is noise (q / sqrt(12) < 8 %)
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


def held_reason(v: np.ndarray, max_fraction: float = STUCK_FRACTION) -> tuple[str, str] | None:
    """(kind, why) when an axis' repeated values are a fault (kind 'dead', 'stuck' or
    'unresolved', see the module doc), else None: the one rule of the gap's sensor check and
    the analyzer's window."""
    steps = np.abs(np.diff(v))
    repeats = float(np.mean(steps == 0)) if steps.size else 1.0
    if repeats <= max_fraction:
        return None
    moving = steps[steps > 0]
    if not moving.size:
        return "dead", "value constant"
    quantum = float(moving.min())
    if float(np.median(moving)) > SMOOTH_STEPS * quantum:
        return "stuck", f"unchanged in {100 * repeats:.0f} % of steps"
    quanta = float(np.std(v)) / quantum
    if quanta < RESOLVED_QUANTA:
        return "unresolved", (f"{quanta:.1f} quanta (std) of its {quantum:.3g} m/s^2 word, "
                              f"unchanged in {100 * repeats:.0f} % of steps: too coarse for the "
                              "motion")
    return None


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
            held = held_reason(v)
            if held:
                problems[sensor] = f"{held[0]}: {axis} {held[1]}"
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
