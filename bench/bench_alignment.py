"""What putting independently clocked sensors on one grid costs analyzer_node.

    .venv/bin/python bench/bench_alignment.py [--seconds 80] [--rounds 3]

The analyzer node's own work (its raw Imu callback with batching, the pushes, the grid
resampling and every hop's estimate; no DDS, so the machine's other load and the middleware do
not blur it) is fed the same simulated 3-sensor data twice per round: once with shared stamps
(every sensor on the portal's clock: the resampler passes them through) and once with three
clocks (left 1.3 ms late and 100 ppm fast, right 2.7 ms late and 60 ppm slow: every door
sample is interpolated). Messages per CPU second of each, alternated over rounds, and their
ratio (aim: >= 0.9). The best round of each is compared: on a shared machine other processes
only ever slow a round down, so the fastest is the closest to the code's own cost.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from bench_analyzer_speed import node_capacity

from busdoor_ros.core.sim import Scenario, simulate

CLOCKS = {"portal": (0.0, 0.0), "left": (1.3e-3, 100.0), "right": (2.7e-3, -60.0)}


def messages(rec, independent: bool):
    from rclpy.serialization import serialize_message

    from busdoor_ros.nodes import common

    out = []
    for sensor in rec.sensors:
        offset_s, ppm = CLOCKS[sensor] if independent else (0.0, 0.0)
        t = offset_s + np.arange(rec.n_samples) / (rec.fs_hz * (1 + ppm * 1e-6))
        ns = np.round(t * 1e9).astype(np.int64)
        accel, frame = rec.accel_ms2(sensor), common.frame_id(sensor)
        out += [
            (int(ns[i]), sensor, serialize_message(common.make_imu(int(ns[i]), accel[i], frame)))
            for i in range(rec.n_samples)
        ]
    out.sort(key=lambda m: m[0])  # arrival in time order, as from three drivers
    return [(sensor, raw) for _, sensor, raw in out]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=80.0)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    rec = simulate(Scenario(duration_s=args.seconds), seed=2).recording
    cases = {"shared stamps": messages(rec, False), "three clocks": messages(rec, True)}
    rates: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.rounds):
        for name, msgs in cases.items():
            rate, updates = node_capacity(msgs)
            rates[name].append(rate)
    n = len(cases["shared stamps"])
    print(f"analyzer_node own work, {n} messages ({args.seconds:g} s x 3 sensors at 256 Hz), "
          f"{updates} estimates, {args.rounds} rounds, best round, msg per CPU s:")  # fmt: skip
    best = {k: float(np.max(v)) for k, v in rates.items()}
    for name, value in best.items():
        rounds = ", ".join(f"{r:,.0f}" for r in rates[name])
        print(f"  {name:14s} {value:10,.0f}  (rounds: {rounds})")
    ratio = best["three clocks"] / best["shared stamps"]
    print(f"ratio three clocks / shared stamps: {ratio:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
