"""Streams with their own clocks on one grid: interpolation error against its closed form,
exact pass-through, offsets, drift, rates, jitter, drops and duplicates counted; bags of
independently stamped topics analysed like one clock."""

from __future__ import annotations

import numpy as np
import pytest

from busdoor_ros.core.align import align_streams, interpolate
from busdoor_ros.core.bags import read_bag, read_recording, write_imu_streams
from busdoor_ros.core.errors import BagError, RecordingError
from busdoor_ros.core.modal import AnalyzerConfig, analyze_whole
from busdoor_ros.core.recording import G_MS2, stamps_ns
from busdoor_ros.core.sensor_chain import delay
from busdoor_ros.core.sim import Scenario, simulate

FS = 256.0
DT_NS = 1e9 / FS


def _sine(t_ns, f_hz, phase=0.3):
    return np.sin(2 * np.pi * f_hz * np.asarray(t_ns) / 1e9 + phase)


@pytest.mark.parametrize("f_hz", [10.0, 20.0, 30.0])
def test_cubic_interpolation_error_is_within_its_closed_form(f_hz):
    src = np.round(np.arange(4000) * DT_NS).astype(np.int64) + 7
    rng = np.random.default_rng(1)
    target = src[5:-5] + rng.integers(0, int(DT_NS), src.size - 10)
    values, ok = interpolate(src, _sine(src, f_hz), target, 1.5 * DT_NS)
    assert ok.all()
    bound = 3 / 128 * (2 * np.pi * f_hz / FS) ** 4  # 4-point Lagrange, uniform knots
    assert np.max(np.abs(values - _sine(target, f_hz))) <= 1.01 * bound


def test_shared_stamps_pass_through_exactly():
    src = np.round(np.arange(100) * DT_NS).astype(np.int64)
    v = np.random.default_rng(2).standard_normal((100, 3))
    out, ok = interpolate(src, v, src, 1.5 * DT_NS)
    assert ok.all() and np.array_equal(out, v)
    aligned = align_streams({"a": (src, v), "b": (src, -v)})
    assert aligned.grid == "" and np.array_equal(aligned.values["b"], -v)


def test_nothing_is_invented_inside_a_gap_or_beyond_the_ends():
    src = np.round(np.arange(50) * DT_NS).astype(np.int64)
    src = np.delete(src, [20, 21, 22])  # three samples dropped
    target = np.round((np.arange(-2, 53) + 0.5) * DT_NS).astype(np.int64)
    _, ok = interpolate(src, np.ones(src.size), target, 1.5 * DT_NS)
    inside_gap = (target > src[19]) & (target < src[20])
    outside = (target < src[0]) | (target > src[-1])
    assert not ok[inside_gap].any() and not ok[outside].any()
    assert ok[~inside_gap & ~outside].all()


def _streams(duration_s=30.0, seed=3):
    """portal at 200 Hz, left 256 Hz +1.3 ms and +100 ppm, right 256 Hz +2.7 ms, -60 ppm with
    jitter, 5 dropped and 2 duplicated samples: stamps are the sensors' true sample times."""
    rng = np.random.default_rng(seed)
    spec = {"portal": (200.0, 0.0, 0.0, 0.0), "left": (FS, 1.3e-3, 100.0, 0.0),
            "right": (FS, 2.7e-3, -60.0, 2e-5)}  # fmt: skip
    streams, truth = {}, {}
    for name, (fs, offset_s, ppm, jitter_s) in spec.items():
        n = int(duration_s * fs)
        t = np.arange(n) / (fs * (1 + ppm * 1e-6)) + offset_s + 10.0
        t = t + jitter_s * rng.uniform(-1, 1, n)
        ns = np.round(t * 1e9).astype(np.int64)
        values = np.column_stack([_sine(ns, 3.0), _sine(ns, 11.0), _sine(ns, 0.7)])
        streams[name], truth[name] = (ns, values), (fs, ppm)
    ns, v = streams["right"]
    keep = np.ones(ns.size, dtype=bool)
    keep[1000:1005] = False
    ns, v = ns[keep], v[keep]
    ns, v = np.insert(ns, [200, 300], ns[[200, 300]]), np.insert(v, [200, 300], v[[200, 300]], 0)
    streams["right"] = (ns, v)
    return streams, truth


