"""Graph tests of replay_node: every sample arrives, exact and in order, at default QoS."""

from __future__ import annotations

import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu

from busdoor_ros.core.recording import SENSORS, read_csv, stamps_ns
from busdoor_ros.nodes.common import NAMESPACE, imu_topic, ns_from_time
from busdoor_ros.nodes.replay_node import ReplayNode


class Listener(Node):
    """Keeps every Imu per sensor: stamp (ns), frame id, covariance markers, acceleration."""

    def __init__(self, sensors=SENSORS, **kwargs) -> None:
        kwargs.setdefault("start_parameter_services", False)  # fewer waitables per turn
        super().__init__("listener", namespace=NAMESPACE, **kwargs)
        self.got = {s: [] for s in sensors}
        self.diagnostics: list[DiagnosticArray] = []
        for s in sensors:
            # default QoS: reliable, keep last 10 -- what a naive subscriber uses
            self.create_subscription(Imu, imu_topic(s), self.got[s].append, 10)
        self.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, 10)

    def count(self) -> int:
        return sum(len(v) for v in self.got.values())

    def stamps(self, sensor: str) -> np.ndarray:
        return np.array([ns_from_time(m.header.stamp) for m in self.got[sensor]], dtype=np.int64)

    def accel(self, sensor: str) -> np.ndarray:
        a = [(m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z)
             for m in self.got[sensor]]
        return np.array(a, dtype=np.float64).reshape(-1, 3)


def replay(ros_graph, **params) -> ReplayNode:
    overrides = [Parameter(name, value=value) for name, value in params.items()]
    return ros_graph.add(ReplayNode(context=ros_graph.context, parameter_overrides=overrides))


def assert_exact(listener: Listener, expected) -> None:
    """Every sample of `expected` (a Recording) on every sensor, in order, bit-exact."""
    for s in expected.sensors:
        msgs = listener.got[s]
        assert len(msgs) == expected.n_samples, s
        assert {m.header.frame_id for m in msgs} == {f"busdoor_{s}"}
        assert all(m.orientation_covariance[0] == -1 for m in msgs)
        assert all(m.angular_velocity_covariance[0] == -1 for m in msgs)
        np.testing.assert_array_equal(listener.stamps(s), stamps_ns(expected.time_s))
        np.testing.assert_array_equal(listener.accel(s), expected.accel_ms2(s))  # float64-exact


def test_flat_out_whole_sample_arrives_exact(ros_graph, bundled_sample):
    expected = read_csv(bundled_sample.csv)
    listener = ros_graph.add(Listener(context=ros_graph.context))
    node = replay(ros_graph, recording=str(bundled_sample.csv), rate_factor=0.0)
    total = expected.n_samples * len(SENSORS)
    # generous: on a loaded 2-core machine the whole sample has taken 50 s
    assert ros_graph.spin_until(lambda: node.done and listener.count() == total, timeout_s=240)
    ros_graph.spin_until(lambda: listener.diagnostics, timeout_s=5)
    ros_graph.spin_for(0.1)  # nothing extra arrives afterwards
    assert node.error is None
    assert node.counts == {f"/busdoor/{s}/imu": expected.n_samples for s in SENSORS}
    assert_exact(listener, expected)
    status = listener.diagnostics[-1].status[0]
    assert status.level == DiagnosticStatus.OK and "done" in status.message
    assert {s.name for s in listener.diagnostics[-1].status} == {
        f"busdoor/replay_node: {s}" for s in SENSORS}
    assert {s.hardware_id for s in listener.diagnostics[-1].status} == {
        f"busdoor_{s}" for s in SENSORS}


def test_rate_one_slice_from_bag_keeps_time(ros_graph, bundled_sample):
    rec = read_csv(bundled_sample.csv)
    t0 = rec.time_s[0]
    expected = rec.select(t0 + 10.0, t0 + 11.5)
    listener = ros_graph.add(Listener(context=ros_graph.context))
    start = time.monotonic()
    node = replay(ros_graph, recording=str(bundled_sample.bag), start_s=10.0, stop_s=11.5)
    assert ros_graph.spin_until(lambda: node.done, timeout_s=20)
    elapsed_s = time.monotonic() - start
    assert ros_graph.spin_until(lambda: listener.count() == 3 * expected.n_samples, timeout_s=5)
    assert_exact(listener, expected)
    # paced at real time: the slice cannot have gone out faster than it lasts
    assert elapsed_s >= 0.9 * expected.duration_s


