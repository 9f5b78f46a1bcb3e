"""Measurement effects: the door's motion is right, its sensors read it wrongly.

Each declaration gives the sensor-side map the simulator applies (`measure`, on the clean
accelerations in m/s^2 before noise, or on the readings in g when its `stage` is
"reading") and, for the gap fitter, `estimate` (parameters from the training blocks, through a
context the fitter provides), `undo` (the recording as a correct sensor would have read it, where
that is possible: the model is then fitted and judged on it) and `forward` (what the sensor makes
of a predicted door acceleration, where the effect cannot be undone).

Channels are dicts sensor -> (n, 3) x/y/z arrays; the door sensors are the `leaves` listed.
"""

from __future__ import annotations

import math

import numpy as np

from busdoor_ros.core.effects import EffectSpec, Param
from busdoor_ros.core.recording import G_MS2
from busdoor_ros.core.sensor_chain import clip_g, delay

DELAY_MAX_S = 0.05
DELAY_COARSE_S = 0.004
DELAY_FINE_S = (0.001, 0.00025)
DELAY_GRID_MAX_S = 0.024
CLIP_MIN_SHARE = 0.002  # saturation: >= 0.2 % of a door's y samples pinned at its extreme
SOFT_TOP = 0.75  # soft_rails: the top share of |y| searched for a pile-up (a heavy clip pins 65 %)
SOFT_BIN_REL = 0.01  # of max |y|: the histogram's bin (at least one quantum)
SOFT_PILE = 3.0  # the pile-up's density over the span below it and over the edge above it
# ... for a pile-up on both signs at the same level (a light clip): on the 374 door channels
# without a clip of the bus-floor benchmark and the 27 shake-table axes the smaller of the two
# signs' pile-ups came to 0.73 at most, on light clips behind a 60-78 Hz low-pass 1.8-2.5
# (bus-floor pairs 25, 43, 60); a steady tone's arcsine peaks pile up too (below)
SOFT_PILE_BOTH = 1.5
# ... and only where a tenth of the excursions peak well below it (_below_share): a steady tone
# also piles up on both signs at its amplitude (a tone-dominated simulated door: 1.8-1.9 x), its
# share 0; the clips of the benchmark read through their filter 0.28-0.82
SOFT_BELOW_MIN = 0.1
SOFT_EDGE = 0.08  # of the level above it: where the density has fallen
SOFT_EDGE_FALL = 2.0  # the density above the pile-up at most half of it
SOFT_RING = 0.3  # a sensor's low-pass rings past its rail by up to ~25 % on clipped tops
# ... and its noise carries a few samples further (a clip at 0.071 g read 0.092 g at most,
# 30.5 % past): no rail only when more samples than this share of the pile-up's pass
SOFT_PAST_REL = 0.1
TILT_MAX_RAD = 0.5
TILT_MIN_RAD = 0.01  # 0.6 deg: below a mounting tolerance


def shift(signal: np.ndarray, delay_s: float, fs_hz: float) -> np.ndarray:
    """busdoor_ros.core.sensor_chain.delay with the record mirrored at both ends as pre- and
    post-roll (what the sensor read before and after the record is not known; a mirror keeps
    the ends continuous, so no ringing enters the record)."""
    x = np.asarray(signal, dtype=np.float64)
    if delay_s == 0:
        return x.copy()
    pad = min(x.shape[0] - 1, int(math.ceil(abs(delay_s) * fs_hz)) + 32)
    widths = [(pad, pad)] + [(0, 0)] * (x.ndim - 1)
    out = delay(np.pad(x, widths, mode="reflect"), delay_s, fs_hz)
    return out[pad:pad + x.shape[0]]


# ------------------------------------------------------------------ sensor_delay
def _delay_measure(channels, p, fs_hz, leaves):
    out = dict(channels)
    for leaf in leaves:
        out[leaf] = shift(channels[leaf], p["delay_s"], fs_hz)
    return out


def _delay_draw(rng):
    return {"delay_s": float(rng.choice([-1.0, 1.0]) * rng.uniform(0.005, 0.012))}


def _delay_estimate(ctx):
    """Training equation-error residual of the baseline with the portal delayed by tau: a 4 ms
    grid over +-24 ms, then 1 ms and 0.25 ms steps around the best."""
    seen = {}

    def score(t):
        t = round(float(t), 7)
        if t not in seen:
            seen[t] = ctx.train_rss("sensor_delay", {"delay_s": t})
        return seen[t]

    best = min(np.arange(-DELAY_GRID_MAX_S, DELAY_GRID_MAX_S + 1e-12, DELAY_COARSE_S), key=score)
    for step in DELAY_FINE_S:
        best = min(best + np.arange(-3, 4) * step, key=score)
    tau = round(float(best), 7)
    return {"delay_s": tau}, tau != 0.0 and seen[tau] < (1 - 2e-3) * score(0.0)


