"""`fleet trend --report DIR`: index.html with the fleet overview first, then one trend plot per
door (f0 and zeta with their daily 95 % intervals, baseline and wander band, alarms marked);
the plots are PNGs beside the page."""

from __future__ import annotations

import html
from collections import defaultdict
from pathlib import Path

from busdoor_ros.core.fleet.trend import TrendResult


def write_report(result: TrendResult, folder: str | Path, store: str = "") -> Path:
    import matplotlib  # a second of imports, only for a report

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    doors: dict = defaultdict(dict)
    for s in result.series:
        doors[(s.bus, s.door)][s.quantity] = s
    alarmed = {(a.bus, a.door) for a in result.alarms}
    sections = []
    for (bus, door), by_q in sorted(doors.items(), key=lambda kv: (kv[0] not in alarmed, kv[0])):
        png = f"{bus}_{door}.png"
        fig, axes = plt.subplots(2, 1, figsize=(8, 4.6), sharex=True)
        for ax, quantity, unit in zip(axes, ("f0", "zeta"), ("Hz", "-"), strict=True):
            s = by_q.get(quantity)
            if s is None:
                ax.text(0.5, 0.5, "no estimates", transform=ax.transAxes, ha="center")
                continue
            ax.errorbar(s.days, s.value, yerr=[s.value - s.lo, s.hi - s.value], fmt="o", ms=2.5,
                        lw=0.8, color="C0", label="daily value, 95 % interval")
            if s.baseline == s.baseline:  # not NaN: judged
                band = s.baseline * s.wander_rel * 1.96
                ax.axhline(s.baseline, color="C2", lw=0.8, label="baseline")
                ax.axhspan(s.baseline - band, s.baseline + band, color="C2", alpha=0.12,
                           label="normal wander (95 %)")
            if s.alarm:
                ax.axvline(s.alarm.since, color="C3", ls="--", lw=1.0,
                           label=f"change since {s.alarm.since}")
                ax.axvline(s.alarm.alarmed_on, color="C3", lw=1.0, label="alarm")
            ax.set_ylabel(f"{quantity} [{unit}]")
            ax.legend(fontsize=7, loc="best")
        axes[-1].set_xlabel("day (UTC)")
        fig.suptitle(f"{bus} {door}", fontsize=10)
        fig.autofmt_xdate()
        fig.tight_layout()
        fig.savefig(folder / png, dpi=80)
        plt.close(fig)
        flag = " (alarm)" if (bus, door) in alarmed else ""
        sections.append(f'<h3 id="{bus}_{door}">{html.escape(bus)} {html.escape(door)}{flag}</h3>'
                        f'<img src="{png}" alt="trend of {bus} {door}">')
    page = folder / "index.html"
    page.write_text(_page(result, store, doors, sections))
    return page


def _page(result: TrendResult, store: str, doors: dict, sections: list[str]) -> str:
    rows = "".join(
        f'<tr><td><a href="#{a.bus}_{a.door}">{html.escape(a.bus)}</a></td>'
        f"<td>{html.escape(a.door)}</td><td>{a.quantity}</td><td>{a.since}</td>"
        f"<td>{a.alarmed_on}</td><td>{100 * a.change_rel:+.2f} %</td>"
        f"<td>{a.confidence:.3f}</td></tr>"
        for a in sorted(result.alarms, key=lambda a: (a.since, a.bus, a.door))
    )
    buses = {b for b, _ in doors}
    unused = "".join(f"<li>{html.escape(k)}: {v} row(s)</li>" for k, v in result.unused.items())
    short = "".join(f"<li>{b} {d} {q}</li>" for b, d, q in result.short)
    return (
        "<!doctype html><html><head><meta charset='utf-8'><title>busdoor fleet trend</title>"
        "<style>body{font-family:sans-serif;max-width:60em}td,th{padding:2px 8px}"
        "table{border-collapse:collapse}tr:nth-child(even){background:#eee}</style></head><body>"
        f"<h1>Fleet trend</h1><p>store {html.escape(store)}: {len(buses)} buses, "
        f"{len(doors)} doors, {len(result.alarms)} alarm(s) on "
        f"{len({(a.bus, a.door) for a in result.alarms})} door(s).</p>"
        "<h2>Alarms</h2><table><tr><th>bus</th><th>door</th><th>quantity</th><th>since</th>"
        "<th>alarmed on</th><th>change</th><th>confidence</th></tr>"
        f"{rows or '<tr><td colspan=7>none</td></tr>'}</table>"
        + (f"<h2>Rows not used</h2><ul>{unused}</ul>" if unused else "")
        + (f"<h2>Too few days to judge</h2><ul>{short}</ul>" if short else "")
        + "<h2>Doors (alarmed first)</h2>" + "".join(sections) + "</body></html>"
    )
