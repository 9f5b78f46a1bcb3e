"""`busdoor analyze FOLDER`: a fleet of recordings in a process pool gives, per recording, the
numbers a single-file run gives, and a bad file is counted and named, never dropped silently."""

import json

from busdoor_ros.cli import main
from busdoor_ros.core.recording import write_csv
from busdoor_ros.core.sim import Scenario, simulate


def test_fleet_equals_single_runs_and_reports_failures(tmp_path):
    fleet = tmp_path / "fleet"
    fleet.mkdir()
    truths = {}
    for seed in (1, 2):
        result = simulate(Scenario(duration_s=25.0), seed=seed)
        write_csv(result.recording, fleet / f"drive{seed}.csv")
        truths[f"drive{seed}.csv"] = result.truth
    (fleet / "broken.csv").write_text("time,left_y\n0.0,oops\n")
    (fleet / "notes.txt").write_text("not a recording\n")

    assert main([
        "analyze", str(fleet), "--jobs", "2", "--json", str(tmp_path / "fleet.json")
    ]) == 1  # one recording failed
    fleet_out = json.loads((tmp_path / "fleet.json").read_text())
    assert set(fleet_out["failed"]) == {str(fleet / "broken.csv")}
    assert "broken.csv" in fleet_out["failed"][str(fleet / "broken.csv")]
    assert len(fleet_out["recordings"]) == 2  # notes.txt is not a recording

    for name, truth in truths.items():
        single = tmp_path / f"{name}.json"
        assert main(["analyze", str(fleet / name), "--json", str(single)]) == 0
        want = json.loads(single.read_text())["sensors"]
        got = fleet_out["recordings"][str(fleet / name)]["sensors"]
        assert got == want
        for door in ("left", "right"):  # and the numbers are the door's physics
            lo, hi = got[door]["f0_hz_ci95"]
            assert abs(got[door]["f0_hz"] - truth.f0_hz[door]) < 0.01 * truth.f0_hz[door]
            assert lo < got[door]["f0_hz"] < hi
