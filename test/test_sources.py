"""Issue 23: recordings made by other hands, read as they come through one pipeline.

Contracts: the rate from a line through the stamps (a 1 ms logger clock at 256 Hz is 256 Hz,
not 250), glitches bridged like dropped samples and counted, a bag and the CSV bag2csv writes
from it read to the same numbers; the analyzer's automatic band at 30 Hz and 1 kHz against the
simulator's truth; the shared shake-table recordings (skipped when absent) against the H1 band
their README gives.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from busdoor_ros.cli import main
from busdoor_ros.core.align import fit_clock
from busdoor_ros.core.bags import read_bag, write_imu_streams
from busdoor_ros.core.errors import RecordingError
from busdoor_ros.core.fleet.layout import scan_fleet
from busdoor_ros.core.fleet.tasks import TaskOptions, analyze_entry
from busdoor_ros.core.modal import AnalyzerConfig, analyze_whole
from busdoor_ros.core.modal.window import find_modes
from busdoor_ros.core.recording import Recording, read_csv, write_csv
from busdoor_ros.core.sim import Scenario, simulate
from busdoor_ros.core.sources import read_recording

SHAKE = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "shake-table"
needs_shake = pytest.mark.skipif(not SHAKE.is_dir(), reason="shared shake-table data absent")


def _sine_rec(time_s, f_hz=7.0):
    a = np.sin(2 * np.pi * f_hz * time_s)
    accel = {s: np.column_stack([0.1 * a, a * (1 + i), 0.01 * a + 9.8])
             for i, s in enumerate(("portal", "left"))}  # fmt: skip
    return Recording(time_s, accel, "m/s^2")


def test_a_1_ms_stamp_clock_at_256_hz_is_256_hz_and_its_stamps_re_derived(tmp_path):
    true_s = np.arange(2000) / 256.0
    write_csv(_sine_rec(np.floor(true_s * 1000) / 1000), tmp_path / "ms.csv")  # steps 3, 4 ms
    rec = read_csv(tmp_path / "ms.csv")
    assert rec.fs_hz == pytest.approx(256.0, rel=1e-5)
    assert rec.alignment["portal"]["clock_resolution_s"] == 1e-3
    # the line's stamps: within the clock's resolution of the true sample times
    assert np.max(np.abs(rec.time_s - true_s - (rec.time_s[0] - true_s[0]))) < 1e-3


def test_fit_clock_counts_dropped_samples_and_ignores_arrival_jitter():
    rng = np.random.default_rng(1)
    k = np.delete(np.arange(1000), [100, 500, 501])
    stamps = (k * 4e6 + rng.uniform(-1.5e6, 1.5e6, k.size)).astype(np.int64)  # +-37 % jitter
    clock = fit_clock(stamps)
    assert clock.rate_hz == pytest.approx(250.0, rel=1e-4)
    assert int(np.sum(np.diff(clock.index) - 1)) == 3


@pytest.mark.parametrize(("cell", "reason"), [("nan", "NaN or inf"), ("1e308", "absurd value"),
                                              ("1000", "one-sample spike")])
def test_one_bad_cell_is_bridged_and_counted_not_the_file_refused(tmp_path, cell, reason):
    rec = _sine_rec(np.arange(3000) / 256.0)
    write_csv(rec, tmp_path / "a.csv")
    rows = (tmp_path / "a.csv").read_text().splitlines()
    cells = rows[1001].split(",")
    cells[5] = cell  # left_y, sample 1000
    rows[1001] = ",".join(cells)
    (tmp_path / "a.csv").write_text("\n".join(rows) + "\n")
    with np.errstate(all="raise"):
        got = read_csv(tmp_path / "a.csv")
    assert got.glitches == {"left": {reason: 1}}
    assert got.n_samples == rec.n_samples
    # the cubic over a 7 Hz sine at 256 Hz: (3/128) (2 pi 7 / 128)^4 of the amplitude, x2 gap
    assert abs(got.accel["left"][1000, 1] - rec.accel["left"][1000, 1]) < 0.01


def test_a_mostly_bad_sensor_is_excluded_with_its_share_named(tmp_path):
    rec = _sine_rec(np.arange(1000) / 256.0)
    rec.accel["left"][::3] = np.nan  # a third of the samples
    write_csv(rec, tmp_path / "a.csv")
    got = read_csv(tmp_path / "a.csv")
    assert got.sensors == ("portal",)
    assert "33.4 % of its samples bad" in got.excluded["left"]


@settings(max_examples=12, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rate_hz=st.sampled_from([30.0, 120.0, 250.0, 256.0, 1000.0]),
       jitter=st.floats(0.0, 0.45), drop=st.integers(0, 3), glitch=st.booleans(),
       seed=st.integers(0, 2**16))
def test_a_bag_and_the_csv_bag2csv_writes_from_it_read_the_same(
    tmp_path_factory, rate_hz, jitter, drop, glitch, seed
):
    tmp = tmp_path_factory.mktemp("prop")
    rng = np.random.default_rng(seed)
    n = 600
    k = np.sort(rng.choice(np.arange(n), n - drop, replace=False))
    step_ns = 1e9 / rate_hz
    stamps = (1_700_000_000e9 + k * step_ns + jitter * step_ns * rng.uniform(-1, 1, k.size))
    stamps = stamps.astype(np.int64)
    streams = {}
    for s in ("portal", "left"):
        v = np.column_stack([rng.normal(0, 1, k.size) for _ in range(3)])
        if glitch:
            v[k.size // 2, 1] = np.nan
        streams[s] = (stamps, v)
    write_imu_streams(streams, tmp / "bag")
    assert main(["bag2csv", str(tmp / "bag"), str(tmp / "out.csv"), "--units", "m/s^2"]) == 0
    from_bag, from_csv = read_bag(tmp / "bag"), read_csv(tmp / "out.csv")
    assert from_csv.n_samples == from_bag.n_samples
    np.testing.assert_allclose(from_csv.time_s - from_bag.time_s[0],
                               from_bag.time_s - from_bag.time_s[0], atol=2e-9)  # fmt: skip
    for s in from_bag.sensors:
        np.testing.assert_allclose(from_csv.accel[s], from_bag.accel[s], rtol=1e-12, atol=1e-12)
    assert from_csv.fs_hz == pytest.approx(from_bag.fs_hz, rel=1e-9)


def test_modes_are_the_peaks_of_two_sdof_transmissibilities():
    f = np.linspace(0.5, 40, 2000)

    def h2(f0, zeta):
        r = f / f0
        return (1 + (2 * zeta * r) ** 2) / ((1 - r * r) ** 2 + (2 * zeta * r) ** 2)

    modes = find_modes(f, h2(3.6, 0.02) + 0.3 * h2(11.5, 0.02), (1.0, 38.0))
    assert [round(m.f0_hz, 1) for m in modes] == [3.6, 11.5]
    assert modes[0].zeta == pytest.approx(0.02, rel=0.15)


@pytest.fixture(scope="module")
def sim_truth(tmp_path_factory):
    """The simulator's leaves at 30 Hz and 1 kHz (same seed), and their true f0 / zeta."""
    tmp = tmp_path_factory.mktemp("rates")
    out = {}
    for fs in (30, 1000):
        csv, truth = tmp / f"s{fs}.csv", tmp / f"t{fs}.json"
        assert main(["simulate", "--seed", "3", "--duration", "120", "--fs", str(fs),
                     "--csv", str(csv), "--truth", str(truth)]) == 0  # fmt: skip
        leaves = json.loads(truth.read_text())["leaves"]
        out[fs] = (read_recording(csv), {
            d: (np.sqrt(p["k_n_per_m"] / p["m_kg"]) / (2 * np.pi),
                p["c_ns_per_m"] / (2 * np.sqrt(p["k_n_per_m"] * p["m_kg"])))
            for d, p in leaves.items()})  # fmt: skip
    return out


