"""Fleet scale: `busdoor fleet analyze` on a Dask LocalCluster against the process pool of
`busdoor analyze FOLDER` and against one process, on the same simulated files in the same run
(alternating, fresh store each time), and the DuckDB store's size per recording.

    .venv/bin/python bench/bench_fleet_scale.py [buses] [days] [per_day] [duration_s] [repeats]
"""

from __future__ import annotations

import contextlib
import io
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from busdoor_ros.cli import main as busdoor


def timed(argv: list[str], ok=(0,)) -> float:
    start = time.perf_counter()
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = busdoor(argv)
    if code not in ok:
        raise SystemExit(f"{' '.join(argv[:2])} failed with {code}: {err.getvalue()[-500:]}")
    return time.perf_counter() - start


def _startup(db: Path, root: Path) -> float:
    """Wall of a re-run with nothing left to do but to start the cluster: its fixed cost."""
    from busdoor_ros.core.fleet.layout import scan_fleet
    from busdoor_ros.core.fleet.run import _client

    start = time.perf_counter()
    scan_fleet(root)
    with _client(None, 0) as client:
        client.scheduler_info()
    return time.perf_counter() - start


def main(buses=4, days=6, per_day=2, duration_s=120.0, repeats=2) -> None:
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        root = tmp / "fleet"
        timed(["simulate", "fleet", str(root), "--buses", str(buses), "--days", str(days),
               "--per-day", str(per_day), "--wear", "1", "--duration", str(duration_s)])
        flat = tmp / "flat"  # the same files, in the flat folder `analyze FOLDER` takes
        flat.mkdir()
        files = sorted(root.glob("*/*.csv"))
        for f in files:
            (flat / f"{f.parent.name}_{f.name}").symlink_to(f)
        n = len(files)
        runs = {"dask": [], "pool": [], "one": []}
        sizes, startup = [], []
        for i in range(repeats):
            db = tmp / f"store{i}.duckdb"
            runs["dask"].append(timed(["fleet", "analyze", str(root), "--db", str(db), "--quiet"]))
            startup.append(_startup(db, root))
            wal = sum(p.stat().st_size for p in tmp.glob(f"{db.name}.wal"))
            sizes.append(db.stat().st_size + wal)
            runs["pool"].append(timed(["analyze", str(flat), "--jobs", str(cores)]))
            runs["one"].append(timed(["analyze", str(flat), "--jobs", "1"]))
        import duckdb

        con = duckdb.connect(str(tmp / "store0.duckdb"), read_only=True)
        con.execute(f"COPY doors TO '{tmp / 'doors.parquet'}' (FORMAT parquet)")
        n_rows = con.execute("SELECT count(*) FROM doors").fetchone()[0]
        con.close()
        parquet = (tmp / "doors.parquet").stat().st_size
    med = {k: statistics.median(v) for k, v in runs.items()}
    print(f"{n} recordings x {duration_s:g} s ({buses} buses x {days} days x {per_day}), "
          f"{cores} cores, median of {repeats}, wall including start-up")
    print(f"{'how':>34}{'wall s':>9}{'recordings/s':>14}{'vs one':>8}")
    for key, label in (("dask", f"fleet analyze, LocalCluster {cores}"),
                       ("pool", f"analyze FOLDER --jobs {cores}"),
                       ("one", "analyze FOLDER --jobs 1")):
        print(f"{label:>34}{med[key]:>9.2f}{n / med[key]:>14.2f}{med['one'] / med[key]:>8.2f}")
    print(f"Dask / process pool: {med['pool'] / med['dask']:.2f} x the throughput; starting and "
          f"stopping the LocalCluster alone takes {statistics.median(startup):.1f} s")
    size = statistics.median(sizes)
    print(f"store: {size / 1024:.0f} KiB for {n} recordings ({n_rows} door rows): "
          f"{size / n / 1024:.1f} KiB per recording (DuckDB file, 256 KiB blocks); "
          f"as Parquet {parquet / n:.0f} B per recording")


if __name__ == "__main__":
    conv = (int, int, int, float, int)
    main(*(c(a) for c, a in zip(conv, sys.argv[1:], strict=False)))
