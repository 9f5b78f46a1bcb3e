"""Shared fixtures: an in-process ROS graph (one Context, one executor, no launch) and the sample.

Graph tests use it like this:

    def test_something(ros_graph):
        talker = ros_graph.add(ReplayNode(context=ros_graph.context, parameter_overrides=[...]))
        listener = ros_graph.add(Listener(context=ros_graph.context))
        assert ros_graph.spin_until(lambda: talker.done, timeout_s=10.0)
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import pytest

# One OpenBLAS thread per test process, set before numpy loads: its default two threads spin
# on a 2-core machine, and two xdist workers then run 11 gap diagnoses in 71 s instead of 22 s
# (one process alone: the same 20-24 s wall for twice the CPU).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# DDS discovery stays on this machine unless the caller says otherwise; set before rclpy loads.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
# One DDS domain per test process: other suites on this machine (domain 0 by default) and the
# other xdist worker publish on the same topic names, and a stranger's Imu in a recorder's bag
# is a failure that is no bug. The run's base (ROS_DOMAIN_ID if given, else one drawn from the
# pid) is inherited by the xdist workers, which add their index; subprocesses inherit the result.
_BASE = os.environ.setdefault("BUSDOOR_TEST_DOMAIN_BASE",
                              os.environ.get("ROS_DOMAIN_ID") or str(1 + os.getpid() % 90))
os.environ["ROS_DOMAIN_ID"] = str(int(_BASE) + int(os.environ.get("PYTEST_XDIST_WORKER",
                                                                  "gw0")[2:]))

REPO = Path(__file__).resolve().parents[1]
_SPIN_SLICE_S = 0.05  # longest single wait, so predicates are re-checked often


class RosGraph:
    """Nodes sharing one Context and one executor, the one the nodes ship with."""

    def __init__(self, context, executor) -> None:
        self.context = context
        self.executor = executor
        self.nodes: list = []

    def add(self, node):
        """Put `node` (created with context=self.context) on the executor; returns it."""
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def spin_until(self, predicate, timeout_s: float = 10.0) -> bool:
        """Spin until predicate() is true (True) or timeout_s has passed (False)."""
        from busdoor_ros.nodes.common import spin_until

        return spin_until(self.executor, predicate, timeout_s, _SPIN_SLICE_S)

    def spin_for(self, seconds: float) -> None:
        """Spin for `seconds` of wall time, whatever happens."""
        from busdoor_ros.nodes.common import spin_until

        spin_until(self.executor, timeout_s=seconds, slice_s=_SPIN_SLICE_S)

    def close(self) -> None:
        self.executor.shutdown()
        for node in reversed(self.nodes):
            node.destroy_node()
        self.nodes.clear()
        self.context.try_shutdown()


@pytest.fixture
def ros_graph():
    """A fresh graph per test, on this process' domain (ROS_DOMAIN_ID, set above)."""
    import rclpy
    from rclpy.context import Context

    from busdoor_ros.nodes.common import make_executor

    context = Context()
    domain = os.environ.get("ROS_DOMAIN_ID")
    if domain:
        rclpy.init(context=context, domain_id=int(domain))
    else:
        rclpy.init(context=context)
    graph = RosGraph(context, make_executor(context=context))
    try:
        yield graph
    finally:
        graph.close()


class BundledSample(NamedTuple):
    csv: Path  # bags/sample.csv: thesis layout with a header, in g
    bag: Path  # bags/sample_mcap/: rosbag2 (mcap), the same samples in m/s^2


@pytest.fixture(scope="session")
def bundled_sample() -> BundledSample:
    sample = BundledSample(REPO / "bags" / "sample.csv", REPO / "bags" / "sample_mcap")
    missing = [str(p) for p in sample if not p.exists()]
    assert not missing, f"bundled sample missing: {missing} (run tools/make_sample.py)"
    return sample

