"""Bench: offline simulation speed of the 2D two-mass model, and model_node's input headroom.

    .venv/bin/python bench/bench_models.py            # both parts
    .venv/bin/python bench/bench_models.py --part sim # only the offline speed

Part 1 times busdoor_ros.core.models.simulate (exact FOH, lifted recursion) on the 2d2dof
model base-excited by white noise, against peers measured in the same run on the same input:
scipy.signal.lsim (the same FOH discretisation, C loop) and a plain per-sample numpy loop of
the same recursion. Part 2 publishes Imu at a given rate from a separate process (reliable,
deep history, so nothing is dropped on the wire) and checks whether the subscriber side keeps
up: every message answered and the backlog at the end below 0.25 s. The subject is either
model_node (base-excited, publishing its prediction) or a bare rclpy subscriber that only
counts, both on the nodes' executor (nodes.common.make_executor) in this process.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import textwrap
import time

# One BLAS thread: on a shared 2-core machine OpenBLAS threads fight each other (measured
# here: 2 threads ran the simulation 2x slower than 1). Set before numpy loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import scipy.signal  # noqa: E402

from busdoor_ros.core.models import build, discretize, simulate  # noqa: E402

PORTAL_HZ = 256.0


def bench_sim(n: int = 1_000_000, repeat: int = 3) -> None:
    model = build("2d2dof")
    t = np.arange(n) / PORTAL_HZ
    base = np.random.default_rng(0).normal(0, 1, n)

    def ours():
        return simulate(model, t, base_ms2=base).a

    A, B, Cy, Dy = model.state_space()
    sys_c = (A, B[:, 1:], Cy, Dy[:, 1:])

    def lsim():
        return scipy.signal.lsim(sys_c, base, t, interp=True)[1]

    disc = discretize(model, 1 / PORTAL_HZ)
    m_loop = min(n, 100_000)

    def loop():
        x = np.zeros(A.shape[0])
        out = np.empty((m_loop, Cy.shape[0]))
        u_prev = np.array([0.0, base[0]])
        for k in range(m_loop):
            u = np.array([0.0, base[k]])
            if k:
                x = disc.Phi @ x + disc.Ga @ u_prev + disc.Gb @ u
            out[k] = Cy @ x + Dy @ u
            u_prev = u
        return out

    rows = []
    for name, fn, samples in (
        ("core.models.simulate (ours)", ours, n),
        ("scipy.signal.lsim (FOH)", lsim, n),
        ("per-sample numpy loop", loop, m_loop),
    ):
        best = min(_time(fn) for _ in range(repeat if samples == n else 1))
        rows.append((name, samples / best))
    a_ours, a_lsim = ours(), lsim()
    a_lsim = a_lsim[:, 2 * model.n :]  # lsim gives all outputs: x, v, a
    agree = np.abs(a_ours - a_lsim).max() / np.abs(a_lsim).max()
    print(f"\nOffline simulation, 2d2dof (8 states), {n} samples at {PORTAL_HZ:g} Hz, base input")
    print(f"{'method':32s} {'samples/s':>12s} {'ours / it':>10s}")
    for name, rate in rows:
        print(f"{name:32s} {rate:12.3e} {rows[0][1] / rate:10.2f}")
    print(f"max |ours - lsim| / max |lsim| = {agree:.2e} (same FOH model)")


def _time(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


_PUBLISHER = textwrap.dedent("""
    import sys, time
    import rclpy
    from rclpy.context import Context
    from busdoor_ros.nodes.common import NAMESPACE, REPLAY_QOS, imu_topic, make_imu, frame_id
    from sensor_msgs.msg import Imu
    rate, n = float(sys.argv[1]), int(sys.argv[2])
    ctx = Context(); rclpy.init(context=ctx)
    node = rclpy.create_node("bench_publisher", context=ctx, namespace=NAMESPACE)
    pub = node.create_publisher(Imu, imu_topic("portal"), REPLAY_QOS)
    deadline = time.monotonic() + 10
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.3)
    msgs = [make_imu(k * 1_000_000_000 // 256, (0.0, 0.01 * (k % 7), 9.8), frame_id("portal"))
            for k in range(n)]
    t0 = time.perf_counter()
    burst = max(1, int(rate * 0.005))  # 5 ms bursts: paced without a busy-waiting core
    for k, msg in enumerate(msgs):
        if k % burst == 0:
            delay = t0 + k / rate - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        pub.publish(msg)
    print(time.perf_counter() - t0, flush=True)
    time.sleep(1.0)
    node.destroy_node(); rclpy.try_shutdown(context=ctx)
""")


def bench_headroom(rates: list[float], seconds: float) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import Imu

    from busdoor_ros.nodes.common import ANALYSIS_QOS, NAMESPACE, imu_topic, make_executor
    from busdoor_ros.nodes.model_node import ModelNode

    class Bare(rclpy.node.Node):
        def __init__(self, **kw):
            super().__init__("bare_subscriber", namespace=NAMESPACE, **kw)
            self.published = 0
            self.create_subscription(Imu, imu_topic("portal"), self._count, ANALYSIS_QOS)

        def _count(self, msg):
            self.published += 1

    def trial(subject: str, rate: float) -> tuple[bool, float]:
        n = int(rate * seconds)
        ctx = Context()
        rclpy.init(context=ctx)
        ex = make_executor(context=ctx)
        if subject == "model_node":
            node = ModelNode(
                context=ctx,
                parameter_overrides=[Parameter("base_topic", value=imu_topic("portal"))],
            )
        else:
            node = Bare(context=ctx)
        ex.add_node(node)
        proc = subprocess.Popen(
            [sys.executable, "-c", _PUBLISHER, str(rate), str(n)],
            stdout=subprocess.PIPE,
            text=True,
            env=os.environ.copy(),
        )
        t_first = None
        deadline = time.monotonic() + seconds + 15
        while node.published < n and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
            if t_first is None and node.published:
                t_first = time.monotonic()
        t_last = time.monotonic()
        send_s = float(proc.communicate(timeout=30)[0].strip() or "nan")
        got = node.published
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        lag = (t_last - t_first) - send_s if t_first else float("inf")
        return got == n and lag < 0.25, got / n

    from busdoor_ros.core.models import Stream

    stream = Stream(discretize(build("sdof"), 1 / PORTAL_HZ))
    u = np.array([0.0, 0.1])
    n_steps = 20000
    t0 = time.perf_counter()
    for _ in range(n_steps):
        stream.step(u)
    step_us = (time.perf_counter() - t0) / n_steps * 1e6
    print(
        f"\nmodel_node's model update alone (Stream.step, sdof): {step_us:.1f} us/sample "
        f"= {1e6 / step_us:.3g} samples/s ({1e6 / step_us / PORTAL_HZ:.0f} x 256)"
    )
    print(f"\nHeadroom: input rate followed without loss ({seconds:g} s per trial, one executor)")
    print(f"{'rate Hz':>8s} {'x256':>6s} {'model_node':>14s} {'bare subscriber':>16s}")
    best = {"model_node": 0.0, "bare": 0.0}
    for rate in rates:
        cells = []
        for subject in ("model_node", "bare"):
            # best of two trials: the machine is shared, a single trial is noisy
            ok, frac = max(trial(subject, rate), trial(subject, rate))
            if ok:
                best[subject] = max(best[subject], rate)
            cells.append(f"{'ok' if ok else 'behind'} {frac:5.3f}")
        print(f"{rate:8.0f} {rate / PORTAL_HZ:6.1f} {cells[0]:>14s} {cells[1]:>16s}")
    ratio = best["model_node"] / best["bare"] if best["bare"] else float("nan")
    print(
        f"highest followed: model_node {best['model_node']:.0f} Hz "
        f"({best['model_node'] / PORTAL_HZ:.1f} x 256), bare {best['bare']:.0f} Hz; "
        f"model_node / bare = {ratio:.2f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=("sim", "node", "all"), default="all")
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument(
        "--rates", type=float, nargs="+", default=[256, 1280, 2560, 3840, 5120, 7680]
    )
    args = parser.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if args.part in ("sim", "all"):
        bench_sim()
    if args.part in ("node", "all"):
        bench_headroom(args.rates, args.seconds)


if __name__ == "__main__":
    main()
