"""A report a person reads: Markdown with PNG plots (matplotlib, Agg backend).

Plots: door y spectra measured vs baseline vs augmented (held-out blocks), the baseline residual's
spectrogram, the gap by frequency band and by response amplitude (before and after).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from busdoor_ros.core.errors import BusdoorError
from busdoor_ros.core.outputs import atomic_output, write_text_atomic


def write_report(diag, out_dir: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.signal import spectrogram, welch

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BusdoorError(f"--report {out}: cannot create ({exc.strerror})") from None
    if diag.signals is None:
        raise BusdoorError("the diagnosis' signals stay in the process that made it: report there")
    data, before, after = diag.signals.data, diag.signals.before, diag.signals.after
    fs = data.fs_hz
    held = before.held
    nper = int(4 * fs)

    # 1. spectra on the held-out samples: measured, baseline prediction, augmented prediction
    fig, axes = plt.subplots(1, len(data.doors), figsize=(6 * len(data.doors), 4), squeeze=False)
    for ax, leaf in zip(axes[0], data.doors, strict=True):
        meas = before.ref[leaf][held]
        for sig, label in ((meas, "measured"),
                           (meas - before.r[leaf][held], f"baseline ({diag.baseline})"),
                           (meas - after.r[leaf][held], f"base-excited + {diag.effect}"),
                           (after.r[leaf][held], "residual after")):
            f_hz, p = welch(sig, fs=fs, nperseg=nper)
            ax.semilogy(f_hz, p, label=label, lw=1)
        ax.set(title=f"{leaf} y, held-out", xlabel="frequency (Hz)", ylabel="PSD ((m/s^2)^2/Hz)")
        ax.legend(fontsize=8)
    _save(fig, out / "spectra.png")

    # 2. spectrogram of the baseline residual (held-out blocks, zero elsewhere)
    leaf = data.doors[0]
    fig, ax = plt.subplots(figsize=(10, 4))
    f_hz, t_s, sxx = spectrogram(before.r[leaf], fs=fs, nperseg=int(fs), noverlap=int(fs) // 2)
    ax.pcolormesh(t_s, f_hz, 10 * np.log10(sxx + 1e-12), shading="auto")
    ax.set(title=f"{leaf} y residual of the baseline (dB), held-out blocks", xlabel="time (s)",
           ylabel="frequency (Hz)", ylim=(0, min(60, fs / 2)))
    _save(fig, out / "residual_spectrogram.png")

    # 3. gap by band and by amplitude, before and after
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4))
    labelled = ((diag.splits, f"before ({diag.baseline})"),
                (diag.splits_after, f"after (base-excited + {diag.effect})"))
    for parts, label in labelled:
        bands = parts["band"]
        centres = [0.5 * (b["range"][0] + b["range"][1]) for b in bands]
        a1.semilogy(centres, [max(b["gap"], 1e-9) for b in bands], drawstyle="steps-mid",
                    label=label)
        amps = parts["amplitude"]
        names = [f"{1e3 * p['range'][0]:.3g}-{1e3 * p['range'][1]:.3g}" for p in amps]
        a2.plot(names, [p["gap"] for p in amps], "o-", label=label)
    a1.set(title="gap by 1 Hz band", xlabel="frequency (Hz)", ylabel="gap contribution")
    a2.set(title="gap by response amplitude", xlabel="|z| envelope (mm)", ylabel="gap contribution")
    a1.legend()
    a2.legend()
    _save(fig, out / "gap_splits.png")

    rows = "\n".join(
        f"| {c.name} | {c.gap:.4g} | {100 * c.improvement_rel:+.1f} % | {c.block_wins} | "
        f"{'yes' if c.significant else 'no'} |" for c in diag.ranking
    )
    where = "\n".join(
        f"| {w['kind']} | {_range(w)} | {100 * w['share']:.1f} % |" for w in diag.where
    )
    text = f"""# Sim-to-real gap: {diag.source or 'recording'}

**Effect: `{diag.effect}`** -- held-out gap {diag.gap_before:.4g} (baseline `{diag.baseline}`)
-> {diag.gap_after:.4g} with the effect (shrink {diag.shrink:.3g}). The base-excited SDOF alone
gives {diag.gap_base:.4g}. Gap = held-out residual energy / energy of the measured door y
acceleration (0.5 Hz to Nyquist); training and held-out blocks interleave (held out:
{', '.join(f'{a:.1f}-{b:.1f} s' for a, b in diag.split.held_out_s())}).

## Ranking (held-out)

| effect | gap | improvement | blocks better | significant |
| --- | --- | --- | --- | --- |
{rows}

Decision: cross-validated margin, an effect must improve the held-out gap by at least
{100 * diag.settings.margin_rel:.0f} % of the gap above the floor, raising the residual energy in at
most one held-out block (a change below a tenth of its noise floor is a tie).

## Where the gap lies (before)

| kind | range | share |
| --- | --- | --- |
{where}

![spectra](spectra.png)

![residual spectrogram](residual_spectrogram.png)

![gap by band and amplitude](gap_splits.png)
"""
    path = out / "report.md"
    write_text_atomic(path, text)
    return path


def _range(w: dict) -> str:
    r = w["range"]
    if isinstance(r, str):
        return r
    if w["unit"] == "m":
        return f"{1e3 * r[0]:.3g}-{1e3 * r[1]:.3g} mm"
    return f"{r[0]:.4g}-{r[1]:.4g} {w['unit']}"


def _save(fig, path: Path) -> None:
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=90, format=Path(path).suffix.lstrip(".") or "png")
    import matplotlib.pyplot as plt

    plt.close(fig)
