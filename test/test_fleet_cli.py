"""`busdoor simulate fleet` -> `busdoor fleet analyze` (Dask LocalCluster, DuckDB store) ->
`busdoor fleet trend`: the store holds the simulator's doors, a bad file is one failure row,
re-runs are idempotent, a killed run keeps its committed rows, and the worn door is alarmed."""

import json
import os
import signal
import subprocess
import sys
import time
from datetime import datetime

import pytest

from busdoor_ros.cli import main
from busdoor_ros.core.fleet.store import FleetStore

BUSDOOR = [sys.executable, "-c", "import sys; from busdoor_ros.cli import main; sys.exit(main())"]


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fleet")
    root = tmp / "fleet"
    assert main(["simulate", "fleet", str(root), "--buses", "2", "--days", "8", "--per-day", "1",
                 "--wear", "1", "--seed", "3", "--duration", "25", "--jobs", "2"]) == 0
    bad = root / "bus001" / "2026-04-01T06-00-00.csv"
    bad.write_text("time [s],left_y [g]\n0.0,oops\n")
    (root / "bus001" / "notes.txt").write_text("not a recording")
    truth = json.loads((tmp / "fleet.truth.json").read_text())
    return tmp, root, truth, bad


def test_analyze_stores_the_doors_and_a_failure_then_reruns_idempotently(fleet, capsys):
    tmp, root, truth, bad = fleet
    db = tmp / "store.duckdb"
    assert main(["fleet", "analyze", str(root), "--db", str(db), "--workers", "2"]) == 1
    out = capsys.readouterr()
    assert "notes.txt" in out.err and "skipped" in out.err  # reported, not silent
    assert "16 analysed, 1 failed, 0 already" in out.out
    with FleetStore(db, read_only=True) as store:
        rows = store.door_rows()
        failed = store.failed()
    assert len(rows) == 16 * 2
    assert list(failed) == ["bus001/2026-04-01T06-00-00.csv"]
    assert "row 1" in failed["bus001/2026-04-01T06-00-00.csv"]
    by_start = {(r["bus"], datetime.fromisoformat(r["start_utc"])): r
                for r in truth["recordings"]}
    for row in rows:
        want = by_start[(row["bus"], row["start_utc"])]
        f0 = want["f0_hz"][row["door"]]
        assert abs(row["f0_hz"] - f0) < 0.01 * f0  # the door's own eigenfrequency
        assert row["f0_lo_hz"] < row["f0_hz"] < row["f0_hi_hz"]
        assert row["duration_s"] == pytest.approx(25.0, abs=0.01)
    assert main(["fleet", "analyze", str(root), "--db", str(db), "--quiet"]) == 0
    assert "0 analysed, 0 failed, 17 already in the store" in capsys.readouterr().out
    # a fleet row is what `busdoor analyze FILE` says of that file (one core, one answer)
    first = rows[0]
    single = tmp / "single.json"
    assert main(["analyze", str(root / first["recording"]), "--json", str(single)]) == 0
    est = json.loads(single.read_text())["sensors"][first["door"]]
    assert (first["f0_hz"], first["zeta"]) == (est["f0_hz"], est["zeta"])
    assert [first["f0_lo_hz"], first["f0_hi_hz"]] == est["f0_hz_ci95"]


def test_trend_alarms_the_worn_door_only_and_writes_the_report(fleet, tmp_path):
    tmp, root, truth, _ = fleet
    db = tmp / "store.duckdb"
    if not db.exists():
        assert main(["fleet", "analyze", str(root), "--db", str(db), "--quiet"]) in (0, 1)
    alarms_json = tmp_path / "alarms.json"
    assert main(["fleet", "trend", "--db", str(db), "--json", str(alarms_json),
                 "--report", str(tmp_path / "report")]) == 0
    alarms = json.loads(alarms_json.read_text())["alarms"]
    worn = {(b, d) for b, ds in truth["doors"].items() for d, t in ds.items()
            if t["wear_start_day"] is not None}
    assert {(a["bus"], a["door"]) for a in alarms} == worn
    page = (tmp_path / "report" / "index.html").read_text()
    assert page.index("Alarms") < page.index("Doors")  # the overview first
    assert len(list((tmp_path / "report").glob("*.png"))) == 4  # one plot per door


def test_a_killed_run_keeps_its_rows_and_the_rerun_does_the_rest(fleet):
    tmp, root, _, _ = fleet
    db = tmp / "killed.duckdb"
    proc = subprocess.Popen(
        BUSDOOR + ["fleet", "analyze", str(root), "--db", str(db), "--workers", "1"],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, start_new_session=True,
        env={**os.environ, "COLUMNS": "120"},
    )
    seen, deadline, buffer = 0, time.monotonic() + 120, b""
    try:
        while seen < 3 and time.monotonic() < deadline:
            chunk = os.read(proc.stderr.fileno(), 4096)
            if not chunk:
                break
            buffer += chunk
            done = [int(part.split(b"/")[0].split()[-1]) for part in buffer.split(b"\r")
                    if b"/17 [" in part]
            seen = max(done, default=0)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the CLI and its Dask workers, mid-run
        proc.wait()
    assert 3 <= seen < 17, f"progress seen: {seen}"
    with FleetStore(db) as store:  # the write-ahead log is replayed: nothing committed is lost
        assert len(store.analysed()) + len(store.failed()) >= seen
    result = subprocess.run(BUSDOOR + ["fleet", "analyze", str(root), "--db", str(db), "--quiet",
                                       "--workers", "1"], capture_output=True, text=True)
    line = next(x for x in result.stdout.splitlines() if "recordings under" in x)
    analysed = int(line.split(": ")[1].split(" analysed")[0])
    failed = int(line.split(" analysed, ")[1].split(" failed")[0])
    already = int(line.split(" failed, ")[1].split(" already")[0])
    assert already >= seen and analysed + failed + already == 17
    with FleetStore(db, read_only=True) as store:
        assert len(store.analysed()) == 16 and len(store.failed()) == 1


def test_a_given_scheduler_runs_the_same_tasks_and_gap_fills_its_columns(tmp_path):
    from distributed import LocalCluster

    root = tmp_path / "fleet"
    assert main(["simulate", "fleet", str(root), "--buses", "1", "--days", "4", "--per-day", "1",
                 "--wear", "0", "--seed", "1", "--duration", "30", "--jobs", "1"]) == 0
    one, *extra = sorted(root.glob("*/*.csv"))  # a fleet has 4 days at least; one is enough
    for path in extra:
        path.unlink()
    db = tmp_path / "gap.duckdb"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster:
        assert main(["fleet", "analyze", str(root), "--db", str(db), "--quiet", "--gap",
                     "--scheduler", cluster.scheduler_address]) == 0
    with FleetStore(db, read_only=True) as store:
        rows = store.door_rows()
    assert [r["door"] for r in rows] == ["left", "right"]
    # the simulated doors are linear: the base-excited SDOF is adequate, no effect named
    assert {(r["gap_verdict"], r["gap_effect"]) for r in rows} == {("adequate", "none")}
    # and a fleet row is what `busdoor gap diagnose FILE` says of that file (one core, one answer)
    single = tmp_path / "single.json"
    assert main(["gap", "diagnose", str(one), "--json", str(single)]) == 0
    diag = json.loads(single.read_text())
    for r in rows:
        assert (r["gap_before"], r["gap_after"]) == (diag["gap_before"], diag["gap_after"])
