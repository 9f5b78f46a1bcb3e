"""launch/busdoor.launch.py starts what `graph` runs: its plan (busdoor_ros.launch_plan) is
checked here against the Graph built from the same YAML, without launch (not on PyPI)."""

from __future__ import annotations

import ast
import contextlib
import os
from pathlib import Path

import pytest

from busdoor_ros.core.errors import ParameterError
from busdoor_ros.graph import Graph, load_plan
from busdoor_ros.launch_plan import node_entries, static_tf_entries

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "graph.yaml"


@contextlib.contextmanager
def _graph_of(config: Path, name: str):
    """The Graph `graph` builds of this YAML, in a Context of its own, closed afterwards."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(args=[name, "--ros-args", "--params-file", str(config)], context=context,
               domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    try:
        graph = Graph(load_plan(config), context)
        try:
            yield graph
        finally:
            graph.close()
    finally:
        context.try_shutdown()


def _setup_py_executables() -> set[str]:
    tree = ast.parse((ROOT / "setup.py").read_text())
    assign = next(n for n in tree.body if isinstance(n, ast.Assign) and n.targets[0].id == "NODES")
    return set(ast.literal_eval(assign.value))


def test_launch_plan_is_the_graph_of_the_same_yaml(tmp_path):
    config = tmp_path / "graph.yaml"
    text = CONFIG.read_text().replace("~/busdoor_bags", str(tmp_path / "bags"))
    assert str(tmp_path) in text  # the recorder writes below tmp_path, not in $HOME
    config.write_text(text)
    entries = node_entries(config)
    with _graph_of(config, "graph") as graph:
        built = [(n.get_name(), n.get_namespace()) for n in graph.nodes]
    assert [(e["name"], e["namespace"]) for e in entries] == built
    assert {e["executable"] for e in entries} <= _setup_py_executables()
    assert all(e["parameters"] == [str(config)] for e in entries)


def test_the_demo_runs_its_plan_two_models_under_their_own_names(tmp_path):
    """config/demo.yaml (busdoor demo's graph): a second node of a kind as kind:name, with its
    own parameter section, in the launch plan and in the Graph alike."""
    config = ROOT / "config" / "demo.yaml"
    entries = node_entries(config)
    assert [(e["executable"], e["name"]) for e in entries] == [
        ("replay_node", "replay_node"), ("model_node", "model_left"),
        ("model_node", "model_right"), ("analyzer_node", "analyzer_node"),
        ("gap_node", "gap_node")]
    with _graph_of(config, "demo") as graph:
        models = {n.get_name(): n for n in graph.nodes if n.get_name().startswith("model")}
        assert {name: m.sensor for name, m in models.items()} == {
            "model_left": "left", "model_right": "right"}
        assert {m.get_parameter("base_topic").value for m in models.values()} == {
            "portal/imu"}
        assert graph.node("gap_node").get_parameter("update_period_s").value == 1.0
    bad = tmp_path / "bad.yaml"
    bad.write_text("busdoor_graph:\n  ros__parameters:\n    nodes: ['model_node:2nd']\n")
    with pytest.raises(ParameterError, match="not a ROS node name"):
        load_plan(bad)


def test_launch_arguments_namespace_and_source_move_every_node(tmp_path):
    entries = node_entries(CONFIG, source="driver", namespace="/bus7",
                           extra_params=[str(tmp_path / "more.yaml")])
    assert {e["namespace"] for e in entries} == {"/bus7"}
    assert [e["executable"] for e in entries][:1] == ["driver_node"]
    assert entries[0]["parameters"] == [str(CONFIG), str(tmp_path / "more.yaml")]
    with pytest.raises(ParameterError, match="namespace"):
        node_entries(CONFIG, namespace="bus7/")


def test_static_transforms_name_the_frames_the_nodes_stamp():
    from busdoor_ros.core.bags import frame_id

    entries = static_tf_entries(ROOT / "config" / "frames.yaml", "/bus7")
    children = {e["arguments"][e["arguments"].index("--child-frame-id") + 1] for e in entries}
    parents = {e["arguments"][e["arguments"].index("--frame-id") + 1] for e in entries}
    assert children == {frame_id(s) for s in ("portal", "left", "right")}
    assert len(parents) == 1 and not parents & children
    assert {(e["package"], e["executable"], e["namespace"]) for e in entries} == {
        ("tf2_ros", "static_transform_publisher", "/bus7")}


def test_launch_file_builds_its_nodes_from_the_plan():
    tree = ast.parse((ROOT / "launch" / "busdoor.launch.py").read_text())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                and n.module == "busdoor_ros.launch_plan" for a in n.names}
    assert imported == {"node_entries", "static_tf_entries"}
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in functions
    arguments = next(n for n in tree.body if isinstance(n, ast.Assign)
                     and n.targets[0].id == "ARGUMENTS")
    assert {"namespace", "source", "config", "params_files", "static_tf"} == set(
        ast.literal_eval(arguments.value))
