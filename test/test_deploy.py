"""The deployment (issue 12, security): the unit's sandbox, a config that works inside it,
file parameters kept inside configured roots, sample-meaning parameters fixed at run time."""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import sys
import time

import pytest
import yaml
from conftest import REPO
from rclpy.parameter import Parameter

from busdoor_ros.graph import load_plan

UNIT = REPO / "deploy" / "busdoor.service"
BUS_CONFIG = REPO / "deploy" / "graph.yaml"


def _unit() -> dict[str, list[str]]:
    keys: dict[str, list[str]] = {}
    for line in UNIT.read_text().splitlines():
        if "=" in line and not line.startswith(("#", "[")):
            key, value = line.split("=", 1)
            keys.setdefault(key.strip(), []).append(value.strip())
    return keys


def test_the_shipped_bus_config_writes_only_where_the_unit_may():
    unit = _unit()
    writable = unit["ReadWritePaths"] + [f"/var/lib/{d}" for d in unit.get("StateDirectory", [])]
    assert unit["ProtectHome"] == ["yes"] and unit["ProtectSystem"] == ["strict"]
    plan = load_plan(BUS_CONFIG)
    assert plan["source"] == "driver" and "recorder_node" in plan["nodes"]
    assert "--config /etc/busdoor/graph.yaml" in unit["ExecStart"][0]
    raw = yaml.safe_load(BUS_CONFIG.read_text())
    # the node sections must reach nodes in a namespace (/busdoor by default): '/**/<node>'
    assert all(k == "busdoor_graph" or k.startswith("/**/") for k in raw), sorted(raw)
    doc = {k.removeprefix("/**/"): v for k, v in raw.items()}
    recorder = doc["recorder_node"]["ros__parameters"]
    directory = recorder["directory"]
    assert not directory.startswith(("~", "/home", "/root", "/tmp"))
    assert any(directory == w or directory.startswith(w.rstrip("/") + "/") for w in writable)
    assert recorder["allowed_roots"] and all(
        any(r.startswith(w) for w in writable) for r in recorder["allowed_roots"]
    )
    assert doc["driver_node"]["ros__parameters"]["allow_reconfigure"] is False


def test_the_unit_keeps_the_compiled_rk4_loop_where_it_may_write():
    """ProtectHome hides ~/.cache and PrivateTmp's /tmp lives one start: the loop's cache goes
    to the unit's CacheDirectory, so a restart does not compile it again."""
    unit = _unit()
    cache = dict(e.split("=", 1) for e in unit["Environment"])["BUSDOOR_CACHE_DIR"]
    assert cache in [f"/var/cache/{d}" for d in unit.get("CacheDirectory", [])]


def test_the_unit_has_the_sandbox_the_issue_asks_for():
    unit = _unit()
    for key in ("ProtectKernelTunables", "ProtectKernelModules", "ProtectControlGroups",
                "LockPersonality", "RestrictRealtime", "NoNewPrivileges"):  # fmt: skip
        assert unit.get(key) == ["yes"], key
    assert unit["UMask"] == ["0027"]
    assert set(unit["RestrictAddressFamilies"][0].split()) == {
        "AF_UNIX", "AF_INET", "AF_INET6", "AF_NETLINK"}  # fmt: skip
    assert any(v.startswith("@system-service") for v in unit["SystemCallFilter"])


def test_systemd_analyze_security_scores_the_unit_ok():
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze not installed: the score is in the unit's comment")
    out = subprocess.run([tool, "security", "--offline=true", str(UNIT)], capture_output=True,
                         text=True, timeout=60)  # fmt: skip
    match = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", out.stdout)
    assert match, out.stdout[-500:] + out.stderr[-500:]
    score = float(match[1])
    assert score <= 2.0, score  # was 8.5 EXPOSED
    assert f"scores this {score:.1f}" in UNIT.read_text()  # the comment says the real score


def test_file_parameters_stay_inside_allowed_roots(ros_graph, tmp_path, bundled_sample):
    from busdoor_ros.nodes.recorder_node import RecorderNode
    from busdoor_ros.nodes.replay_node import ReplayNode

    inside = tmp_path / "bags"
    roots = Parameter("allowed_roots", value=[str(inside)])
    for directory in (tmp_path / "elsewhere", inside / ".." / "escape"):
        with pytest.raises(ValueError, match="outside allowed_roots"):
            RecorderNode(context=ros_graph.context, parameter_overrides=[
                Parameter("directory", value=str(directory)), roots])  # fmt: skip
    node = ros_graph.add(RecorderNode(context=ros_graph.context, parameter_overrides=[
        Parameter("directory", value=str(inside / "splits")), roots]))  # fmt: skip
    assert node.recorder.directory == inside / "splits"
    replay = ros_graph.add(ReplayNode(context=ros_graph.context, parameter_overrides=[
        Parameter("recording", value=str(bundled_sample.csv)), roots]))  # fmt: skip
    assert replay.done and "outside allowed_roots" in replay.error


def test_driver_units_and_range_are_read_only_unless_reconfiguration_is_enabled(
    ros_graph, tmp_path
):
    from busdoor_ros.nodes.driver_node import DriverNode

    port = Parameter("port", value=str(tmp_path / "no-such-port"))
    locked = ros_graph.add(DriverNode(context=ros_graph.context, parameter_overrides=[port]))
    for name, value in (("units", "m/s^2"), ("range_max", 1e-6)):
        (result,) = locked.set_parameters([Parameter(name, value=value)])
        assert not result.successful and "read-only" in result.reason
    assert locked.parser.units == "g" and locked.parser.range_max == 16.0
    open_node = ros_graph.add(DriverNode("driver_open", context=ros_graph.context,
                                         parameter_overrides=[port, Parameter(
                                             "allow_reconfigure", value=True)]))  # fmt: skip
    (result,) = open_node.set_parameters([Parameter("units", value="m/s^2")])
    assert result.successful and open_node.parser.units == "m/s^2"


def test_replay_node_stops_on_sigint_without_a_fatal_message(tmp_path):
    command = [sys.executable, "-c", "from busdoor_ros.nodes.replay_node import main; main()",
               "--ros-args", "-p", "min_subscribers:=0", "-p", "rate_factor:=0.0",
               "-p", "loop:=true"]  # fmt: skip
    for delay_s in (0.0, 2.0):  # as soon as it publishes, and while publishing flat out
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True)  # fmt: skip
        try:
            seen = []
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and "replaying" not in (seen[-1] if seen else ""):
                seen.append(proc.stdout.readline())
            time.sleep(delay_s)
            proc.send_signal(signal.SIGINT)
            out, _ = proc.communicate(timeout=20)
        finally:
            proc.kill()
        out = "".join(seen) + out
        assert "replaying" in out, out[-2000:]
        assert "FATAL" not in out and "Traceback" not in out, out[-2000:]
        assert proc.returncode == 0, out[-2000:]
