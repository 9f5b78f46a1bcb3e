"""Soak: one simulated hour through the whole graph (busdoor_ros.graph.Graph) in one process.

The simulator makes the drive (seeded, truth known); replay_node plays it flat out (rate
factor 0: as fast as the graph takes it) into analyzer, model, gap and recorder on one
executor (--executor, default the graph's), exactly as `graph` runs them. Reported: replay
published vs recorder written vs analyzer received (no message may be lost), RSS at start /
middle / end (flat memory), the effective rate factor, and the analyzer's last f0 against the
simulator's truth.

    .venv/bin/python bench/bench_soak.py [--sim-s 3600] [--seed 1] [--threads 4]
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402

from busdoor_ros.core.bags import read_recording  # noqa: E402
from busdoor_ros.core.recording import write_csv  # noqa: E402
from busdoor_ros.core.sim.scenario import Scenario, simulate  # noqa: E402
from busdoor_ros.graph import DEFAULTS, Graph  # noqa: E402
from busdoor_ros.nodes.common import EXECUTORS  # noqa: E402


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def params_file(path: Path, csv: Path, bags: Path) -> None:
    path.write_text(f"""
/**/replay_node:
  ros__parameters: {{recording: "{csv}", rate_factor: 0.0, wait_for_subscribers_s: 10.0}}
/**/analyzer_node:
  ros__parameters: {{sensors: [portal, left, right], reference_sensor: portal, window_s: 60.0,
                     hop_s: 5.0}}
/**/model_node:
  ros__parameters: {{model: sdof, base_topic: /busdoor/portal/imu, output_sensor: left}}
/**/recorder_node:
  ros__parameters: {{directory: "{bags}", split_duration_s: 600.0, reliable: true}}
