"""Live: the whole graph at real time on the bundled sample, CPU and RSS per process, beside a
bare rclpy loop of the same messages in the same run.

Two processes run side by side for the same wall time:
  * `graph` (busdoor_ros.graph, config/graph.yaml: replay of the bundled sample at real time,
    looping, into analyzer, model, gap and recorder on one events executor), plus the children
    it starts (gap_node's diagnosis worker at its niceness, multiprocessing's resource tracker);
  * a bare rclpy loop (this file with --bare): one node publishing the sample's rows on the same
    three topics with the replay's QoS, paced by a timer as the replay is, --fanout counting
    subscriptions per topic (3: analyzer, gap and recorder each take every topic), the same
    events executor, another DDS domain.
After a warm-up (the gap window fills, the first diagnoses run), CPU time (utime + stime from
/proc) and RSS are sampled per process over the measured span. Reported: % of one core and MB
per process, and the ratios graph / bare (the figures that travel between machines).

    .venv/bin/python bench/bench_live.py [--seconds 180] [--warmup-s 45]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

REPO = Path(__file__).resolve().parents[1]
TICK_S = os.sysconf("SC_CLK_TCK")


def _stat(pid: int) -> tuple[float, float, float]:
    """(CPU s, RSS MB, peak RSS MB) of a process, threads included."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu_s = (int(fields[11]) + int(fields[12])) / TICK_S  # utime, stime
    status = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text()
                  .splitlines() if ":" in line)  # fmt: skip
    return cpu_s, int(status["VmRSS"].split()[0]) / 1024, int(status["VmHWM"].split()[0]) / 1024


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        with open(task / "children") as f:
            out += [int(c) for c in f.read().split()]
    return out


def _label(pid: int, root: int, bare: int) -> str:
    if pid == root:
        return "graph"
    if pid == bare:
        return "bare rclpy loop"
    cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    if "resource_tracker" in cmdline:
        return "graph: mp resource tracker"
    return "graph: gap worker" if "spawn_main" in cmdline else f"graph: child {pid}"


def _nice(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[16])