@pytest.mark.parametrize("fs", [30, 1000])
def test_the_automatic_band_finds_the_door_at_30_hz_and_1_khz(sim_truth, fs):
    rec, truth = sim_truth[fs]
    whole = analyze_whole(rec, AnalyzerConfig())  # no band given
    for door, est in whole.estimates.items():
        f0, zeta = truth[door]
        assert est.quality == "good", est.reason
        assert est.f0_hz_ci95[0] <= f0 <= est.f0_hz_ci95[1]
        assert est.zeta_ci95[0] <= zeta <= est.zeta_ci95[1]


def test_a_search_band_past_nyquist_is_clipped_and_said(sim_truth):
    rec, _ = sim_truth[30]
    est = analyze_whole(rec, AnalyzerConfig(search_band_hz=(5.0, 20.0))).estimates["left"]
    assert est.search_band_hz == pytest.approx((5.0, 12.0))
    assert "crosses Nyquist (15 Hz" in est.reason


def _shake(folder, **files):
    return {s: str(SHAKE / folder / f) for s, f in files.items()}


ONE_STORY = ["elcentro1", "northridge1", "sine1"]


@needs_shake
@pytest.mark.parametrize("trial", ONE_STORY)
def test_the_1_story_frame_is_found_within_3_percent_of_its_h1_peak(trial):
    files = _shake("stiff-1-story", portal=f"{trial}_table.csv", left=f"{trial}_top.csv")
    rec = read_recording(sensor_files=files, axes={"portal": "x", "left": "x"})
    assert rec.fs_hz == pytest.approx(120.0, rel=1e-3)  # the README's ~120 Hz
    assert rec.glitches["left"]["all-zero first row"] == 1  # the README's first row
    est = analyze_whole(rec, AnalyzerConfig(sensors=("portal", "left"))).estimates["left"]
    assert 22.0 * 0.97 <= est.f0_hz <= 22.3 * 1.03  # README: H1 peak at 22.0-22.3 Hz
    assert est.quality != "suspect", est.reason


