"""Graph test: replay a simulated recording with a known effect -> gap_node, in one process."""

from __future__ import annotations

import pytest
from busdoor_interfaces.msg import GapDiagnosis
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from std_msgs.msg import Float64, String

from busdoor_ros.cli import demo
from busdoor_ros.core.recording import write_csv
from busdoor_ros.core.sim import Effect, Scenario, simulate
from busdoor_ros.nodes.gap_node import GapNode
from busdoor_ros.nodes.replay_node import ReplayNode


def test_replay_to_gap_node_names_the_effect(ros_graph, tmp_path):
    effect = Effect("tonal_force", {"f_n": 90.0, "freq_hz": 21.0, "phase_rad": 1.0})
    # 128 Hz and 17 s keep the replay short; the gap needs >= 15 s
    sim = simulate(Scenario(duration_s=17.0, fs_hz=128.0, effects=(effect,)), seed=5)
    csv = tmp_path / "tonal.csv"
    write_csv(sim.recording, csv)
    gap = ros_graph.add(GapNode(context=ros_graph.context, parameter_overrides=[
        Parameter("window_s", value=20.0),
        Parameter("min_window_s", value=16.5),
        Parameter("update_period_s", value=0.5),
        Parameter("n_blocks", value=4),
    ]))
    seen = []
    listener = ros_graph.add(rclpy_node("listener", ros_graph.context))
    listener.create_subscription(String, "/busdoor/gap/effect", lambda m: seen.append(m.data), 10)
    values, statuses, typed = [], [], []
    listener.create_subscription(GapDiagnosis, "/busdoor/gap/diagnosis", typed.append, 10)
    listener.create_subscription(Float64, "/busdoor/gap/value", lambda m: values.append(m.data), 10)
    verdicts, floors = [], []
    listener.create_subscription(String, "/busdoor/gap/verdict",
                                 lambda m: verdicts.append(m.data), 10)
    listener.create_subscription(Float64, "/busdoor/gap/floor", lambda m: floors.append(m.data), 10)
    listener.create_subscription(DiagnosticArray, "/diagnostics", lambda m: statuses.extend(
        st for st in m.status if st.name == "busdoor/gap_node: gap"), 10)
    replay = ros_graph.add(ReplayNode(context=ros_graph.context, parameter_overrides=[
        Parameter("recording", value=str(csv)),
        Parameter("rate_factor", value=0.0),
    ]))
    assert ros_graph.spin_until(lambda: replay.done, timeout_s=120.0), replay.error
    assert replay.error is None
    assert ros_graph.spin_until(lambda: "tonal_force" in seen, timeout_s=60.0), (seen, gap.error)
    diag = gap.last
    assert diag.effect == "tonal_force" and diag.gap_after < 0.5 * diag.gap_before
    assert diag.chosen.terms[0].params["freq_hz"] == pytest.approx(21.0, abs=0.02)
    # a 90 N tone is far above the sensor noise: the gap is significant and the tone named
    assert diag.verdict in ("explained", "partly_explained") and "tonal_force" in diag.effects
    assert diag.gap_floor < diag.gap_before

    def warnings():
        return [st for st in statuses if st.level == DiagnosticStatus.WARN]

    # the status goes out with the 1 Hz diagnostics task, at most a second after the diagnosis
    assert ros_graph.spin_until(lambda: warnings() and values and verdicts and floors,
                                timeout_s=5.0)
    assert verdicts[-1] == diag.verdict and floors[-1] == pytest.approx(diag.gap_floor)
    warn = warnings()
    assert warn and "tonal_force" in warn[-1].message
    kv = {kv.key: kv.value for kv in warn[-1].values}
    assert {"verdict", "effect", "effects", "gap_before", "gap_after", "gap_floor",
            "unexplained_share"} <= set(kv)
    assert kv["verdict"] == diag.verdict and "tonal_force" in kv["effects"].split(",")
    keys = set(kv)
    assert any(k.startswith("where band") for k in keys)
    assert values[-1] == pytest.approx(diag.gap_before)
    assert ros_graph.spin_until(lambda: typed, timeout_s=5.0)
    msg = typed[-1]  # the typed diagnosis: the same numbers, stamped with the node clock
    assert msg.effect == "tonal_force" and msg.effects[0] == "tonal_force"
    assert (msg.gap_before, msg.gap_after) == (diag.gap_before, diag.gap_after)
    assert min(msg.effect_gaps) == msg.effect_gaps[0] < msg.gap_before
    assert msg.band_hz[0] < 21.0 < msg.band_hz[1]  # the tone at 21 Hz holds most of the gap
    assert 0.0 < msg.band_share <= 1.0 and msg.header.stamp.sec > 0
    assert msg.window_s == pytest.approx(16.5, abs=3.5)
    assert "tonal_force" in demo.gap_report(gap)


def rclpy_node(name, context):
    from rclpy.node import Node

    return Node(name, context=context)
