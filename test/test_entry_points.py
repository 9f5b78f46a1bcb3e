"""Every node's own entry point (`ros2 run busdoor_ros <node>`) idles without burning a core and
stops cleanly (status 0) on SIGINT and SIGTERM, as systemd and Ctrl-C expect."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def _first_line(proc, timeout_s: float) -> str:
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    assert ready, f"no output within {timeout_s:g} s"
    return proc.stdout.readline()


@pytest.mark.parametrize(("node", "sig"), [("analyzer_node", "SIGINT"),
                                           ("gap_node", "SIGTERM")])  # fmt: skip
def test_node_idles_and_stops_on_a_signal(node, sig):
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    code = f"from busdoor_ros.nodes.{node} import main; main()"
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)  # fmt: skip
    try:
        started = _first_line(proc, timeout_s=60.0)  # its first log line: it is up (or died)
        assert proc.poll() is None and "[INFO]" in started, started + proc.stdout.read()
        time.sleep(0.5)  # into its spin loop
        cpu_before = _cpu_s(proc.pid)
        time.sleep(2.0)
        idle_share = (_cpu_s(proc.pid) - cpu_before) / 2.0
        proc.send_signal(getattr(signal, sig))
        assert proc.wait(timeout=10) == 0
    finally:
        proc.kill()
    assert idle_share < 0.2, f"{node} used {100 * idle_share:.0f} % of a core with no input"
