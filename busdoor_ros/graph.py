"""`graph`: the whole suite in one process, one executor, one YAML file.

The YAML is a plain ROS 2 parameter file (each node reads its own `<node>: ros__parameters:`
section, so the same file serves `ros2 run ... --ros-args --params-file`), plus a section
`busdoor_graph` saying what runs:

    busdoor_graph:
      ros__parameters:
        source: driver               # driver | replay
        drivers: [driver_left]       # driver node names, one per serial port, own sections
        nodes: [analyzer_node, model_node, gap_node, recorder_node]  # kind, or kind:name
        executor: events             # events | single_threaded | multi_threaded
        threads: 4                   # multi_threaded only: threads (0 = one per CPU)
        exit_when_done: false        # replay source: shut down once the replay has finished
        namespace: /busdoor          # every node's namespace: topics resolve below it

A node listed but not installed in this build is skipped with a warning. SIGINT and SIGTERM
shut the executor down; every node is then destroyed in reverse order of creation, which
closes the recorder's open split, so a stopped service loses nothing.
"""

from __future__ import annotations

import argparse
import importlib
import re
import signal
import sys
from dataclasses import dataclass
from pathlib import Path

import yaml

from busdoor_ros.core.errors import ParameterError

GRAPH_SECTION = "busdoor_graph"
NODE_CLASSES = {  # node kind -> "module:Class"
    "replay_node": "busdoor_ros.nodes.replay_node:ReplayNode",
    "driver_node": "busdoor_ros.nodes.driver_node:DriverNode",
    "analyzer_node": "busdoor_ros.nodes.analyzer_node:AnalyzerNode",
    "model_node": "busdoor_ros.nodes.model_node:ModelNode",
    "gap_node": "busdoor_ros.nodes.gap_node:GapNode",
    "recorder_node": "busdoor_ros.nodes.recorder_node:RecorderNode",
}
DEFAULTS = {
    "source": "replay",
    "drivers": ["driver_node"],
    "nodes": ["analyzer_node", "model_node", "gap_node", "recorder_node"],
    "executor": "events",
    "threads": 4,
    "exit_when_done": False,
    "namespace": "/busdoor",
}


@dataclass(frozen=True)
class NodeSpec:
    """One node of a plan: its kind (= executable and key of NODE_CLASSES), name, namespace."""

    kind: str
    name: str
    namespace: str


def node_specs(plan: dict) -> list[NodeSpec]:
    """The nodes a plan runs, in order of creation: the source(s), then plan['nodes'], each a
    kind or kind:name (a second node of a kind, e.g. model_node:model_right, with its own
    parameter section). Graph builds these in one process, launch/busdoor.launch.py as one
    process each, `busdoor demo` in its own process with its reporters."""
    namespace = plan["namespace"]
    if plan["source"] == "replay":
        sources = [NodeSpec("replay_node", "replay_node", namespace)]
    else:
        sources = [NodeSpec("driver_node", name, namespace) for name in plan["drivers"]]
    nodes = [entry.partition(":") for entry in plan["nodes"]]
    return sources + [NodeSpec(kind, name or kind, namespace) for kind, _, name in nodes]


