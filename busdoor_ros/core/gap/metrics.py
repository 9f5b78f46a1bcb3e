"""The gap: normalised held-out residual energy of the door y acceleration, and where it lies.

    gap = sum over door leaves and held-out samples of r^2 / the same sum of a^2

with a the measured door y acceleration and r = a - predicted, both high-passed at band_lo_hz
(0.5 Hz, zero phase) so offsets and drift below the analysis band do not count. 0 = perfect, 1 =
the model explains nothing, > 1 = worse than predicting zero. Splits, each a list of parts whose
shares of the residual energy add up to 1: frequency bands (band_hz wide, from band_lo_hz to
Nyquist), time windows (window_s), sensor and axis (the modelled y axes), and response amplitude
(the envelope of the leaf's measured relative displacement, binned by quantiles).

With two leaves the gap of their difference (left - right) is a second statistic: the leaves
move in phase, driven by one portal, so a coupling between them (or an effect on one leaf's
relative motion) moves the small difference mode while the total energy hides it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import hilbert, welch

from busdoor_ros.core.gap.prepare import GapData, highpass
from busdoor_ros.core.gap.split import BlockSplit

BAND_LO_HZ = 0.5
AMPLITUDE_QUANTILES = (0.0, 0.5, 0.8, 0.95, 1.0)


@dataclass
class Residual:
    """Residual and reference (both high-passed) of each leaf, plus the held-out mask."""

    r: dict[str, np.ndarray]
    ref: dict[str, np.ndarray]
    held: np.ndarray

    def gap(self) -> float:
        num = sum(float(np.sum(self.r[k][self.held] ** 2)) for k in self.r)
        den = sum(float(np.sum(self.ref[k][self.held] ** 2)) for k in self.r)
        return num / den if den > 0 else float("nan")

    def diff_gap(self) -> float:
        """The gap of the leaves' difference mode; NaN with one leaf."""
        r, ref = _difference(self.r), _difference(self.ref)
        if r is None:
            return float("nan")
        den = float(np.sum(ref[self.held] ** 2))
        return float(np.sum(r[self.held] ** 2)) / den if den > 0 else float("nan")

    def diff_block_energies(self, split: BlockSplit, ref: bool = False) -> np.ndarray | None:
        """The difference mode's residual (or reference) energy in each held-out block."""
        x = _difference(self.ref if ref else self.r)
        return None if x is None else _block_sums({"difference": x}, split)

    def ref_block_energies(self, split: BlockSplit) -> np.ndarray:
        """The measured door energy of each held-out block."""
        return _block_sums(self.ref, split)

    def block_energies(self, split: BlockSplit) -> np.ndarray:
        return _block_sums(self.r, split)


def block_gaps(energy: np.ndarray, door_energy: np.ndarray) -> np.ndarray:
    """Each held-out block's gap: residual over door energy; NaN (not judged) where the door
    held none (pinned at a rail)."""
    door_energy = np.asarray(door_energy, dtype=float)
    out = np.full(door_energy.shape, np.nan)
    np.divide(energy, door_energy, out=out, where=door_energy > 0)
    return out


def _difference(signals: dict[str, np.ndarray]) -> np.ndarray | None:
    if len(signals) != 2:
        return None
    a, b = signals.values()
    return a - b


def _block_sums(signals: dict[str, np.ndarray], split: BlockSplit) -> np.ndarray:
    """Energy of the leaves' signals summed over each held-out block."""
    return np.array([sum(float(np.sum(x[i0:i1] ** 2)) for x in signals.values())
                     for i0, i1 in split.held_out])


def residual(
    data: GapData, predicted_ms2: dict[str, np.ndarray], split: BlockSplit, warm_s: float = 2.0,
    ref: dict[str, np.ndarray] | None = None,
) -> Residual:
    """Residual and reference per held-out block, each high-passed over the block and the warm_s
    before it (the span a held-out prediction is simulated over); zero outside the blocks.
    ref: the reference of an earlier call on the same recording (it depends on the data only)."""
    given = ref
    warm = int(round(warm_s * data.fs_hz))
    r = {leaf: np.zeros(data.n_samples) for leaf in data.doors}
    ref = given or {leaf: np.zeros(data.n_samples) for leaf in data.doors}
    for i0, i1 in split.held_out:
        start = max(0, i0 - warm)
        for leaf in data.doors:
            a = data.accel_ms2[leaf][start:i1]
            if given is None:
                ref[leaf][i0:i1] = highpass(a, data.fs_hz, BAND_LO_HZ)[i0 - start :]
            e = a - predicted_ms2[leaf][start:i1]
            r[leaf][i0:i1] = highpass(e, data.fs_hz, BAND_LO_HZ)[i0 - start :]
    return Residual(r, ref, split.mask("held_out"))


