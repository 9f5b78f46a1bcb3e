"""The one-process graph (busdoor_ros.graph): its YAML is checked, and the whole suite on one
executor loses no message at any subscriber and finds the simulator's eigenfrequencies."""

from __future__ import annotations

import os
import time

import pytest

from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.recording import write_csv
from busdoor_ros.core.sim.scenario import Scenario, simulate
from busdoor_ros.graph import DEFAULTS, Graph, load_plan


@pytest.mark.parametrize(
    ("section", "named"),
    [
        ("{executor: threads}", "executor"),
        ("{source: bus}", "source"),
        ("{nodes: [analyser_node]}", "analyser_node"),
        ("{threds: 4}", "threds"),
    ],
)
def test_plan_errors_name_the_file_and_the_key(tmp_path, section, named):
    config = tmp_path / "graph.yaml"
    config.write_text(f"busdoor_graph:\n  ros__parameters: {section}\n")
    with pytest.raises(ParameterError) as err:
        load_plan(config)
    assert str(config) in str(err.value) and named in str(err.value)


def test_whole_graph_loses_nothing_and_finds_the_eigenfrequencies(tmp_path):
    import rclpy
    from rclpy.context import Context

    sim = simulate(Scenario(duration_s=24.0), seed=5)  # one 20 s window and a hop
    write_csv(sim.recording, tmp_path / "drive.csv")
    params = tmp_path / "graph.yaml"
    params.write_text(f"""
/**/replay_node:
  ros__parameters: {{recording: "{tmp_path / "drive.csv"}", rate_factor: 0.0}}
/**/analyzer_node:
  ros__parameters: {{window_s: 20.0, hop_s: 4.0}}
/**/model_node:
  ros__parameters: {{base_topic: /busdoor/portal/imu, output_sensor: left}}
/**/gap_node:
  ros__parameters: {{window_s: 20.0, min_window_s: 20.0}}
/**/recorder_node:
  ros__parameters: {{directory: "{tmp_path / "bags"}", reliable: true}}
""")
    context = Context()
    rclpy.init(args=["graph", "--ros-args", "--params-file", str(params)], context=context,
               domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")))  # fmt: skip
    graph = Graph({**DEFAULTS, "source": "replay"}, context)
    try:
        replay, analyzer, model, gap, recorder = (graph.node(n) for n in (
            "replay_node", "analyzer_node", "model_node", "gap_node", "recorder_node"))  # fmt: skip
        n_rows = sim.recording.n_samples
        everything = 3 * n_rows
        taken = {  # (taken, published on the topics the node takes)
            "recorder": lambda: (recorder.recorder.stats.messages, everything),
            "model": lambda: (model.published, n_rows),
            "gap": lambda: (sum(gap.received.values()), everything),
        }
        deadline = time.monotonic() + 180.0  # a regression fails here instead of hanging CI

        def finished() -> bool:
            return replay.done and all(a >= b for a, b in (f() for f in taken.values()))

        graph.spin(stop=lambda: finished() or time.monotonic() > deadline)
        assert finished(), {name: f() for name, f in taken.items()}
        assert replay.error is None and sum(replay.counts.values()) == everything
        assert {name: f()[0] for name, f in taken.items()} == {
            name: f()[1] for name, f in taken.items()
        }
        last = analyzer.history[-1]
        for door, f0_true in sim.truth.f0_hz.items():
            low, high = last.estimates[door].f0_hz_ci95
            assert low <= f0_true <= high, (door, low, high, f0_true)
    finally:
        graph.close()
        context.try_shutdown()
