"""What the residual of a gap that is not explained goes with: a ranked signature.

On the held-out blocks, the residual r of the chosen model (door y, both leaves stacked) is
regressed on small families of signals, each a kind of missing term; a family's `share` is the
part of the residual energy it accounts for (1 - rss / sum r^2). Its `null_share` is the same
regression with the family's signals shifted circularly by NULL_SHIFT_S (no relation left, same
spectra and sample count): a family is `significant` when share > NULL_FACTOR null_share +
NULL_MIN. Families, each with its own statistic:

- amplitude: z^3, z|z|, stops beyond the 80 % quantile of |z|; statistic: the residual energy
  share in the 20 % of samples with the largest |z| (0.2 = no dependence);
- asymmetry_z / asymmetry_v: sign and one-sided terms of z, resp. z' (friction, one-sided stops);
  statistic: mean residual with z (z') > 0 minus with < 0, in units of its standard error;
- time: z and z' times t / T (drift) and a stiffness step at the best held-out change point;
  statistics: trend (correlation of the windowed residual energy with time), change time;
- channel:<name>: other measured channels (portal x, z, the door's x, z, the other leaf's
  motion relative to this one: what a coupling goes with) through a 9-tap FIR (+-16 ms);
  statistic: the FIR's gain;
- spectral_line: sin and cos at the residual spectrum's strongest line (its null: at 1.37 Hz
  beside it); statistic: line frequency and its height over the local median (dB);
- delay: the time derivative of the measured door y (r ~ -tau da/dt); statistic: tau.

Listed last, not ranked with the kinds of term: `both_leaves`, the other leaf's residual through
the same FIR. Two leaves missing the same term (driven by one portal) have residuals that go
together, so it would top every list and say nothing of the term; its share says whether the
cause is common to both leaves (their mounting, the excitation, the portal sensor) or one
leaf's own.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import welch

from busdoor_ros.core.gap import metrics
from busdoor_ros.core.gap.models import data_for
from busdoor_ros.core.gap.prepare import highpass

NULL_SHIFT_S = 7.31
NULL_FACTOR = 3.0
NULL_MIN = 0.01
NULL_LINE_OFFSET_HZ = 1.37
FIR_TAPS = 9
FIR_STEP = 2  # samples between taps (~ 8 ms at 256 Hz)


def _share(r: np.ndarray, cols: np.ndarray) -> tuple[float, np.ndarray]:
    cols = cols - cols.mean(axis=0)
    scale = np.sqrt(np.mean(cols**2, axis=0)) + 1e-300
    theta, *_ = np.linalg.lstsq(cols / scale, r, rcond=None)
    rss = float(np.sum((r - (cols / scale) @ theta) ** 2))
    return 1.0 - rss / max(float(np.sum(r**2)), 1e-300), theta / scale


def _null(r: np.ndarray, cols: np.ndarray, shift: int) -> float:
    return _share(r, np.roll(cols, shift, axis=0))[0]


def signature(p, b, memo, chosen, floor) -> list[dict]:
    """What the chosen model's held-out residual goes with (module doc), on the data its
    sensors' corrections make (p, b, memo: core.gap.models)."""
    data = data_for(p, b, memo, chosen.meas)
    res = chosen.residual or b.none.residual
    held = p.held
    fs = data.fs_hz
    doors = data.doors
    shift = int(round(NULL_SHIFT_S * fs))
    r = np.concatenate([res.r[d][held] for d in doors])
    z = np.concatenate([data.z_f[d][held] for d in doors])
    v = np.concatenate([data.zd_f[d][held] for d in doors])
    t = np.concatenate([data.t_s[held] for _ in doors]) / data.duration_s
    if not np.any(r):
        return []
    items = []

    def add(kind, cols, stat, null_cols=None):
        share, _ = _share(r, np.atleast_2d(cols.T).T)
        if null_cols is None:
            null = _null(r, np.atleast_2d(cols.T).T, shift)
        else:  # a line shifted in time is the same line: its null is a line elsewhere
            null = _share(r, null_cols)[0]
        items.append({"kind": kind, "share": float(share), "null_share": float(null),
                      "significant": bool(share > NULL_FACTOR * null + NULL_MIN),
                      "statistic": stat})

    q80 = np.quantile(np.abs(z), 0.8)
    big = np.abs(z) >= q80
    add("amplitude", np.column_stack([z**3, z * np.abs(z), np.sign(z) * np.maximum(
        np.abs(z) - q80, 0)]), {"energy_share_top20pc_of_abs_z": float(
            np.sum(r[big] ** 2) / np.sum(r**2))})
    for kind, x in (("asymmetry_z", z), ("asymmetry_v", v)):
        s = np.std(x) + 1e-300
        pos, neg = r[x > 0], r[x < 0]
        t_stat = (pos.mean() - neg.mean()) / (np.std(r) * np.sqrt(1 / pos.size + 1 / neg.size))
        add(kind, np.column_stack([np.sign(x), np.maximum(x, 0), np.tanh(x / (0.1 * s))]),
            {"mean_difference_t": float(t_stat)})
    add("time", *_time_family(r, z, v, t, res, p))
    def fir(kind, sig):
        sig = np.concatenate([sig[d][held] for d in doors])
        lags = [np.roll(sig, FIR_STEP * k) for k in range(-(FIR_TAPS // 2), FIR_TAPS // 2 + 1)]
        cols = np.column_stack(lags)
        share, theta = _share(r, cols)
        add(kind, cols, {"fir_gain": float(np.sum(theta) * np.std(cols[:, 0])
                                           / (np.std(r) + 1e-300))})

    for name, sig in _channels(p, data, doors).items():
        fir(f"channel:{name}", sig)
    line = _line(r, fs)
    if line is not None:
        freq, height_db, cols = line
        t_abs = np.concatenate([data.t_s[held] for _ in doors])
        add("spectral_line", cols(t_abs, freq), {"freq_hz": freq, "height_db": height_db},
            null_cols=cols(t_abs, freq + NULL_LINE_OFFSET_HZ))
    da = np.concatenate([np.gradient(data.accel_ms2[d], 1 / fs)[held] for d in doors])
    share, theta = _share(r, da[:, None])
    add("delay", da[:, None], {"tau_s": float(-theta[0])})
    items.sort(key=lambda it: (it["significant"], it["share"] - it["null_share"]), reverse=True)
    if len(doors) == 2:
        res_r = res.r
        fir("both_leaves", {d: res_r[doors[1 - i]] for i, d in enumerate(doors)})
    return items


def _time_family(r, z, v, t, res, p):
    """Drift terms and the best stiffness step over the held-out span; trend of the windowed
    residual energy."""
    best, best_ts = -1.0, None
    for ts in np.quantile(t, np.linspace(0.1, 0.9, 17)):
        share, _ = _share(r, ((t >= ts) * z)[:, None])
        if share > best:
            best, best_ts = share, float(ts)
    cols = np.column_stack([t * z, t * v, (t >= best_ts) * z])
    win = metrics.splits(p.data, res, p.split)["window"]
    mid = np.array([(p["range"][0] + p["range"][1]) / 2 for p in win])
    energy = np.array([p["share"] for p in win])
    trend = float(np.corrcoef(mid, energy)[0, 1]) if energy.size > 2 else 0.0
    return cols, {"trend_corr": trend, "change_time_s": best_ts * p.data.duration_s}


def _channels(p, data, doors) -> dict:
    fs = data.fs_hz
    raw = p.raw
    hp = lambda x: highpass(x - x.mean(), fs, metrics.BAND_LO_HZ)  # noqa: E731
    out = {
        "portal_x": {d: hp(raw["portal"][:, 0]) for d in doors},
        "portal_z": {d: hp(raw["portal"][:, 2]) for d in doors},
        "door_x": {d: hp(raw[d][:, 0]) for d in doors},
        "door_z": {d: hp(raw[d][:, 2]) for d in doors},
    }
    if len(doors) == 2:
        out["other_leaf_motion"] = {d: data.z_f[doors[1 - i]] - data.z_f[d]
                                    for i, d in enumerate(doors)}
    return out


def _line(r: np.ndarray, fs: float):
    f_hz, p = welch(r, fs=fs, nperseg=int(4 * fs))
    band = (f_hz >= 2.0) & (f_hz <= 0.48 * fs)
    floor = np.convolve(p, np.ones(31) / 31, mode="same") + 1e-300
    ratio = np.where(band, p / floor, 0.0)
    i = int(np.argmax(ratio))
    if ratio[i] <= 1.0:
        return None
    def cols(t, freq):
        w = 2 * np.pi * freq
        return np.column_stack([np.sin(w * t), np.cos(w * t)])

    return float(f_hz[i]), float(10 * np.log10(ratio[i])), cols
