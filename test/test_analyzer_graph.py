"""Graph test: the bundled sample replayed through analyzer_node in-process.

The node's estimates equal `busdoor analyze`'s core (analyze_recording) for the same data, its
topics carry them stamped with the data's time, and they match the simulator's ground truth.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from busdoor_ros.cli import demo
from busdoor_ros.core.bags import read_recording
from busdoor_ros.core.modal import AnalyzerConfig, analyze_recording

REPO = Path(__file__).resolve().parents[1]
STOP_S = 18.0  # replay this much of the sample (the replay runs ~200 rows/s on 2 busy cores)
PARAMS = {"window_s": 12.0, "min_window_s": 10.0, "hop_s": 1.0}


def _sample_truth(bundled_sample):
    """bags/sample_truth.json (written by tools/make_sample.py with the sample), or None."""
    path = bundled_sample.csv.with_name("sample_truth.json")
    return json.loads(path.read_text()) if path.exists() else None


def test_replayed_sample_node_equals_cli_and_truth(ros_graph, bundled_sample):
    from busdoor_interfaces.msg import ModalEstimate, Spectrum
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from busdoor_ros.nodes.analyzer_node import AnalyzerNode
    from busdoor_ros.nodes.replay_node import ReplayNode

    ctx = ros_graph.context
    analyzer = ros_graph.add(
        AnalyzerNode(
            context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in PARAMS.items()]
        )
    )
    listener = ros_graph.add(Node("analyzer_listener", context=ctx))
    got = {"f0": [], "zeta": [], "diag": [], "estimate": [], "spectra": []}
    listener.create_subscription(ModalEstimate, "/busdoor/left/estimate", got["estimate"].append,
                                 100)
    listener.create_subscription(Spectrum, "/busdoor/left/spectra", got["spectra"].append, 100)
    listener.create_subscription(Vector3Stamped, "/busdoor/left/f0", got["f0"].append, 100)
    listener.create_subscription(Vector3Stamped, "/busdoor/left/zeta", got["zeta"].append, 100)
    from diagnostic_msgs.msg import DiagnosticArray

    listener.create_subscription(DiagnosticArray, "/diagnostics", got["diag"].append, 100)
    replay = ros_graph.add(
        ReplayNode(
            context=ctx,
            parameter_overrides=[
                Parameter("recording", value=str(bundled_sample.csv)),
                Parameter("rate_factor", value=0.0),
                Parameter("stop_s", value=STOP_S),
            ],
        )
    )
    assert ros_graph.spin_until(lambda: replay.done, timeout_s=120.0), "replay did not finish"
    assert replay.error is None
    n_expected = int(STOP_S) - 1  # boundaries 1 .. 17 s; 18 s needs a sample at or after it
    ros_graph.spin_until(lambda: len(analyzer.history) >= n_expected, timeout_s=10.0)
    ros_graph.spin_for(0.3)

    # Same data through the CLI's core: the same numbers.
    rec = read_recording(bundled_sample.csv).select(0.0, STOP_S)
    cfg = AnalyzerConfig(**PARAMS)
    offline = analyze_recording(rec, cfg)
    node = list(analyzer.history)
    assert [r.t_end_s for r in node] == [r.t_end_s for r in offline]
    assert len(node) == n_expected
    with_estimates = 0
    for a, b in zip(node, offline, strict=True):
        for door in cfg.doors:
            ea, eb = a.estimates[door], b.estimates[door]
            assert (ea.quality, ea.has_estimate) == (eb.quality, eb.has_estimate)
            if ea.has_estimate:
                with_estimates += 1
                for key in ("f0_hz", "zeta", "excitation_hz"):
                    assert getattr(ea, key) == pytest.approx(getattr(eb, key), rel=1e-9)
    assert with_estimates >= 2 * (n_expected - 10)
    for result in node:
        assert all(c.gaps == 0 and c.duplicates == 0 for c in result.counters.values())

    # The typed estimate: one per window, stamped with data time; no number without an estimate.
    good = [r for r in node if r.estimates["left"].has_estimate]
    assert len(got["estimate"]) == len(node)
    for msg, result in zip(got["estimate"], node, strict=True):
        est = result.estimates["left"]
        assert msg.header.stamp.sec == int(result.t_end_s) and msg.header.frame_id == "busdoor_left"
        assert (msg.sensor, msg.quality, msg.reason) == ("left", est.quality, est.reason)
        if not est.has_estimate:
            assert math.isnan(msg.f0_hz) and math.isnan(msg.zeta) and msg.reason
            continue
        assert msg.f0_hz_ci95[0] < msg.f0_hz < msg.f0_hz_ci95[1]
        assert msg.zeta_ci95[0] < msg.zeta < msg.zeta_ci95[1]
        assert (msg.f0_hz, msg.zeta) == (est.f0_hz, est.zeta)
        delay = getattr(est, "delay_s", None)  # the analyzer's delay estimate, where it has one
        assert math.isnan(msg.delay_s) if delay is None else msg.delay_s == delay
    spectra = got["spectra"][-1]
    n_bins = len(spectra.freq_hz)
    assert n_bins > 10 and len(spectra.psd_m2s4_per_hz) == n_bins
    assert len(spectra.transmissibility_abs) == n_bins
    peak_hz = spectra.freq_hz[int(np.argmax(spectra.transmissibility_abs))]
    assert abs(peak_hz - good[-1].estimates["left"].f0_hz) < 0.5  # resonance of the door

    # Deprecated Vector3Stamped topics, kept for one release: x = value inside [y, z].
    assert len(got["f0"]) == len(good) and len(got["zeta"]) == len(good)
    last = got["f0"][-1]
    assert last.header.stamp.sec == int(good[-1].t_end_s) and last.header.frame_id == "busdoor_left"
    assert last.vector.y < last.vector.x < last.vector.z
    assert last.vector.x == pytest.approx(good[-1].estimates["left"].f0_hz, rel=1e-12)
    # each node publishes its own /diagnostics at 1 Hz: the messages so far may all be the
    # replay's (a clean-clone CI run replayed the sample before the analyzer's first), so wait
    # for one of the analyzer's; the latest status of each name counts
    def levels() -> dict:
        return {s.name: s.level for msg in got["diag"] for s in msg.status}

    assert ros_graph.spin_until(lambda: "busdoor/analyzer_node: left" in levels(), timeout_s=5.0)
    settled = functools.partial(demo.analyzer_settled, analyzer)
    assert settled() or ros_graph.spin_until(settled, timeout_s=3.0)
    report = demo.analyzer_report(analyzer)
    assert "left" in report and f"t = {node[-1].t_end_s:g} s" in report

    # Ground truth of the simulator that made the sample.
    truth = _sample_truth(bundled_sample)
    assert truth is not None, "bags/sample_truth.json (part of the bundled sample) is missing"
    for door, est in good[-1].estimates.items():
        # Within 4 standard errors (twice the 95 % half-width) and the tolerances.
        f0, zeta = truth["f0_hz"][door], truth["zeta"][door]
        (f_lo, f_hi), (z_lo, z_hi) = est.f0_hz_ci95, est.zeta_ci95
        assert abs(est.f0_hz - f0) < min(f_hi - f_lo, 0.003 * f0)
        assert abs(est.zeta - zeta) < min(z_hi - z_lo, 0.12 * zeta)
        assert abs(est.excitation_hz - truth["excitation_hz"]) < 0.5


def test_stale_without_data(ros_graph):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from busdoor_ros.nodes.analyzer_node import AnalyzerNode

    ctx = ros_graph.context
    ros_graph.add(
        AnalyzerNode(context=ctx, parameter_overrides=[Parameter("stale_timeout_s", value=0.2)])
    )
    listener = ros_graph.add(Node("stale_listener", context=ctx))
    got = []
    listener.create_subscription(DiagnosticArray, "/diagnostics", got.append, 10)
    assert ros_graph.spin_until(lambda: bool(got), timeout_s=5.0)
    assert {s.level for s in got[-1].status} == {DiagnosticStatus.STALE}
    assert len(got[-1].status) == 3


def test_bad_parameters_are_refused(ros_graph):
    from rclpy.parameter import Parameter

    from busdoor_ros.core.errors import ParameterError
    from busdoor_ros.nodes.analyzer_node import AnalyzerNode

    ctx = ros_graph.context
    with pytest.raises(ParameterError, match="reference"):
        AnalyzerNode(context=ctx, parameter_overrides=[Parameter("reference_sensor", value="roof")])
    node = ros_graph.add(AnalyzerNode(context=ctx))
    result = node.set_parameters([Parameter("f0_warn_band_rel", value=5.0)])[0]
    assert not result.successful  # outside the declared range
    result = node.set_parameters([Parameter("window_s", value=10.0)])[0]
    assert not result.successful  # read-only: needs a restart
    assert node.set_parameters([Parameter("baseline_f0_hz", value=10.2)])[0].successful


def test_cli_json_holds_the_core_numbers(bundled_sample, tmp_path, capsys):
    from busdoor_ros.cli import main
    from busdoor_ros.core.modal import analyze_whole

    out = tmp_path / "out.json"
    assert main(["analyze", str(bundled_sample.bag), "--json", str(out), "--window", "30"]) == 0
    table = capsys.readouterr().out
    assert "left" in table and "right" in table and "f0 Hz" in table
    data = json.loads(out.read_text())
    whole = analyze_whole(read_recording(bundled_sample.bag), AnalyzerConfig(window_s=30.0))
    for door in ("left", "right"):
        got, want = data["sensors"][door], whole.estimates[door]
        for key in ("f0_hz", "f0_hz_ci95", "zeta", "zeta_ci95", "excitation_hz", "quality"):
            assert key in got
        assert got["f0_hz"] == pytest.approx(want.f0_hz, rel=1e-12)
        assert got["f0_hz_ci95"][0] < got["f0_hz"] < got["f0_hz_ci95"][1]
        assert got["method"] == "transmissibility-eiv-ml"
    assert len(data["windows"]) == 52 and data["windows"][-1]["t_end_s"] == 52.0
    assert main(["analyze", str(tmp_path / "missing.csv")]) == 2


@pytest.mark.parametrize("frame", ["", "a", "busdoor_left", "x" * 13, "ümlaut"])
def test_imu_read_from_cdr_bytes_equals_the_message(frame):
    from rclpy.serialization import serialize_message

    from busdoor_ros.nodes.common import imu_stamp_accel, make_imu

    msg = make_imu(1_797_162_708_730_658_034, (0.125, -2.5e-3, 9.80665), frame)
    want = (1_797_162_708_730_658_034, 0.125, -2.5e-3, 9.80665)
    assert imu_stamp_accel(serialize_message(msg)) == want
    assert imu_stamp_accel(msg) == want


def test_config_file_loads_into_the_node(ros_graph):
    from rclpy.parameter import Parameter, parameter_dict_from_yaml_file

    from busdoor_ros.nodes.analyzer_node import PARAMETERS, AnalyzerNode

    path = REPO / "config" / "analyzer.yaml"
    params = parameter_dict_from_yaml_file(str(path), target_nodes=["/**/analyzer_node"])
    assert set(params) == set(PARAMETERS)  # every parameter documented in the file
    overrides = [Parameter.from_parameter_msg(p) for p in params.values()]
    node = ros_graph.add(AnalyzerNode(context=ros_graph.context, parameter_overrides=overrides))
    assert node.cfg.axis == "y" and node.cfg.reference == "portal"
    defaults = AnalyzerNode(context=ros_graph.context)
    assert node.cfg == defaults.cfg  # the file holds the defaults
    defaults.destroy_node()