def _delay_undo(rec_ms2, p, fs_hz, doors):
    """Doors lag by tau: the portal as a sensor with the same lag would have read it."""
    out = {s: a.copy() for s, a in rec_ms2.items()}
    out["portal"] = shift(rec_ms2["portal"], p["delay_s"], fs_hz)
    return out


DELAY = EffectSpec(
    "sensor_delay", "measurement", True,
    {"delay_s": Param(None, -0.012, 0.012, "s",
                      "door sensors lag (> 0) or lead (< 0) the portal; drawn |5..12| ms")},
    "a_door,read(t) = a_door(t - delay_s) (band-limited fractional delay)",
    "portal delayed by tau, baseline refitted; tau on a 4 ms grid over +-24 ms, refined to "
    "0.25 ms, by the training equation error",
    check=lambda p: None if abs(p["delay_s"]) <= DELAY_MAX_S else f"|delay_s| <= {DELAY_MAX_S}",
    draw=_delay_draw,
    measure=_delay_measure,
    estimate=_delay_estimate,
    undo=_delay_undo,
    stage="clean",
    weak={"delay_s": 0.005},
)


# ------------------------------------------------------------------ sensor_clipping
def _clip_measure(channels, p, fs_hz, leaves):
    out = dict(channels)
    for leaf in leaves:
        a = channels[leaf].copy()
        a[:, 1] = clip_g(a[:, 1], p["full_scale_g"])
        out[leaf] = a
    return out


def rails(y_ms2: np.ndarray, quantum_ms2: float) -> list[float]:
    """|level| of each extreme of one door y channel (max, min) that holds >= CLIP_MIN_SHARE
    of the samples within 1.5 quanta: a rail. One rail is enough: a sensor reading an offset
    (a tilt towards gravity) hits one side only."""
    out = []
    for level in (float(np.max(y_ms2)), float(np.min(y_ms2))):
        if np.mean(np.abs(y_ms2 - level) <= 1.5 * quantum_ms2) >= CLIP_MIN_SHARE:
            out.append(abs(level))
    return out


def soft_rails(y_ms2: np.ndarray, quantum_ms2: float) -> list[float]:
    """Rails seen through the sensor's own filter: a sensor that saturates before its digital
    low-pass has no flat tops (the clipped tops ring), but its amplitude distribution still
    piles up at the rail with a sharp edge above it. Per sign, the densest histogram bin of
    the top SOFT_TOP share of |y| (_pile_up): a pile-up when it is >= SOFT_PILE x as dense as
    the span below it (no smooth signal's density rises towards its extreme) and the density
    has fallen to 1 / SOFT_EDGE_FALL of it SOFT_EDGE above the level. A rail: one sign's
    pile-up holding >= CLIP_MIN_SHARE of the samples, or, where neither sign does (a light
    clip: the densest bin is still the bulk's), both signs piling up at the same level
    (within 1.5 bins), each >= SOFT_PILE_BOTH x the span below it, together holding
    CLIP_MIN_SHARE, and SOFT_BELOW_MIN of the excursions peaking well below it (a steady
    tone's peaks all reach it): a saturating element stops both ways at the same level.
    And neither sign passing that level by more than a filter's ringing (SOFT_RING) in more
    than a few samples (SOFT_PAST_REL of the pile-up's: the sensor's noise rides on the
    ringing tops). Returns the rail level, or nothing."""
    y = np.asarray(y_ms2, dtype=np.float64)
    y = y[np.isfinite(y)]
    if y.size < 100:
        return []
    width = max(quantum_ms2, SOFT_BIN_REL * float(np.max(np.abs(y))))
    lo = float(np.quantile(np.abs(y), 1 - SOFT_TOP))
    share = CLIP_MIN_SHARE * y.size
    sides = [_pile_up(x, lo, width) for x in (y, -y)]
    strong = [sd for sd in sides if sd[1] >= SOFT_PILE and sd[2] >= share]
    if strong:
        level, _, count = max(strong, key=lambda sd: sd[1])
    else:
        both = [_pile_up(x, lo, width, share / 3) for x in (y, -y)]
        count = sum(sd[2] for sd in both)
        level = max(both[0][0], both[1][0])
        if not (min(sd[1] for sd in both) >= SOFT_PILE_BOTH and count >= share
                and abs(both[0][0] - both[1][0]) <= 1.5 * width
                and _below_share(y, level) >= SOFT_BELOW_MIN):
            return []
    if np.sum(np.abs(y) > (1 + SOFT_RING) * level) > SOFT_PAST_REL * count:
        return []  # a sign passes the level by more than a filter's ringing: no rail
    return [level]