def run_bare(seconds: float, domain: int, fanout: int) -> int:
    """The bare loop: the sample's rows published at real time, counted by one subscriber per
    topic, on the events executor. Prints published and received at the end."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from sensor_msgs.msg import Imu

    from busdoor_ros.core.bags import bundled_sample, read_recording
    from busdoor_ros.nodes.common import ANALYSIS_QOS, REPLAY_QOS, make_executor, make_imu

    rec = read_recording(bundled_sample("bag"))
    rows = {s: rec.accel_ms2(s) for s in rec.sensors}
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = Node("bare", context=context, namespace="/busdoor")
    pubs = {s: node.create_publisher(Imu, f"{s}/imu", REPLAY_QOS) for s in rows}
    msgs = {s: make_imu(0, (0.0, 0.0, 0.0), f"busdoor_{s}") for s in rows}
    counts = {"published": 0, "received": 0}

    def on_imu(_msg) -> None:
        counts["received"] += 1

    for s in rows:
        for _ in range(fanout):
            node.create_subscription(Imu, f"{s}/imu", on_imu, ANALYSIS_QOS)
    step_ns = round(1e9 / rec.fs_hz)
    start = time.monotonic_ns()
    row = [0]

    def tick() -> None:  # paced by a timer as the replay is; every row due goes out
        while (time.monotonic_ns() - start) >= row[0] * step_ns:
            i = row[0] % rec.n_samples
            sec, nanosec = divmod(row[0] * step_ns, 10**9)
            for s, pub in pubs.items():
                msg = msgs[s]
                msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
                accel = msg.linear_acceleration
                accel.x, accel.y, accel.z = (float(v) for v in rows[s][i])
                pub.publish(msg)
                counts["published"] += 1
            row[0] += 1

    node.create_timer(step_ns / 1e9, tick)
    executor = make_executor(context=context)
    executor.add_node(node)
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
    print(f"bare: published {counts['published']} received {counts['received']} "
          f"({counts['published'] / seconds:.0f} msg/s)", flush=True)
    executor.shutdown()
    node.destroy_node()
    context.try_shutdown()
    return 0


class RecorderWatch:
    """The graph's recorder `messages` counter from /diagnostics: the rate the graph ran at."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.node import Node

        from busdoor_ros.nodes.common import make_executor

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node("bench_live_watch", context=self.context)
        self.latest: tuple[int, float] | None = None
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on, 10)
        self.executor = make_executor(context=self.context)
        self.executor.add_node(self.node)

    def _on(self, array) -> None:
        for st in array.status:
            if st.name.endswith("recorder_node: bags"):
                values = {kv.key: kv.value for kv in st.values}
                self.latest = int(values["messages"]), time.monotonic()

    def wait(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.1, max(deadline - time.monotonic(), 0)))

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=180.0, help="measured span, wall s")
    parser.add_argument("--warmup-s", type=float, default=60.0,
                        help="before measuring: gap_node's window fills (min_window_s 30)")
    parser.add_argument("--fanout", type=int, default=3, help="bare loop: subscribers per topic")
    parser.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    parser.add_argument("--bare", type=float, help=argparse.SUPPRESS)  # the bare loop's process
    args = parser.parse_args()
    if args.bare is not None:
        return run_bare(args.bare, args.domain, args.fanout)

    tmp = Path(tempfile.mkdtemp(prefix="bench_live_"))
    config = yaml.safe_load((REPO / "config" / "graph.yaml").read_text())
    config["busdoor_graph"]["ros__parameters"]["source"] = "replay"
    config["/**/recorder_node"]["ros__parameters"]["directory"] = str(tmp / "bags")
    (tmp / "graph.yaml").write_text(yaml.safe_dump(config))
    env = {**os.environ, "ROS_DOMAIN_ID": str(args.domain)}
    total_s = args.warmup_s + args.seconds
    graph = subprocess.Popen([sys.executable, "-m", "busdoor_ros.graph", "--config",
                              str(tmp / "graph.yaml")], env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.STDOUT)  # fmt: skip
    bare = subprocess.Popen([sys.executable, __file__, "--bare", str(total_s + 5), "--domain",
                             str(args.domain + 1), "--fanout", str(args.fanout)], env=env,
                            stdout=subprocess.PIPE, text=True)  # fmt: skip
    print(f"# bench_live: graph (config/graph.yaml, replay of the bundled sample at real time) "
          f"and a bare rclpy loop ({args.fanout} subscribers per topic), "
          f"{args.warmup_s:g} s warm-up + {args.seconds:g} s measured; "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}", flush=True)
    watch = RecorderWatch(args.domain)
    recorded = []  # (messages, monotonic s) at the span's start and end
    try:
        watch.wait(args.warmup_s)
        pids, labels, before, rss, nice = [], {}, {}, {}, {}

        def track(new_ok: bool) -> None:  # a child started in the span counts from zero
            for pid in [graph.pid, *_children(graph.pid), bare.pid]:
                if pid not in labels:
                    pids.append(pid)
                    labels[pid] = _label(pid, graph.pid, bare.pid)
                    nice[pid], rss[pid] = _nice(pid), []
                    before[pid] = _stat(pid) if not new_ok else (0.0, 0.0, 0.0)

        track(new_ok=False)
        t0 = time.monotonic()
        recorded.append(watch.latest)
        while time.monotonic() - t0 < args.seconds:
            watch.wait(min(5.0, args.seconds - (time.monotonic() - t0)))
            track(new_ok=True)
            for pid in pids:
                rss[pid].append(_stat(pid)[1])
        after = {pid: _stat(pid) for pid in pids}
        wall = time.monotonic() - t0
        recorded.append(watch.latest)
        if graph.poll() is not None:
            raise SystemExit(f"graph exited with {graph.returncode} during the run")
    finally:
        graph.terminate()
        graph.wait(timeout=30)
        watch.close()
    shutil.rmtree(tmp, ignore_errors=True)  # the splits recorded meanwhile
    out, _ = bare.communicate(timeout=total_s + 60)
    cpu = {pid: 100 * (after[pid][0] - before[pid][0]) / wall for pid in pids}
    print(f"{'process':28} {'nice':>4} {'CPU % core':>10} {'RSS MB mean':>11} {'RSS MB max':>10}")
    for pid in pids:
        print(f"{labels[pid]:28} {nice[pid]:4d} {cpu[pid]:10.1f} "
              f"{sum(rss[pid]) / len(rss[pid]):11.0f} {max(rss[pid]):10.0f}")
    graph_pids = [p for p in pids if p != bare.pid]
    live_cpu, all_cpu = cpu[graph.pid], sum(cpu[p] for p in graph_pids)
    (m0, t_a), (m1, t_b) = recorded[0], recorded[-1]
    graph_rate = (m1 - m0) / (t_b - t_a)
    bare_rate = int(out.rsplit("(", 1)[1].split()[0])
    print(f"# {out.strip()}; graph: its recorder took {graph_rate:.0f} msg/s in the span (its "
          f"/diagnostics)")
    print(f"# ratios over {wall:.0f} s: graph's live nodes / bare loop CPU "
          f"{live_cpu / cpu[bare.pid]:.2f}, graph with its children / bare CPU "
          f"{all_cpu / cpu[bare.pid]:.2f}; per message (at the rates above) "
          f"{live_cpu / graph_rate / (cpu[bare.pid] / bare_rate):.2f} and "
          f"{all_cpu / graph_rate / (cpu[bare.pid] / bare_rate):.2f}; graph / bare RSS "
          f"{max(rss[graph.pid]) / max(rss[bare.pid]):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