def splits(
    data: GapData, res: Residual, split: BlockSplit, band_hz: float = 1.0, window_s: float = 2.0
) -> dict[str, list[dict]]:
    """Every split of the held-out residual energy: kind -> parts with range, share and gap."""
    fs = data.fs_hz
    ref_energy = sum(float(np.sum(res.ref[k][res.held] ** 2)) for k in res.r)
    total = sum(float(np.sum(res.r[k][res.held] ** 2)) for k in res.r)
    out: dict[str, list[dict]] = {}

    # frequency bands: Welch PSD of each held-out block, energy-weighted
    edges = np.arange(BAND_LO_HZ, fs / 2 + band_hz, band_hz)
    band_e = np.zeros(edges.size - 1)
    for i0, i1 in split.held_out:
        for leaf in res.r:
            seg = res.r[leaf][i0:i1]
            f_hz, p = welch(seg, fs=fs, nperseg=min(seg.size, int(4 * fs)))
            inband = f_hz >= BAND_LO_HZ
            p_share = p[inband] / (np.sum(p[inband]) + 1e-300)
            idx = np.searchsorted(edges, f_hz[inband], side="right") - 1
            idx = np.clip(idx, 0, band_e.size - 1)
            np.add.at(band_e, idx, float(np.sum(seg**2)) * p_share)
    band_share = band_e / (band_e.sum() + 1e-300)
    out["band"] = [
        _part(
            "band",
            [float(edges[i]), float(min(edges[i + 1], fs / 2))],
            "Hz",
            s,
            s * total / ref_energy,
        )
        for i, s in enumerate(band_share)
    ]

    # time windows inside the held-out blocks
    win = int(round(window_s * fs))
    parts = []
    for i0, i1 in split.held_out:
        starts = list(range(i0, i1, win))
        if len(starts) > 1 and i1 - starts[-1] < win // 2:
            starts.pop()  # a short tail joins the window before it
        for j, w0 in enumerate(starts):
            w1 = starts[j + 1] if j + 1 < len(starts) else i1
            e = sum(float(np.sum(res.r[k][w0:w1] ** 2)) for k in res.r)
            parts.append(_part("window", [w0 / fs, w1 / fs], "s", e / total, e / ref_energy))
    out["window"] = parts

    # sensor and axis: the modelled y axes carry the gap; x and z are reported beside it
    out["sensor_axis"] = [
        _part(
            "sensor_axis",
            f"{leaf}_y",
            "",
            float(np.sum(res.r[leaf][res.held] ** 2)) / total,
            float(np.sum(res.r[leaf][res.held] ** 2)) / ref_energy,
        )
        for leaf in res.r
    ]

    # response amplitude: envelope of the measured relative displacement, quantile bins
    env = {leaf: np.abs(hilbert(data.z_f[leaf])) for leaf in res.r}
    all_env = np.concatenate([env[k][res.held] for k in res.r])
    edges_a = np.quantile(all_env, AMPLITUDE_QUANTILES)
    parts = []
    for j in range(edges_a.size - 1):
        lo, hi = edges_a[j], edges_a[j + 1]
        e, n = 0.0, 0
        for leaf in res.r:
            sel = res.held & (env[leaf] >= lo) & ((env[leaf] < hi) | (j == edges_a.size - 2))
            e += float(np.sum(res.r[leaf][sel] ** 2))
            n += int(np.sum(sel))
        part = _part("amplitude", [float(lo), float(hi)], "m", e / total, e / ref_energy)
        part["sample_fraction"] = n / all_env.size
        parts.append(part)
    out["amplitude"] = parts
    return out


def unmodelled_axes(data: GapData, split: BlockSplit) -> dict[str, float]:
    """x and z door axes against a rigid door (door = portal): their normalised residual."""
    held = split.mask("held_out")
    return {
        key: float(np.sum(r[held] ** 2) / max(np.sum(data.other_ref[key][held] ** 2), 1e-300))
        for key, r in data.other_axes.items()
    }


def _part(kind, rng, unit, share, gap) -> dict:
    return {"kind": kind, "range": rng, "unit": unit, "share": float(share), "gap": float(gap)}


def where(split_parts: dict[str, list[dict]], cover: float = 0.6, max_parts: int = 4,
          floor_gaps: dict[str, list[float]] | None = None) -> list[dict]:
    """Per kind, the largest parts that together hold `cover` of the gap (adjacent bands and
    windows merged), most important first. floor_gaps: per kind the gap each part holds in a
    door that IS the model (the floor's replicates): the shares are then of the gap above it,
    where the model misses the data beyond what noise and unmeasured forcing leave."""
    out = []
    for kind, parts in split_parts.items():
        if not parts:
            continue
        mine = (floor_gaps or {}).get(kind)
        if mine is not None and len(mine) == len(parts):
            excess = np.maximum(np.array([p["gap"] for p in parts]) - np.nan_to_num(mine), 0.0)
            if excess.sum() > 0:
                parts = [{**p, "share": float(e / excess.sum()), "floor_gap": float(f)}
                         for p, e, f in zip(parts, excess, mine, strict=True)]
        if kind in ("band", "window"):
            parts = _merge_adjacent(parts, cover)
        ranked = sorted(parts, key=lambda p: p["share"], reverse=True)
        acc = 0.0
        for p in ranked[:max_parts]:
            out.append(p)
            acc += p["share"]
            if acc >= cover:
                break
    return out


def _merge_adjacent(parts: list[dict], cover: float) -> list[dict]:
    """Keep the parts needed for `cover`, then fuse neighbours into one range."""
    ranked = sorted(range(len(parts)), key=lambda i: parts[i]["share"], reverse=True)
    keep, acc = set(), 0.0
    for i in ranked:
        keep.add(i)
        acc += parts[i]["share"]
        if acc >= cover:
            break
    merged, run = [], None
    for i, p in enumerate(parts):
        if i in keep and run is not None and abs(run["range"][1] - p["range"][0]) < 1e-9:
            run["range"][1] = p["range"][1]
            run["share"] += p["share"]
            run["gap"] += p["gap"]
        elif i in keep:
            run = dict(p, range=list(p["range"]))
            merged.append(run)
        else:
            run = None
    return merged