def test_offset_drifting_jittery_streams_of_different_rates_meet_on_one_grid():
    streams, truth = _streams()
    aligned = align_streams(streams, reference="portal")
    assert aligned.grid == "left"  # the fastest stream's stamps: nothing is decimated
    t = aligned.time_ns
    assert np.array_equal(aligned.values["left"][:, 1], _sine(t, 11.0))
    for name in ("portal", "right"):
        err = np.abs(aligned.values[name][:, 1] - _sine(t, 11.0))
        bound = 3 / 128 * (2 * np.pi * 11.0 / truth[name][0]) ** 4
        assert err.max() < 1.5 * bound + 2 * np.pi * 11.0 * 2e-5 * (name == "right")
    right = aligned.reports["right"]
    assert right.duplicates == 2 and right.gaps == 1 and right.missing == 5
    assert right.drift_ppm == pytest.approx(-60 - 100, abs=3)  # against the grid (left)
    assert aligned.reports["portal"].rate_hz == pytest.approx(200.0, rel=1e-6)
    assert aligned.skipped["duplicated stamp (right)"] == 2
    assert aligned.skipped["grid time without a sample of right (edge or gap)"] >= 6


def test_a_bag_of_independently_clocked_topics_is_analysed_like_one_clock(tmp_path):
    """The issue's bag: portal, left and right stamped 0, 1.3 and 2.7 ms apart by their own
    drivers. The values are what each sensor read at its own stamps (band-limited shift of
    the simulated signals), so f0 and zeta must come out as the simulator's truth and the
    delay as zero: the stamps were honest."""
    sim = simulate(Scenario(duration_s=44.0), seed=7)
    rec = sim.recording.select(2.0)
    streams = {}
    for sensor, offset_s in (("portal", 0.0), ("left", 1.3e-3), ("right", 2.7e-3)):
        accel = rec.accel_ms2(sensor).copy()
        accel = delay(accel, -offset_s, rec.fs_hz)  # the value at t + offset
        streams[sensor] = (stamps_ns(rec.time_s + offset_s), accel)
    write_imu_streams(streams, tmp_path / "clocks")
    bag = read_bag(tmp_path / "clocks")
    assert bag.alignment["left"]["interpolated"] and not bag.alignment["portal"]["interpolated"]
    result = analyze_whole(bag.select(2.0, 40.0), AnalyzerConfig(input_model="foh"))
    for leaf, est in result.estimates.items():
        assert est.quality == "good", est.reason
        assert abs(est.delay_s) < 3e-4
        assert est.f0_hz == pytest.approx(sim.truth.f0_hz[leaf], rel=3e-3)
        assert est.zeta == pytest.approx(sim.truth.zeta[leaf], rel=0.1)


def test_topic_and_axis_maps_read_another_drivers_bag(tmp_path):
    n = 600
    ns = np.round(np.arange(n) * DT_NS).astype(np.int64)
    door = np.column_stack([_sine(ns, 9.0), np.zeros(n), np.full(n, G_MS2)])  # normal on x
    portal = np.column_stack([np.zeros(n), _sine(ns, 2.0), np.full(n, G_MS2)])
    write_imu_streams({"imu_front/data": (ns, portal), "door_l/imu": (ns, -door)}, tmp_path / "b")
    topics = {"portal": "/busdoor/imu_front/data/imu", "left": "/busdoor/door_l/imu/imu"}
    rec = read_recording(tmp_path / "b", topics=topics, axes={"left": "-x"})
    assert rec.sensors == ("portal", "left")
    np.testing.assert_array_equal(rec.axis_ms2("left", "y"), _sine(ns, 9.0))
    np.testing.assert_array_equal(rec.axis_ms2("portal", "y"), _sine(ns, 2.0))
    with pytest.raises(BagError, match="not Imu topics of the bag"):
        read_recording(tmp_path / "b", topics={"portal": "/imu/data"})
    with pytest.raises(RecordingError, match="axis must be one of"):
        read_recording(tmp_path / "b", topics=topics, axes={"left": "w"})