def test_frame_ids_and_acceleration_noise_are_parameters(ros_graph, bundled_sample):
    """REP 145: frame_id <frame_prefix><sensor>; covariance diagonal = stddev^2, the rest 0."""
    listener = ros_graph.add(Listener(context=ros_graph.context))
    node = replay(ros_graph, recording=str(bundled_sample.csv), stop_s=0.05, rate_factor=0.0,
                  frame_prefix="bus7_", accel_stddev_ms2=0.05)
    assert ros_graph.spin_until(lambda: node.done and listener.count() >= 3, timeout_s=20)
    for sensor in SENSORS:
        msg = listener.got[sensor][-1]
        assert msg.header.frame_id == f"bus7_{sensor}"
        cov = np.asarray(msg.linear_acceleration_covariance).reshape(3, 3)
        np.testing.assert_allclose(cov, np.eye(3) * 0.05**2, rtol=1e-12, atol=0.0)
        assert msg.orientation_covariance[0] == -1.0 and msg.angular_velocity_covariance[0] == -1.0


def test_stamps_now_loop_and_sensor_subset(ros_graph, bundled_sample):
    rec = read_csv(bundled_sample.csv).select(None, 0.1)  # 26 samples
    listener = ros_graph.add(Listener(sensors=("left",), context=ros_graph.context))
    wall_ns = time.time_ns()
    node = replay(
        ros_graph, recording=str(bundled_sample.csv), sensors=["left"], rate_factor=0.0,
        stop_s=0.1, stamps="now", loop=True,
    )
    n = rec.n_samples
    assert ros_graph.spin_until(lambda: len(listener.got["left"]) >= 3 * n, timeout_s=10)
    assert not node.done and list(node.counts) == ["/busdoor/left/imu"]
    stamps = listener.stamps("left")[: 3 * n]
    assert np.all(np.diff(stamps) > 0)  # each pass continues after the last one
    own = stamps_ns(rec.time_s)
    period_ns = own[-1] - own[0] + (own[1] - own[0])
    for k in range(3):
        np.testing.assert_array_equal(stamps[k * n:(k + 1) * n] - stamps[0], own + k * period_ns)
    assert wall_ns <= stamps[0] <= time.time_ns()  # shifted to now (system clock)
    np.testing.assert_array_equal(listener.accel("left")[:n], rec.accel_ms2("left"))
    np.testing.assert_array_equal(listener.accel("left")[n:2 * n], rec.accel_ms2("left"))


def test_use_sim_time_paces_on_clock(ros_graph, bundled_sample):
    listener = ros_graph.add(Listener(sensors=("portal",), context=ros_graph.context))
    clock = ros_graph.add(Node("clock", context=ros_graph.context))
    clock_pub = clock.create_publisher(ClockMsg, "/clock", 10)
    sim_start_ns = 1_000 * 10**9

    def tick(dt_ns: int) -> None:
        tick.now += dt_ns
        msg = ClockMsg()
        msg.clock.sec, msg.clock.nanosec = divmod(tick.now, 10**9)
        clock_pub.publish(msg)

    tick.now = sim_start_ns
    node = replay(
        ros_graph, recording=str(bundled_sample.csv), sensors=["portal"], stop_s=0.5,
        stamps="now", use_sim_time=True,
    )
    tick(0)
    ros_graph.spin_for(0.5)  # sim time stands still: at most the first row may go out
    assert len(listener.got["portal"]) <= 1
    deadline = time.monotonic() + 60.0  # a stalled replay fails the test, it does not hang CI
    while not node.done:
        assert time.monotonic() < deadline, "replay never finished on sim time"
        tick(10_000_000)  # 10 ms of sim time per turn
        ros_graph.spin_for(0.002)
    assert ros_graph.spin_until(lambda: len(listener.got["portal"]) == 128, timeout_s=5)
    stamps = listener.stamps("portal")
    assert sim_start_ns <= stamps[0] < sim_start_ns + 10**9  # 'now' is the sim clock