""")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sim-s", type=float, default=3600.0, help="simulated drive length")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--threads", type=int, default=4)
    parser.add_argument("--executor", default=DEFAULTS["executor"], choices=EXECUTORS)
    parser.add_argument("--nodes", default=",".join(DEFAULTS["nodes"]))
    parser.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    args = parser.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="bench_soak_"))
    t0 = time.monotonic()
    sim = simulate(Scenario(duration_s=args.sim_s), seed=args.seed)
    csv = tmp / "drive.csv"
    write_csv(sim.recording, csv)
    truth = {k: round(v, 3) for k, v in sim.truth.f0_hz.items()}
    f0_true, zeta_true = sim.truth.f0_hz, sim.truth.zeta
    n_total = sim.recording.n_samples * len(sim.recording.sensors)
    del sim  # the graph's memory is measured, not the simulator's arrays
    gc.collect()
    print(f"# simulated {args.sim_s:g} s (seed {args.seed}) in {time.monotonic() - t0:.0f} s; "
          f"truth f0 {truth}; {os.cpu_count()} CPUs; load {os.getloadavg()[0]:.1f}")  # fmt: skip
    params = tmp / "soak.yaml"
    params_file(params, csv, tmp / "bags")

    context = Context()
    rclpy.init(args=["soak", "--ros-args", "--params-file", str(params)], context=context,
               domain_id=args.domain)  # fmt: skip
    plan = {**DEFAULTS, "source": "replay", "threads": args.threads, "executor": args.executor,
            "nodes": [n for n in args.nodes.split(",") if n]}  # fmt: skip
    graph = Graph(plan, context)
    replay, analyzer, recorder, model, gap = (
        graph.node(n) for n in ("replay_node", "analyzer_node", "recorder_node", "model_node",
                                "gap_node"))  # fmt: skip
    print(f"# nodes: {', '.join(n.get_name() for n in graph.nodes)}; skipped: {graph.skipped}")
    analyzed = [0]
    if analyzer is not None:
        on_imu = analyzer._on_imu

        def counting(sensor, msg):
            analyzed[0] += 1
            on_imu(sensor, msg)

        analyzer._on_imu = counting  # the subscription's lambda looks the method up per call
    portal_topic = "/busdoor/portal/imu"

    def published() -> int:
        return sum(replay.counts.values())

    # every subscriber: (messages it took, messages published on the topics it takes)
    takers = {
        "recorder": lambda: (recorder.recorder.stats.messages, published()),
        "analyzer": lambda: (analyzed[0], published()),
        "model": lambda: (model.published, replay.counts[portal_topic]),
        "gap": lambda: (sum(gap.received.values()), published()),
    }
    present = {"recorder": recorder, "analyzer": analyzer, "model": model, "gap": gap}
    takers = {name: f for name, f in takers.items() if present[name] is not None}

    def row() -> None:
        wall = time.monotonic() - start_wall
        sim_done = args.sim_s * published() / n_total
        f0 = {door: _last_f0(analyzer, door) for door in ("left", "right")}
        taken = " ".join(f"{takers[n]()[0]:9d}" for n in takers)
        cpu = time.process_time() - start_cpu  # this process, every thread (not gap's worker)
        print(f"{wall:7.0f} {cpu:6.0f} {_steal_pct():6.1f} {sim_done:7.0f} "
              f"{sim_done / max(wall, 1e-9):6.2f} {published():9d} {taken} {rss_mb():7.0f} "
              f"{f0['left']:8.3f} {f0['right']:8.3f} {gap.runs if gap else 0:5d}",
              flush=True)  # fmt: skip

    print(f"{'wall s':>7} {'CPU s':>6} {'steal%':>6} {'sim s':>7} {'x real':>6} {'published':>9} "
          + " ".join(f"{n:>9}" for n in takers)
          + f" {'RSS MB':>7} {'f0 left':>8} {'f0 right':>8} {'gap #':>5}")  # fmt: skip
    start_wall, start_cpu, rss = time.monotonic(), time.process_time(), {"start": rss_mb()}
    _steal_pct()
    marks = [0.0, 0.25, 0.5, 0.75]
    try:
        while not replay.done:
            graph.executor.spin_once(timeout_sec=0.05)
            share = published() / n_total
            if marks and share >= marks[0]:
                marks.pop(0)
                if share >= 0.5 and "middle" not in rss:
                    rss["middle"] = rss_mb()
                row()
        drain_until = time.monotonic() + 20
        while time.monotonic() < drain_until and any(f()[0] < f()[1] for f in takers.values()):
            graph.executor.spin_once(timeout_sec=0.05)
        rss["end"] = rss_mb()
        row()
        lost = {name: f()[1] - f()[0] for name, f in takers.items()}
    finally:
        graph.close()  # closes the recorder's split
        context.try_shutdown()
    wall = time.monotonic() - start_wall
    print(f"# executor {args.executor}; published {published()} of {n_total}; lost per "
          f"subscriber {lost}; recorder splits "
          f"{recorder.recorder.stats.splits_closed if recorder else '-'}; gap diagnoses "
          f"{gap.runs if gap else '-'}, last effect {gap.last.effect if gap and gap.last else '-'}")
    print(
        f"# RSS MB start {rss['start']:.0f}, middle {rss.get('middle', float('nan')):.0f}, "
        f"end {rss['end']:.0f}; wall {wall:.0f} s = {args.sim_s / wall:.2f} x real time"
    )
    # every closed split opens and holds its share: their samples add up to the drive's
    splits = sorted((tmp / "bags").glob("busdoor_*"))
    rows = [read_recording(split).n_samples for split in splits]
    print(f"# {len(splits)} closed splits read back: {sum(rows)} rows x 3 sensors "
          f"(drive {n_total // 3}); rows per split {rows}")  # fmt: skip
    for door, f0 in f0_true.items():
        est = _last_estimate(analyzer, door)
        if est is not None:
            zeta = zeta_true[door]
            print(f"# {door}: at the end f0 {est.f0_hz:.3f} Hz (truth {f0:.3f}, "
                  f"{100 * (est.f0_hz / f0 - 1):+.2f} %), zeta {est.zeta:.4f} (truth "
                  f"{zeta:.4f}, {100 * (est.zeta / zeta - 1):+.1f} %)")  # fmt: skip
    return 0


def _f0(result, door):
    """The analyzer's f0 estimate of `door` in a WindowResult, or None."""
    est = result.estimates.get(door)
    return None if est is None or est.f0_hz is None else float(est.f0_hz)


_STEAL = [0, 0]


def _steal_pct() -> float:
    """CPU time the hypervisor took from this VM since the last call, % (from /proc/stat)."""
    fields = [int(v) for v in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
    total, steal = sum(fields), fields[7]
    share = 100 * (steal - _STEAL[1]) / max(total - _STEAL[0], 1)
    _STEAL[:] = total, steal
    return share


def _last_estimate(analyzer, door):
    """The latest DoorEstimate of `door` with an f0, or None."""
    for result in reversed(analyzer.history if analyzer is not None else ()):
        if _f0(result, door) is not None:
            return result.estimates[door]
    return None


def _last_f0(analyzer, door) -> float:
    est = _last_estimate(analyzer, door)
    return float("nan") if est is None else float(est.f0_hz)


if __name__ == "__main__":
    sys.exit(main())
