"""Graph test: three sensors on their own clocks, live, into analyzer_node and gap_node.

Each sensor is its own driver: portal stamps at 0, left 1.3 ms later and 100 ppm fast, right
2.7 ms later; the door sensors' data also lag their stamps by 6 ms (a filter or transport
delay no stamp shows). The values are what each sensor read at its own sample times (the
simulated signals evaluated there, band-limited), published over DDS in time order. The
analyzer must find the simulator's f0 and zeta, the 6 ms delay with a WARN naming the sensor,
and gap_node must diagnose windows made of the three separately stamped streams.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
import scipy.interpolate
import scipy.signal

from busdoor_ros.core.sim import Scenario, simulate

FS = 256.0
DURATION_S = 22.0
DATA_DELAY_S = 0.006
CLOCKS = {"portal": (0.0, 0.0), "left": (1.3e-3, 100.0), "right": (2.7e-3, 0.0)}  # offset, ppm


def _evaluate(x: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """x (sampled at FS from t = 0) at times t_s: 8x polyphase upsampling, then a cubic spline
    on the fine grid (error < 1e-8 of the amplitude below 30 Hz)."""
    fine = scipy.signal.resample_poly(x, 8, 1, axis=0)
    spline = scipy.interpolate.CubicSpline(np.arange(fine.shape[0]) / (8 * FS), fine, axis=0)
    return spline(t_s)


def _streams():
    sim = simulate(Scenario(duration_s=DURATION_S + 2.0), seed=21)
    rec = sim.recording
    streams = {}
    for sensor, (offset_s, ppm) in CLOCKS.items():
        n = int(DURATION_S * FS)
        stamps_s = 1.0 + offset_s + np.arange(n) / (FS * (1 + ppm * 1e-6))  # the sensor's clock
        lag = DATA_DELAY_S if sensor != "portal" else 0.0
        values = _evaluate(rec.accel_ms2(sensor), stamps_s - lag)
        streams[sensor] = (np.round(stamps_s * 1e9).astype(np.int64), values)
    return streams, sim.truth


def test_independent_clocks_live_through_analyzer_and_gap_node(ros_graph):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import Imu
    from std_msgs.msg import Float64

    from busdoor_ros.nodes import common
    from busdoor_ros.nodes.analyzer_node import AnalyzerNode
    from busdoor_ros.nodes.gap_node import GapNode

    ctx = ros_graph.context
    analyzer = ros_graph.add(AnalyzerNode(context=ctx, parameter_overrides=[
        Parameter("window_s", value=15.0), Parameter("min_window_s", value=15.0),
        Parameter("input_model", value="foh")]))  # fmt: skip
    gap = ros_graph.add(GapNode(context=ctx, parameter_overrides=[
        Parameter("window_s", value=20.0), Parameter("min_window_s", value=15.0),
        Parameter("update_period_s", value=0.5), Parameter("n_blocks", value=4)]))  # fmt: skip
    node = ros_graph.add(Node("clocks_test", context=ctx, namespace=common.NAMESPACE))
    pubs = {s: node.create_publisher(Imu, common.imu_topic(s), common.REPLAY_QOS) for s in CLOCKS}
    statuses, gap_values = [], []
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: statuses.extend(
        st for st in m.status if "analyzer_node" in st.name), 100)  # fmt: skip
    node.create_subscription(Float64, "gap/value", lambda m: gap_values.append(m), 10)
    assert ros_graph.spin_until(
        lambda: all(p.get_subscription_count() >= 2 for p in pubs.values()), timeout_s=10.0
    )

    streams, truth = _streams()
    events = sorted(
        (int(t), s, i) for s, (ns, _) in streams.items() for i, t in enumerate(ns.tolist())
    )
    sent = 0
    for start in range(0, len(events), 300):  # in slices the subscribers keep up with
        for stamp, sensor, i in events[start : start + 300]:
            frame = common.frame_id(sensor)
            pubs[sensor].publish(common.make_imu(stamp, streams[sensor][1][i], frame))
        sent += len(events[start : start + 300])
        assert ros_graph.spin_until(lambda n=sent: _taken(gap) >= n, timeout_s=20.0), sent
    assert ros_graph.spin_until(lambda: analyzer.updates >= 5, timeout_s=20.0)
    assert ros_graph.spin_until(lambda: gap_values and gap.last is not None, timeout_s=90.0), (
        gap.error
    )
    assert gap.error is None

    last = analyzer.history[-1]
    for leaf in ("left", "right"):
        est = last.estimates[leaf]
        assert est.has_estimate, est.reason
        assert est.delay_s == pytest.approx(DATA_DELAY_S, abs=5e-4)
        assert est.f0_hz == pytest.approx(truth.f0_hz[leaf], rel=3e-3)
        assert est.zeta == pytest.approx(truth.zeta[leaf], rel=0.15)
        warn = [st for st in statuses if st.level == DiagnosticStatus.WARN and leaf in st.name]
        said = re.search(rf"{leaf} sensor lags the portal by ([0-9.]+) ms", warn[-1].message)
        assert said and float(said.group(1)) == pytest.approx(1e3 * DATA_DELAY_S, abs=0.5)


def _taken(gap) -> int:
    return sum(gap.received.values())