def _below_share(y: np.ndarray, level: float) -> float:
    """The share of y's excursions (runs of one sign with |y| above a quarter of level) whose
    peak stays below (1 - 2 SOFT_EDGE) level: a clipped random response has many, a steady
    tone none (its peaks all reach its amplitude and pile up on both signs alike)."""
    sign = np.sign(y) * (np.abs(y) > 0.25 * level)
    edges = np.flatnonzero(np.diff(np.concatenate([[0.0], sign, [0.0]])) != 0)
    starts = edges[:-1][sign[edges[:-1]] != 0]
    if starts.size == 0:
        return 0.0
    peaks = np.maximum.reduceat(np.abs(y), starts)  # to the next run's start: the gap is < level/4
    return float(np.mean(peaks < (1 - 2 * SOFT_EDGE) * level))


def _pile_up(x: np.ndarray, lo: float, width: float,
             min_count: float | None = None) -> tuple[float, float, int]:
    """(level, how many times denser than the span below, count) of x's pile-up above lo: its
    densest bin or, given min_count, of the bins holding that many samples the one standing
    most above the span below it. The density of a bin and its neighbours against the span
    below it (from 10 to 3 bins down) and, for a sharp edge, against the density SOFT_EDGE of
    the level above it (3 bins at least): 0 where it falls by less than SOFT_EDGE_FALL."""
    edges = np.arange(lo - 0.5 * width, float(np.max(x)) + 1.5 * width, width)
    if edges.size < 14:
        return math.nan, 0.0, 0
    counts = np.histogram(x, edges)[0]
    bins = ([int(np.argmax(counts))] if min_count is None
            else np.flatnonzero(counts >= max(min_count, 1)).tolist())
    best = (math.nan, 0.0, 0)
    for k in bins:
        level = float(0.5 * (edges[k] + edges[k + 1]))
        found = (level, _pile_ratio(counts, k, level, width), int(counts[k]))
        if min_count is None or found[1] > best[1]:
            best = found
    return best


def _pile_ratio(counts: np.ndarray, k: int, level: float, width: float) -> float:
    pile = float(np.mean(counts[max(0, k - 1):k + 2]))
    below = counts[max(0, k - 10):max(0, k - 3)]
    j0 = k + max(3, int(round(SOFT_EDGE * level / width)))
    above = counts[j0:j0 + 3]
    if below.size < 3 or (above.size and pile < SOFT_EDGE_FALL * max(float(np.max(above)), 1.0)):
        return 0.0
    return pile / max(float(np.median(below)), 1.0)


def _clip_estimate(ctx):
    """Flat tops: a share of the door y samples sits at the same extreme; else rails seen
    through the sensor's filter (soft_rails)."""
    levels = {}
    for door in ctx.doors:
        hard = rails(ctx.raw_y(door), ctx.quantum_ms2(door))
        soft = soft_rails(ctx.raw_y(door), ctx.quantum_ms2(door))
        # behind a filter the clipped tops ring: a repeated extreme is the overshoot, above
        # the pile-up at the rail
        found = soft if soft and (not hard or soft[0] < (1 - SOFT_EDGE) * min(hard)) else hard
        if found:
            levels[door] = min(found)
    if not levels:
        return {"full_scale_g": 0.0}, False
    return {"full_scale_g": min(levels.values()) / G_MS2}, True


def _clip_forward(pred_ms2, p, offsets_ms2):
    """The clipped reading (mean removed as the data's) of a predicted door y; the reading's
    offset is the fitted `<door>_offset_ms2` where the fitter found one, else its mean."""
    fs = p["full_scale_g"] * G_MS2
    out = {}
    for d, a in pred_ms2.items():
        offset = p.get(f"{d}_offset_ms2", offsets_ms2[d])
        out[d] = np.clip(a + offset, -fs, fs) - offsets_ms2[d]
    return out


def _clip_pinned(ctx, p) -> dict[str, np.ndarray]:
    """Per door, the y samples at the rails: they say only that |a| >= full scale (a rail
    seen through a filter: within its pile-up's width)."""
    fs = p["full_scale_g"] * G_MS2
    out = {}
    for d in ctx.doors:
        y, q = ctx.raw_y(d), ctx.quantum_ms2(d)
        hard = rails(y, q)
        tol = 1.5 * q if hard and min(hard) <= fs + 1.5 * q else max(1.5 * q, SOFT_EDGE * fs)
        out[d] = np.abs(y) >= fs - tol
    return out