def test_analyze_cli_reads_a_foreign_bag_and_reports_the_delay(tmp_path):
    import json

    from busdoor_ros.cli import main

    sim = simulate(Scenario(duration_s=32.0), seed=9)
    rec = sim.recording.select(2.0)
    lag_s = 0.0045
    names = {"portal": "imu_front/data", "left": "door_l/imu", "right": "door_r/imu"}
    streams = {}
    for sensor, offset_s in (("portal", 0.0), ("left", 1.3e-3), ("right", 2.7e-3)):
        accel = delay(rec.accel_ms2(sensor), (lag_s if sensor != "portal" else 0.0) - offset_s, FS)
        streams[names[sensor]] = (stamps_ns(rec.time_s + offset_s), accel)
    write_imu_streams(streams, tmp_path / "foreign")
    topics = ",".join(f"{s}=/busdoor/{t}/imu" for s, t in names.items())
    out = tmp_path / "a.json"
    argv = ["analyze", str(tmp_path / "foreign"), "--topics", topics, "--json", str(out)]
    assert main(argv + ["--window", "28"]) == 0
    sensors = json.loads(out.read_text())["sensors"]
    for leaf in ("left", "right"):
        assert sensors[leaf]["delay_s"] == pytest.approx(lag_s, abs=5e-4)
        lo, hi = sensors[leaf]["delay_s_ci95"]
        assert lo < sensors[leaf]["delay_s"] < hi
        assert sensors[leaf]["f0_hz"] == pytest.approx(sim.truth.f0_hz[leaf], rel=3e-3)
    assert main(["analyze", str(tmp_path / "foreign"), "--json", str(out)]) == 0  # own names
    assert main(["analyze", str(tmp_path / "foreign"), "--topics", "left=/nope"]) == 2
    gap = tmp_path / "gap.json"  # the gap diagnosis and the model take the same bag
    assert main(["gap", "diagnose", str(tmp_path / "foreign"), "--topics", topics,
                 "--json", str(gap)]) == 0  # fmt: skip
    # the door is linear and its only departure is the leaves' lag behind the portal: the gap
    # finds that lag from the stamps' grid, takes it out and needs no effect
    diag = json.loads(gap.read_text())
    for leaf in ("left", "right"):
        start = diag["analyzer_start"][leaf]
        assert start["sensor_delay_taken_out"]
        assert start["sensor_delay_s"] == pytest.approx(lag_s, abs=5e-4)
    assert (diag["verdict"], diag["effects"]) == ("adequate", [])
    assert diag["gap_before"] <= diag["gap_floor"]
    door = tmp_path / "door.csv"
    assert main(["model", "simulate", "--model", "sdof", "--forcing", "base", "--base",
                 str(tmp_path / "foreign"), "--csv", str(door)]) == 2  # fmt: skip  # no portal name
    bag2 = tmp_path / "ours"
    write_imu_streams({s: streams[names[s]] for s in names}, bag2)  # our topic names
    assert main(["model", "simulate", "--model", "sdof", "--forcing", "base", "--base",
                 str(bag2), "--csv", str(door)]) == 0  # fmt: skip


def test_analyzer_takes_a_200_hz_portal_beside_256_hz_doors_chunk_by_chunk():
    """Live, through the analyzer's own grid: the portal at 200 Hz on its own clock, the doors
    at 256 Hz, pushed in uneven chunks; the grid is the doors' (the fastest), f0 and zeta are
    the simulator's and the delay is zero."""
    import scipy.interpolate
    import scipy.signal

    from busdoor_ros.core.modal import Analyzer

    sim = simulate(Scenario(duration_s=34.0), seed=4)
    rec = sim.recording
    fine = scipy.signal.resample_poly(rec.accel_ms2("portal"), 8, 1, axis=0)
    spline = scipy.interpolate.CubicSpline(np.arange(fine.shape[0]) / (8 * FS), fine, axis=0)
    t_portal = 1.0 + 0.0007 + np.arange(int(32 * 200)) / 200.0
    streams = {"portal": (stamps_ns(t_portal), spline(t_portal))}
    keep = (rec.time_s >= 1.0) & (rec.time_s < 33.0)
    for leaf in ("left", "right"):
        streams[leaf] = (stamps_ns(rec.time_s[keep]), rec.accel_ms2(leaf)[keep])
    cfg = AnalyzerConfig(window_s=30.0, min_window_s=30.0, hop_s=30.0, input_model="foh")
    analyzer = Analyzer(cfg)
    rng = np.random.default_rng(0)
    pos = dict.fromkeys(streams, 0)
    while any(pos[s] < streams[s][0].size for s in streams):
        for s, (ns, accel) in streams.items():
            n = int(rng.integers(1, 300))
            analyzer.push(s, ns[pos[s] : pos[s] + n], accel[pos[s] : pos[s] + n])
            pos[s] += n
    assert analyzer.fs_hz == pytest.approx(FS)
    result = analyzer.flush()
    for leaf, est in result.estimates.items():
        assert est.quality == "good", est.reason
        assert abs(est.delay_s) < 3e-4
        assert est.f0_hz == pytest.approx(sim.truth.f0_hz[leaf], rel=3e-3)
        assert est.zeta == pytest.approx(sim.truth.zeta[leaf], rel=0.1)