@needs_shake
def test_the_3_story_top_floor_reports_its_first_mode():
    files = _shake("flexible-3-story", portal="sine15_table.csv", right="sine15_floor3.csv")
    rec = read_recording(sensor_files=files, axes={"portal": "x", "right": "x"})
    est = analyze_whole(rec, AnalyzerConfig(sensors=("portal", "right"))).estimates["right"]
    assert 3.5 * 0.97 <= est.f0_hz <= 3.75 * 1.03  # README: first mode 3.5-3.75 Hz


@needs_shake
def test_the_door_axis_left_at_y_names_the_moving_axis(capsys):
    d = SHAKE / "stiff-1-story"
    assert main(["analyze", "--sensor", f"portal={d / 'elcentro1_table.csv'}",
                 "--sensor", f"left={d / 'elcentro1_top.csv'}"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "axis x moves" in out and "--axes left=x" in out


def test_analyze_prints_a_glitch_once_and_counts_it_in_the_json(tmp_path, capsys,
                                                                 bundled_sample):
    rows = bundled_sample.csv.read_text().splitlines()
    cells = rows[1001].split(",")
    cells[5] = "nan"  # left_y
    rows[1001] = ",".join(cells)
    (tmp_path / "nan.csv").write_text("\n".join(rows) + "\n")
    assert main(["analyze", str(tmp_path / "nan.csv"), "--json", str(tmp_path / "a.json")]) == 0
    err = capsys.readouterr().err
    assert err.count("left: bad samples bridged like dropped ones: 1 NaN or inf") == 1
    assert json.loads((tmp_path / "a.json").read_text())["glitches"] == {"left": {"NaN or inf": 1}}


@needs_shake
@pytest.mark.parametrize("trial", ONE_STORY)
def test_gap_diagnose_runs_on_every_1_story_trial_from_the_analyzers_estimate(trial):
    from busdoor_ros.core.gap import Settings, diagnose

    files = _shake("stiff-1-story", portal=f"{trial}_table.csv", left=f"{trial}_top.csv")
    rec = read_recording(sensor_files=files, axes={"portal": "x", "left": "x"})
    est = analyze_whole(rec, AnalyzerConfig(sensors=("portal", "left"))).estimates["left"]
    diag = diagnose(rec, settings=Settings(combos=False, discovery=False))
    base = diag.base.baseline_json()["left"]
    assert est.f0_hz_ci95[0] <= base["f0_hz"] <= est.f0_hz_ci95[1]
    assert est.zeta_ci95[0] <= base["zeta"] <= est.zeta_ci95[1]
    start = diag.analyzer_start["left"]  # separately clocked: the delay inside its interval
    assert start["sensor_delay_taken_out"]
    assert est.delay_s_ci95[0] <= start["sensor_delay_s"] <= est.delay_s_ci95[1]
    assert diag.gap_before < 1.0  # better than predicting zero
    assert diag.settings.n_blocks <= 8 and diag.to_json()["n_blocks"] == diag.settings.n_blocks


@needs_shake
def test_gap_diagnose_runs_on_a_15_s_record_with_fewer_blocks():
    from busdoor_ros.core.gap import Settings, diagnose

    files = _shake("stiff-1-story", portal="elcentro1_table.csv", left="elcentro1_top.csv")
    rec = read_recording(sensor_files=files, axes={"portal": "x", "left": "x"})
    short = rec.select(rec.time_s[0] + 2.0, rec.time_s[0] + 17.5)  # 15.5 s of the shaking
    diag = diagnose(short, settings=Settings(combos=False, discovery=False))
    assert diag.settings.n_blocks == 4 and "4 blocks instead of 8" in diag.blocks_note


@needs_shake
def test_gap_diagnose_on_the_3_story_starts_the_top_floor_from_the_analyzer():
    from busdoor_ros.core.gap import Settings, diagnose

    files = _shake("flexible-3-story", portal="sine15_table.csv", right="sine15_floor3.csv")
    rec = read_recording(sensor_files=files, axes={"portal": "x", "right": "x"})
    diag = diagnose(rec, settings=Settings(combos=False, discovery=False))
    start, base = diag.analyzer_start["right"], diag.base.baseline_json()["right"]
    assert start["f0_hz_ci95"][0] <= base["f0_hz"] <= start["f0_hz_ci95"][1]
    assert 3.5 * 0.97 <= base["f0_hz"] <= 3.75 * 1.03 and diag.gap_before < 1.0


def _per_sensor_folder(folder: Path, rec: Recording, names: dict[str, str],
                       offset_s: float = 0.0) -> None:
    """rec's sensors as one CSV each, named names[sensor], each sampling at its own instants
    (offset_s apart from one sensor to the next)."""
    folder.mkdir(parents=True)
    for i, (sensor, name) in enumerate(names.items()):
        one = Recording(rec.time_s + offset_s * i, {sensor: rec.accel[sensor]}, rec.units)
        write_csv(one, folder / name)


def test_a_folder_of_sensor_files_reads_as_the_sensor_options_do(tmp_path):
    """A folder holding portal.csv and left.csv is the recording --sensor would give, and its
    other files are named as ignored; names of another logger map with --sensor (FILE inside
    the folder), so one map serves a fleet of such folders."""
    rec = _sine_rec(np.arange(3000) / 256.0)
    _per_sensor_folder(tmp_path / "a", rec, {"portal": "portal.csv", "left": "left.csv"})
    (tmp_path / "a" / "notes.txt").write_text("door 3, after the latch repair\n")
    (tmp_path / "a" / "left.txt").write_text("an older copy\n")  # left.csv comes first
    by_name = read_recording(tmp_path / "a")
    by_option = read_recording(sensor_files={s: str(tmp_path / "a" / f"{s}.csv")
                                             for s in ("portal", "left")})  # fmt: skip
    for s in ("portal", "left"):
        assert np.array_equal(by_name.accel[s], by_option.accel[s])
        assert np.allclose(by_name.accel[s], rec.accel[s], rtol=0, atol=1e-9)  # as written
    assert by_name.ignored_files["left.txt"] == "sensor left is read from left.csv"
    assert sorted(by_name.ignored_files) == ["left.txt", "notes.txt"]
    _per_sensor_folder(tmp_path / "b", rec, {"portal": "table.csv", "left": "top.csv"})
    mapped = read_recording(tmp_path / "b", sensor_files={"portal": "table.csv",
                                                          "left": "top.csv"})  # fmt: skip
    assert np.array_equal(mapped.accel["left"], by_name.accel["left"])
    with pytest.raises(RecordingError, match="no sensor files"):
        read_recording(tmp_path / "b")


def test_a_fleet_of_sensor_folders_is_analysed_with_one_map(tmp_path):
    sim = simulate(Scenario(duration_s=60.0), seed=4)
    rec = sim.recording
    names = {"portal": "table.csv", "left": "door_l.csv", "right": "door_r.csv"}
    _per_sensor_folder(tmp_path / "bus1" / "2026-03-02T07-45-00", rec, names, offset_s=1.3e-3)
    entries, skipped = scan_fleet(tmp_path)
    assert [(e.path.name, e.kind) for e in entries] == [("2026-03-02T07-45-00", "sensors")]
    result = analyze_entry(entries[0], TaskOptions(sensor_files=names))
    assert result.error is None, result.error
    for row in result.rows:
        leaf = sim.truth.leaves[row["door"]]
        truth = np.sqrt(leaf.k_n_per_m / leaf.m_kg) / (2 * np.pi)
        assert abs(row["f0_hz"] / truth - 1) < 0.01, (row["door"], row["f0_hz"], truth)
    assert {r["door"] for r in result.rows} == {"left", "right"}
