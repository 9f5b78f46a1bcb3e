"""Regenerate the bundled sample: bags/sample.csv (g, thesis layout with a header),
bags/sample_mcap/ (rosbag2 mcap, m/s^2) and bags/sample_truth.json (the simulator's ground
truth), from the simulator with a fixed seed.

    .venv/bin/python tools/make_sample.py
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np

from busdoor_ros.core.bags import read_bag, write_bag
from busdoor_ros.core.recording import read_csv, write_csv
from busdoor_ros.core.sim import Scenario, simulate

SEED = 20260213  # fixed: the sample must not change between runs
BAGS = Path(__file__).resolve().parents[1] / "bags"
MAX_BYTES = 5_000_000


def main() -> int:
    result = simulate(Scenario(), seed=SEED)  # the thesis' test: 256 Hz, 52.836 s, class C road
    rec = result.recording
    csv_path, bag_path = BAGS / "sample.csv", BAGS / "sample_mcap"
    BAGS.mkdir(exist_ok=True)
    shutil.rmtree(bag_path, ignore_errors=True)
    write_csv(rec, csv_path)
    write_bag(read_csv(csv_path), bag_path)  # from the CSV as shipped, so both hold the same data
    from_csv, from_bag = read_csv(csv_path).in_units("m/s^2"), read_bag(bag_path)
    same = np.array_equal(from_csv.time_s, from_bag.time_s) and all(
        np.array_equal(from_csv.accel[s], from_bag.accel[s]) for s in rec.sensors
    )
    size = csv_path.stat().st_size + sum(p.stat().st_size for p in bag_path.iterdir())
    truth = result.truth
    summary = {  # the simulator's ground truth, for tests and benches that use the sample
        "seed": SEED,
        "scenario": "Scenario() defaults",
        "f0_hz": truth.f0_hz,
        "zeta": truth.zeta,
        "excitation_hz": truth.excitation_hz,
    }
    (BAGS / "sample_truth.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"{csv_path}, {bag_path}: {rec.n_samples} samples at {rec.fs_hz:g} Hz, {size} bytes")
    print(f"truth: {summary}")
    if not same or size > MAX_BYTES:
        print(f"error: CSV and bag differ ({not same}) or sample exceeds {MAX_BYTES} bytes")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