CLIPPING = EffectSpec(
    "sensor_clipping", "measurement", False,
    {"full_scale_g": Param(None, 0.06, 0.09, "g", "door y readings pinned at +- this")},
    "a_door,read = clip(a_door, +- full_scale_g) on the door sensors' y (flat tops)",
    "full scale = a door y extreme where >= 0.2 % of the samples sit (a rail), or behind "
    "the sensor's filter a pile-up of the amplitude distribution at both extremes with a "
    "sharp edge; the "
    "leaves fitted by output error through the clip, its prediction clipped; pinned samples "
    "filled with that prediction for effects fitted beside it",
    check=lambda p: None if p["full_scale_g"] > 0 else "full_scale_g > 0",
    measure=_clip_measure,
    estimate=_clip_estimate,
    forward=_clip_forward,
    stage="reading",
    pinned=_clip_pinned,
    weak={"full_scale_g": 0.09},
)


# ------------------------------------------------------------------ sensor_misalignment
def _tilt_measure(channels, p, fs_hz, leaves):
    tx, tz = p["tilt_x_rad"], p["tilt_z_rad"]
    out = dict(channels)
    for leaf in leaves:
        a = channels[leaf].copy()
        a[:, 1] = (channels[leaf][:, 1] * math.cos(tx) * math.cos(tz)
                   + channels[leaf][:, 0] * math.sin(tx) + channels[leaf][:, 2] * math.sin(tz))
        out[leaf] = a
    return out


def _tilt_draw(rng):
    sign = rng.choice([-1.0, 1.0], size=2)
    return {"tilt_z_rad": float(sign[0] * rng.uniform(0.1, 0.25)),
            "tilt_x_rad": float(sign[1] * rng.uniform(0.0, 0.25))}


def _tilt_estimate(ctx):
    """Per door: the simulated baseline's training residual regressed on the door's own x and
    z readings (0.5 Hz high-passed): y_read - y = s_x x + s_z z, tilt = asin(s)."""
    out, ok = {}, False
    for door in ctx.doors:
        r, xz = ctx.train_output_residual(door), ctx.train_other_axes(door)
        s, *_ = np.linalg.lstsq(xz, r, rcond=None)
        s = np.clip(s, -math.sin(TILT_MAX_RAD), math.sin(TILT_MAX_RAD))
        out[f"{door}_tilt_x_rad"] = float(math.asin(s[0]))
        out[f"{door}_tilt_z_rad"] = float(math.asin(s[1]))
        # a tilt stands out by its size, not its share of the residual (another effect may
        # hold most of it): |tilt| >= TILT_MIN_RAD and the fit lowers the residual at all
        ok = ok or bool(np.max(np.abs(s)) >= math.sin(TILT_MIN_RAD)
                        and np.sum((r - xz @ s) ** 2) < np.sum(r**2))
    return out, ok


def _tilt_undo(rec_ms2, p, fs_hz, doors):
    out = {s: a.copy() for s, a in rec_ms2.items()}
    for door in doors:
        sx = math.sin(p.get(f"{door}_tilt_x_rad", 0.0))
        sz = math.sin(p.get(f"{door}_tilt_z_rad", 0.0))
        a = rec_ms2[door]
        x, z = a[:, 0] - a[:, 0].mean(), a[:, 2] - a[:, 2].mean()
        out[door][:, 1] = a[:, 1] - sx * x - sz * z
    return out


MISALIGNMENT = EffectSpec(
    "sensor_misalignment", "measurement", True,
    {"tilt_z_rad": Param(None, 0.1, 0.25, "rad", "door y axis tilted towards z (drawn +-)"),
     "tilt_x_rad": Param(0.0, 0.0, 0.25, "rad", "door y axis tilted towards x (drawn +-)")},
    "a_y,read = a_y cos(tx) cos(tz) + a_x sin(tx) + a_z sin(tz) on the door sensors",
    "the simulated baseline's training residual regressed on the door's x and z readings per "
    "door, the door y corrected, the baseline refitted",
    check=lambda p: None if max(abs(p["tilt_x_rad"]), abs(p["tilt_z_rad"])) <= TILT_MAX_RAD
    else f"|tilt| <= {TILT_MAX_RAD} rad",
    draw=_tilt_draw,
    measure=_tilt_measure,
    estimate=_tilt_estimate,
    undo=_tilt_undo,
    # estimated from a model's residual: in a combination, again from the combination's model
    stage="clean",
    against_model=True,
)

SPECS = [DELAY, CLIPPING, MISALIGNMENT]