def test_simulated_sensor_delay_and_clipping_are_found_by_analyze(tmp_path, capsys):
    import json

    from busdoor_ros.cli import main

    delayed, truth = tmp_path / "delay.csv", tmp_path / "truth.json"
    assert main(["simulate", "--seed", "3", "--duration", "40", "--effect", "sensor_delay",
                 "--set", "delay_s=0.0098", "--csv", str(delayed), "--truth", str(truth)]) == 0
    out = tmp_path / "a.json"
    assert main(["analyze", str(delayed), "--json", str(out)]) == 0
    sensors, known = json.loads(out.read_text())["sensors"], json.loads(truth.read_text())
    for leaf in ("left", "right"):
        lo, hi = sensors[leaf]["delay_s_ci95"]
        assert lo < 0.0098 < hi and sensors[leaf]["quality"] == "good"
        assert sensors[leaf]["zeta"] == pytest.approx(known["zeta"][leaf], rel=0.1)
    # on one clock the delay is the gap's to name: its fitted delay inside the analyzer's
    # interval on the same data (one recording, one answer)
    gap = tmp_path / "gap.json"
    assert main(["gap", "diagnose", str(delayed), "--json", str(gap)]) == 0
    diag = json.loads(gap.read_text())
    assert diag["effects"] == ["sensor_delay"], diag["effects"]
    fitted_s = diag["params"]["effects"][0]["params"]["delay_s"]
    for leaf in ("left", "right"):
        lo, hi = sensors[leaf]["delay_s_ci95"]
        assert lo <= fitted_s <= hi, (leaf, fitted_s, lo, hi)
    clipped = tmp_path / "clip.csv"
    assert main(["simulate", "--seed", "3", "--duration", "40", "--effect", "sensor_clipping",
                 "--set", "full_scale_g=0.08", "--csv", str(clipped)]) == 0
    capsys.readouterr()
    assert main(["analyze", str(clipped)]) == 0
    table = capsys.readouterr().out
    assert "fault" in table and "flat tops" in table and "left: saturated" in table


def test_a_csv_whose_sensors_stamp_their_own_time_is_read_on_one_grid(tmp_path):
    """A logger writing each sensor's own stamp beside its sample (`<sensor>_time [ms]`),
    clocks 0, 1.3 and 2.7 ms apart: one grid, the simulator's f0 and zeta, no delay."""
    from busdoor_ros.core.recording import read_csv

    sim = simulate(Scenario(duration_s=34.0), seed=12)
    rec = sim.recording.select(2.0)
    columns, header = [], []
    for sensor, offset_s in (("portal", 0.0), ("left", 1.3e-3), ("right", 2.7e-3)):
        columns.append(1e3 * (rec.time_s + offset_s))
        header.append(f"{sensor}_time [ms]")
        shifted = delay(rec.accel[sensor], -offset_s, rec.fs_hz)  # read at its own stamps
        columns += [shifted[:, i] for i in range(3)]
        header += [f"{sensor}_{a} [g]" for a in "xyz"]
    rows = np.column_stack(columns)
    (tmp_path / "clocks.csv").write_text(
        ",".join(header) + "\n" + "\n".join(",".join(map(repr, r.tolist())) for r in rows) + "\n"
    )
    got = read_csv(tmp_path / "clocks.csv")
    assert got.alignment["right"]["interpolated"] and got.sensors == ("portal", "left", "right")
    result = analyze_whole(got.select(2.0, 30.0), AnalyzerConfig(input_model="foh"))
    for leaf, est in result.estimates.items():
        assert est.quality == "good", est.reason
        assert abs(est.delay_s) < 3e-4
        assert est.f0_hz == pytest.approx(sim.truth.f0_hz[leaf], rel=3e-3)
    (tmp_path / "half.csv").write_text("portal_time,portal_x,portal_y,portal_z,left_x,left_y,"
                                       "left_z\n0,0,0,0,0,0,0\n")  # fmt: skip
    with pytest.raises(RecordingError, match="left has no such column"):
        read_csv(tmp_path / "half.csv", units="g")