def default_config(name: str = "graph.yaml") -> Path:
    """config/<name> of the installed package (colcon or pip), else of the source tree."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory  # colcon only

        candidates.append(Path(get_package_share_directory("busdoor_ros")) / "config")
    except Exception:  # not in an ament index (plain venv)
        pass
    candidates += [
        Path(sys.prefix) / "share/busdoor_ros/config",
        Path(__file__).parents[1] / "config",
    ]
    for directory in candidates:
        if (directory / name).exists():
            return directory / name
    raise ParameterError(f"no {name} in {[str(c) for c in candidates]}; pass --config")


def load_plan(config: Path, source: str | None = None, namespace: str | None = None) -> dict:
    """The busdoor_graph section of `config`, defaults filled in and checked; `source` and
    `namespace` override the file's."""
    try:
        document = yaml.safe_load(config.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ParameterError(f"{config}: cannot read the graph config ({exc})") from None
    section = (document.get(GRAPH_SECTION) or {}).get("ros__parameters") or {}
    unknown = set(section) - set(DEFAULTS)
    if unknown:
        raise ParameterError(f"{config}: {GRAPH_SECTION}: unknown key(s) {sorted(unknown)}")
    plan = {**DEFAULTS, **section}
    if source:
        plan["source"] = source
    if namespace is not None:
        plan["namespace"] = namespace
    if not re.fullmatch(r"(/[A-Za-z][A-Za-z0-9_]*)+|/", plan["namespace"] or ""):
        raise ParameterError(f"{config}: {GRAPH_SECTION}.namespace {plan['namespace']!r} is not "
                             "an absolute ROS namespace such as /busdoor or /bus7")
    if plan["source"] not in ("replay", "driver"):
        raise ParameterError(f"{config}: {GRAPH_SECTION}.source must be replay or driver")
    from busdoor_ros.nodes.common import EXECUTORS  # rclpy: plans are read without it (launch)

    if plan["executor"] not in EXECUTORS:
        raise ParameterError(f"{config}: {GRAPH_SECTION}.executor must be one of {EXECUTORS}")
    for entry in plan["nodes"]:
        kind, colon, name = entry.partition(":")
        if kind not in NODE_CLASSES or kind in ("replay_node", "driver_node"):
            raise ParameterError(f"{config}: {GRAPH_SECTION}.nodes: {kind!r} is not a node kind")
        if colon and not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", name):
            raise ParameterError(f"{config}: {GRAPH_SECTION}.nodes: {entry!r}: {name!r} is not "
                                 "a ROS node name")
    return plan


def _node_class(kind: str):
    module_name, class_name = NODE_CLASSES[kind].split(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name:
            raise
        return None
    return getattr(module, class_name)


class Graph:
    """The nodes of a plan on one context and one executor (nodes.common.make_executor)."""

    def __init__(self, plan: dict, context, logger=None, overrides: dict | None = None) -> None:
        """overrides: node name -> rclpy Parameters that win over the context's parameter files
        (the demo's recording and rate factor)."""
        from busdoor_ros.nodes.common import make_executor  # rclpy: see load_plan

        self.plan, self.context = plan, context
        self.overrides = overrides or {}
        self.executor = make_executor(plan["executor"], context, plan["threads"])
        self.nodes: list = []
        self.skipped: list[str] = []
        self.source = None
        try:
            for spec in node_specs(plan):
                node = self._add(spec)
                if spec.kind == "replay_node":
                    self.source = node
        except BaseException:
            self.close()
            raise

    def _add(self, spec: NodeSpec):
        cls = _node_class(spec.kind)
        if cls is None:
            self.skipped.append(spec.kind)
            return None
        names = {"node_name": spec.name} if spec.name != spec.kind else {}
        node = cls(context=self.context, namespace=spec.namespace,
                   parameter_overrides=self.overrides.get(spec.name, []), **names)
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def node(self, name: str):
        return next((n for n in self.nodes if n.get_name() == name), None)

    def replay_done(self) -> bool:
        return bool(self.source is not None and getattr(self.source, "done", False))

    def spin(self, stop=lambda: False, drain_s: float = 1.0) -> None:
        """Spin until the context shuts down (signal) or stop() is true, then drain_s more."""
        from busdoor_ros.nodes.common import spin_until  # rclpy: see load_plan

        if spin_until(self.executor, stop):
            spin_until(self.executor, timeout_s=drain_s, slice_s=0.05)

    def close(self) -> None:
        """Stop the executor, then destroy every node, newest first (the recorder closes its
        split). Executor.shutdown(timeout_sec) does not wait for running callbacks in rclpy
        7.1.6 (it sets its flag before testing it), so the timeout is no guarantee."""
        self.executor.shutdown(timeout_sec=10.0)
        for node in reversed(self.nodes):
            node.destroy_node()
        self.nodes.clear()


def main(argv: list[str] | None = None) -> int:
    import rclpy  # rclpy: see load_plan
    from rclpy.utilities import remove_ros_args

    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="graph", description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, help="graph YAML (default: the package's)")
    parser.add_argument("--source", choices=("replay", "driver"), help="override the config's")
    args = parser.parse_args(remove_ros_args(args=["graph", *argv])[1:])
    try:
        config = args.config or default_config()
        plan = load_plan(config, args.source)
    except ParameterError as exc:
        print(f"graph: error: {exc}", file=sys.stderr)
        return 2
    ros_args = argv[argv.index("--ros-args") + 1 :] if "--ros-args" in argv else []
    # SIGINT and SIGTERM: rclpy's handlers shut the context down, spin() returns, close() runs.
    # rclpy chains SIGINT to Python's handler, whose KeyboardInterrupt ended the spin before
    # rclpy's signal thread had shut the context down; close() then raced that thread (it
    # triggered the executor's destroyed guard condition: a segfault, on a loaded machine).
    # SIGINT takes SIGTERM's path instead: ours, which rclpy chains to, does nothing.
    signal.signal(signal.SIGINT, lambda signum, frame: None)
    rclpy.init(args=["graph", "--ros-args", "--params-file", str(config), *ros_args])
    context = rclpy.get_default_context()
    graph = None
    try:
        graph = Graph(plan, context)
        log = graph.nodes[0].get_logger() if graph.nodes else None
        if log:
            running = ", ".join(n.get_name() for n in graph.nodes)
            log.info(f"graph from {config}: {running}; {plan['threads'] or 'all'} threads")
            if graph.skipped:
                log.warning(f"not in this build, skipped: {', '.join(graph.skipped)}")
        stop = graph.replay_done if plan["exit_when_done"] else (lambda: False)
        graph.spin(stop)
    except (ValueError, ParameterError) as exc:  # a node refused its parameters
        print(f"graph: error: {exc}", file=sys.stderr)
        return 2
    finally:
        if graph is not None:
            graph.close()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