def test_bad_recording_is_an_error_not_a_crash(ros_graph, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("time,left_x,left_y,left_z\n0,0,0,1\n")
    listener = ros_graph.add(Listener(context=ros_graph.context))
    node = replay(ros_graph, recording=str(bad), units="g")
    assert node.done and str(bad) in node.error
    assert ros_graph.spin_until(lambda: listener.diagnostics, timeout_s=5)
    status = listener.diagnostics[0].status[0]
    assert status.level == DiagnosticStatus.ERROR and str(bad) in status.message


def test_parameters_are_validated(ros_graph, bundled_sample):
    node = replay(ros_graph, recording=str(bundled_sample.csv), stamps="sometimes")
    assert node.done and "stamps" in node.error
    node = replay(
        ros_graph, recording=str(bundled_sample.csv), stop_s=0.1, wait_for_subscribers_s=0.0
    )
    result = node.set_parameters([Parameter("rate_factor", value=-1.0)])[0]
    assert not result.successful
    result = node.set_parameters([Parameter("stamps", value="now")])[0]
    assert not result.successful  # read-only: needs a restart
    assert node.set_parameters([Parameter("rate_factor", value=0.0)])[0].successful
    assert ros_graph.spin_until(lambda: node.done, timeout_s=10)


def test_demo_prints_what_arrived_per_topic(tmp_path, bundled_sample, capsys):
    from busdoor_ros.cli import main as busdoor
    from busdoor_ros.core.recording import write_csv

    rec = read_csv(bundled_sample.csv).select(None, 1.0)  # 256 samples: the demo's loop, quickly
    short = tmp_path / "short.csv"
    write_csv(rec, short)
    # 1 s holds no analyzer window nor gap diagnosis, whose stages never settle: the demo waits
    # --settle-s for them (30 s by default); the Imu reporters' counts are what is checked here
    assert busdoor(["demo", "--recording", str(short), "--settle-s", "5"]) == 0
    out = capsys.readouterr().out
    for s in SENSORS:
        topic = f"/busdoor/{s}/imu"
        row = next(line.split() for line in out.splitlines() if line.startswith(topic))
        assert int(row[1]) == rec.n_samples
        assert float(row[2]) == pytest.approx(rec.fs_hz)
        assert float(row[3]) == pytest.approx(np.sqrt(np.mean(rec.axis_ms2(s, "y") ** 2)), abs=1e-4)


def test_rate_change_mid_replay_loses_nothing(ros_graph, bundled_sample):
    rec = read_csv(bundled_sample.csv)
    expected = rec.select(None, rec.time_s[0] + 2.0)
    listener = ros_graph.add(Listener(context=ros_graph.context))
    node = replay(ros_graph, recording=str(bundled_sample.csv), stop_s=2.0, rate_factor=1.0)
    assert ros_graph.spin_until(lambda: listener.count() > 30, timeout_s=10)
    assert node.set_parameters([Parameter("rate_factor", value=0.0)])[0].successful
    assert ros_graph.spin_until(lambda: listener.count() > 600, timeout_s=10)
    assert node.set_parameters([Parameter("rate_factor", value=4.0)])[0].successful
    total = 3 * expected.n_samples
    assert ros_graph.spin_until(lambda: node.done and listener.count() == total, timeout_s=30)
    assert_exact(listener, expected)


def test_a_bag_of_other_drivers_on_their_own_clocks_replays_on_one_grid(ros_graph, tmp_path):
    """Topics /imu_front/data, /door_l/imu, /door_r/imu stamped 0, 1.3 and 2.7 ms apart, the
    door normal on -x of the left sensor: with the topic and axis maps the replay publishes
    /busdoor/<sensor>/imu on one grid, the values read_recording aligns (the same function)."""
    from busdoor_ros.core.bags import read_recording, write_imu_streams

    n, step = 400, 3_906_250
    t = np.arange(n) * step
    streams = {}
    for name, offset_ns in (("imu_front/data", 0), ("door_l/imu", 1_300_000),
                            ("door_r/imu", 2_700_000)):  # fmt: skip
        ns = t + offset_ns
        y = np.sin(2 * np.pi * 3.0 * ns / 1e9)
        streams[name] = (ns, np.column_stack([-y if name == "door_l/imu" else y, y, y]))
    write_imu_streams(streams, tmp_path / "foreign")
    topics = "portal=/busdoor/imu_front/data/imu,left=/busdoor/door_l/imu/imu," \
             "right=/busdoor/door_r/imu/imu"  # fmt: skip
    expected = read_recording(tmp_path / "foreign", topics=dict(
        kv.split("=") for kv in topics.split(",")), axes={"left": "-x"})  # fmt: skip
    assert expected.n_samples == n - 1  # the last portal stamp is past the doors' last ones
    listener = ros_graph.add(Listener(context=ros_graph.context))
    node = replay(ros_graph, recording=str(tmp_path / "foreign"), topics=topics,
                  axes="left=-x", rate_factor=0.0)  # fmt: skip
    total = expected.n_samples * 3
    assert ros_graph.spin_until(lambda: node.done and listener.count() == total, timeout_s=60)
    assert node.error is None
    assert_exact(listener, expected)
    grid = listener.stamps("portal")
    assert np.array_equal(listener.stamps("left"), grid)
    np.testing.assert_allclose(listener.accel("left")[:, 1], np.sin(2 * np.pi * 3.0 * grid / 1e9),
                               atol=1e-6)  # fmt: skip
