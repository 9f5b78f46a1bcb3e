"""Issue 12, the hostile pass: silently wrong numbers, destroyed inputs, tracebacks on bad input.

Every case is a contract: refused with one line naming what is wrong (exit 2), or handled with
numbers that match the simulator's truth. The inputs are the bundled sample (truth in
bags/sample_truth.json) with one fault put in.
"""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from busdoor_ros.cli import main
from busdoor_ros.core.bags import read_recording, write_bag
from busdoor_ros.core.errors import BagError, RecordingError
from busdoor_ros.core.gap import Settings, diagnose
from busdoor_ros.core.modal import AnalyzerConfig, analyze_whole
from busdoor_ros.core.recording import G_MS2, Recording, write_csv

TRUTH_F0_HZ = {"left": 10.131210815971695, "right": 10.757883649949326}  # sample_truth.json


@pytest.fixture(scope="module")
def sample(bundled_sample) -> Recording:
    return read_recording(bundled_sample.csv)


def _copy(rec: Recording, **accel) -> Recording:
    out = {s: v.copy() for s, v in rec.accel.items()}
    out.update(accel)
    return Recording(rec.time_s.copy(), out, rec.units, rec.source)


def _one_line_error(capsys, argv, *needles) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, err
    return err


# ------------------------------------------------------------ bags: gaps, values, stamps


def test_a_bag_with_10_s_missing_is_refused_at_the_gap_or_cut_to_its_longest_stretch(
    sample, tmp_path
):
    keep = (sample.time_s < 20.0) | (sample.time_s >= 30.0)
    holed = Recording(sample.time_s[keep], {s: v[keep] for s, v in sample.accel.items()}, "g")
    write_bag(holed, tmp_path / "holed")
    with pytest.raises(BagError, match=r"gap.*10\.00\d* s.*t = 19\.99"):
        read_recording(tmp_path / "holed")
    lenient = read_recording(tmp_path / "holed", lenient=True)
    assert lenient.time_s[0] >= 30.0 - 1e-9  # 30-52.8 s is the longer stretch
    assert sum(lenient.skipped_rows.values()) == int(np.count_nonzero(sample.time_s < 20.0))


def test_bag2csv_takes_the_lenient_option_the_gap_error_suggests(sample, tmp_path, capsys):
    keep = (sample.time_s < 20.0) | (sample.time_s >= 30.0)
    holed = Recording(sample.time_s[keep], {s: v[keep] for s, v in sample.accel.items()}, "g")
    write_bag(holed, tmp_path / "holed")
    _one_line_error(capsys, ["bag2csv", str(tmp_path / "holed"), str(tmp_path / "x.csv")],
                    "gap", "--lenient")
    assert main(["bag2csv", str(tmp_path / "holed"), str(tmp_path / "out.csv"), "--lenient"]) == 0
    err = capsys.readouterr().err
    assert "outside the longest stretch" in err  # what was dropped is reported
    back = read_recording(tmp_path / "out.csv")
    assert back.n_samples == int(np.count_nonzero(sample.time_s >= 30.0))


@pytest.mark.parametrize(("value", "reason"), [(float("nan"), "NaN or inf"),
                                               (1e308, "absurd value"),
                                               (-float("inf"), "NaN or inf")])
def test_a_non_physical_value_in_a_bag_is_bridged_like_a_dropped_sample(
    sample, tmp_path, value, reason
):
    right = sample.accel["right"].copy()
    right[777, 1] = value / G_MS2 if np.isfinite(value) else value
    write_bag(_copy(sample, right=right), tmp_path / "bad")
    with np.errstate(all="raise"):  # no numpy warning on the way
        rec = read_recording(tmp_path / "bad")
    assert rec.glitches == {"right": {reason: 1}}
    assert rec.n_samples == sample.n_samples and "right" in rec.sensors
    # the cubic over the hole: the door's 10 Hz at 256 Hz is smooth on that scale
    true_ms2 = sample.accel["right"][777, 1] * G_MS2
    step_ms2 = np.max(np.abs(np.diff(sample.accel["right"][:, 1]))) * G_MS2
    assert abs(rec.accel["right"][777, 1] - true_ms2) < 0.1 * step_ms2


def test_a_bag_with_microseconds_written_as_nanoseconds_is_refused(sample, tmp_path):
    # stamps 1000 x too small: what a driver writing us into the ns field leaves
    squeezed = Recording(sample.time_s / 1000.0 + 1.0, sample.accel, sample.units)
    write_bag(squeezed, tmp_path / "us")
    with pytest.raises(BagError, match=r"wrong unit.*microseconds"):
        read_recording(tmp_path / "us")


def test_a_bag_folder_without_permission_is_one_line(tmp_path, capsys, monkeypatch,
                                                     bundled_sample):  # fmt: skip
    import rosbags.highlevel

    def denied(self, paths, *args, **kwargs):  # as an unprivileged user sees a 0700 folder
        raise PermissionError(13, "Permission denied", str(paths[0]))

    monkeypatch.setattr(rosbags.highlevel.AnyReader, "__init__", denied)
    _one_line_error(capsys, ["analyze", str(bundled_sample.bag)], "permission denied")


# ------------------------------------------------------------ sensors: dead, stuck, spiking


def test_gap_diagnosis_leaves_a_dead_door_out_and_names_it(sample):
    dead = np.full_like(sample.accel["right"], 0.01)
    # the sensor check comes before any fit: the single effects suffice to show the rest runs
    diag = diagnose(_copy(sample, right=dead), settings=Settings(combos=False, discovery=False))
    assert "right" in diag.excluded and "dead" in diag.excluded["right"]
    assert diag.signals.data.doors == ("left",)
    assert all(np.isfinite(v) and v < 10 for v in diag.axes.values())  # not 1.4e302
    back = pickle.loads(pickle.dumps(diag))  # as gap_node's worker sends it: no plot arrays
    assert back.signals is None and json.dumps(back.to_json()) == json.dumps(diag.to_json())


@pytest.mark.parametrize("broken", ["portal", "both doors"])
def test_gap_diagnosis_refuses_a_dead_portal_or_no_usable_door(sample, broken):
    flat = np.full_like(sample.accel["left"], 0.02)
    bad = {"portal": flat} if broken == "portal" else {"left": flat, "right": flat}
    with pytest.raises(RecordingError, match="portal is dead" if broken == "portal"
                       else "no usable door sensor"):  # fmt: skip
        diagnose(_copy(sample, **bad))


def test_a_stuck_and_a_spiking_sensor_are_named(sample):
    from busdoor_ros.core.quality import sensor_problems

    stuck = np.repeat(sample.accel["left"][::4], 4, axis=0)[: sample.n_samples]
    spiky = sample.accel["right"].copy()
    spiky[[1000, 5000, 9000], 1] = 500.0
    problems = sensor_problems(_copy(sample, left=stuck, right=spiky))
    assert problems["left"].startswith("stuck") and problems["right"].startswith("spiking: 3")
    assert "portal" not in problems and sensor_problems(sample) == {}


@pytest.mark.parametrize(("amplitude_quanta", "problem"), [(6.0, ""), (2.5, "unresolved")])
def test_a_coarse_word_read_fast_repeats_samples_without_being_stuck(amplitude_quanta, problem):
    """A 2 Hz swing through a word of quantum q read at 500 Hz moves under 0.2 q per sample: most
    samples repeat the last one, yet the value moves on by one quantum each time, and rounding
    is noise while the swing spans several quanta (std 4.2 q: accepted); at std 1.8 q the word
    cannot resolve the motion (named so). The held reading above jumps when it moves."""
    from busdoor_ros.core.quality import sensor_problems

    q, t = 0.0383, np.arange(30_000) / 500.0  # 12 bits at +-8 g
    y = np.round(amplitude_quanta * np.sin(2 * np.pi * 2.0 * t + 0.3)) * q
    axes = np.column_stack([y, y, y])
    rec = Recording(t, {"portal": axes, "left": axes}, "m/s^2")
    assert np.mean(y[1:] == y[:-1]) > 0.8
    problems = sensor_problems(rec, ("y",))
    assert (problems.get("left", "").split(":")[0]) == problem


def test_three_500_g_spikes_do_not_hide_the_excitation_or_the_eigenfrequency(sample):
    left, portal = sample.accel["left"].copy(), sample.accel["portal"].copy()
    for k in (1000, 5000, 9000):
        left[k, 1] = 500.0
        portal[k + 7, 1] = -500.0
    whole = analyze_whole(_copy(sample, left=left, portal=portal), AnalyzerConfig())
    assert whole.counters["left"].spikes == 3 and whole.counters["portal"].spikes == 3
    for door, est in whole.estimates.items():
        assert est.quality == "good", est.reason
        assert abs(est.f0_hz - TRUTH_F0_HZ[door]) < 0.005 * TRUTH_F0_HZ[door]
        assert 1.2 < est.excitation_hz < 2.2  # the road's bounce near 1.7 Hz


def test_gap_diagnose_with_the_portal_and_one_door(sample, tmp_path, capsys):
    two = Recording(sample.time_s, {s: sample.accel[s] for s in ("portal", "left")}, "g")
    write_csv(two, tmp_path / "two.csv")
    assert main(["gap", "diagnose", str(tmp_path / "two.csv"), "--json",
                 str(tmp_path / "two.json"), "--no-combos", "--no-discovery"]) == 0  # fmt: skip
    out = json.loads((tmp_path / "two.json").read_text())
    coupled = next(c for c in out["ranking"] if c["effect"] == "coupled_leaf")
    assert coupled["feasible"] is False  # needs two leaves: not a candidate
    assert out["effect"] != "coupled_leaf"


# ------------------------------------------------------------ options and outputs


def test_reference_that_is_not_a_sensor_is_refused(bundled_sample, capsys):
    _one_line_error(capsys, ["analyze", str(bundled_sample.csv), "--reference", "nosuch"],
                    "--reference nosuch", "'portal', 'left', 'right'")  # fmt: skip


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["analyze", "{csv}", "--window", "inf"], "--window"),
        (["analyze", "{csv}", "--window", "30", "--hop", "1e-6"], "--hop"),
        (["analyze", "{csv}", "--window", "30", "--hop", "1e-4"], "--hop"),
        (["analyze", "{csv}", "--jobs", "-1"], "--jobs"),
        (["simulate", "--duration", "inf", "--csv", "{tmp}/x.csv"], "--duration"),
        (["simulate", "--seed", "-1", "--csv", "{tmp}/x.csv"], "--seed"),
        (["model", "simulate", "--duration", "nan", "--csv", "{tmp}/x.csv"], "--duration"),
        (["demo", "--rate-factor", "-1"], "--rate-factor"),
        (["analyze", "{csv}", "--json", "{tmp}/no/such/folder/out.json"], "does not exist"),
        (["bag2csv", "{bag}", "{tmp}/missing/out.csv"], "does not exist"),
    ],
)  # fmt: skip
def test_bad_options_are_one_line_and_exit_2(bundled_sample, tmp_path, capsys, argv, needle):
    fill = {"csv": str(bundled_sample.csv), "bag": str(bundled_sample.bag), "tmp": str(tmp_path)}
    _one_line_error(capsys, [a.format(**fill) for a in argv], needle)


def test_no_output_may_be_an_input(bundled_sample, tmp_path, capsys):
    csv = tmp_path / "in.csv"
    csv.write_bytes(bundled_sample.csv.read_bytes())
    bag = tmp_path / "in_mcap"
    write_bag(read_recording(csv), bag)
    (mcap,) = bag.glob("*.mcap")
    before = {p: p.read_bytes() for p in (csv, mcap)}
    cases = [
        ["analyze", str(csv), "--json", str(csv)],
        ["gap", "diagnose", str(csv), "--json", str(csv)],
        ["gap", "diagnose", str(bag), "--json", str(tmp_path / "g.json"), "--report", str(bag)],
        ["bag2csv", str(mcap), str(mcap)],
        ["bag2csv", str(bag), str(bag / "metadata.yaml")],
        ["csv2bag", str(csv), str(csv)],
        ["model", "simulate", "--forcing", "base", "--base", str(csv), "--csv", str(csv)],
    ]
    for argv in cases:
        _one_line_error(capsys, argv, "input")
    assert before == {p: p.read_bytes() for p in before}


def test_outputs_are_written_atomically(sample, tmp_path, monkeypatch):
    import busdoor_ros.core.bags as bags

    target = tmp_path / "out.csv"
    target.write_text("old\n")
    calls = {"n": 0}
    real_repr = repr

    def failing_repr(x):  # the disk fills (or the process dies) half-way through the rows
        calls["n"] += 1
        if calls["n"] > 5000:
            raise OSError(28, "No space left on device")
        return real_repr(x)

    import builtins

    monkeypatch.setattr(builtins, "repr", failing_repr)
    with pytest.raises(OSError):
        write_csv(sample, target)
    monkeypatch.undo()
    assert target.read_text() == "old\n"  # the old file, not half a new one
    assert [p.name for p in tmp_path.iterdir()] == ["out.csv"]  # no temp left behind

    real = bags._imu_serializer

    def dying_serializer(store, frame):
        serialize, count = real(store, frame), [0]

        def wrapped(stamp, accel):
            count[0] += 1
            if count[0] > 2000:
                raise OSError(28, "No space left on device")
            return serialize(stamp, accel)

        return wrapped

    monkeypatch.setattr(bags, "_imu_serializer", dying_serializer)
    with pytest.raises(OSError):
        write_bag(sample, tmp_path / "bag")
    assert [p.name for p in tmp_path.iterdir()] == ["out.csv"]  # no half bag, no temp


def test_a_worker_failing_in_a_folder_run_is_one_named_row(tmp_path, capsys, monkeypatch):
    import busdoor_ros.cli.analyze as analyze
    from busdoor_ros.core.sim import Scenario, simulate

    fleet = tmp_path / "fleet"
    fleet.mkdir()
    for seed in (1, 2):
        write_csv(simulate(Scenario(duration_s=25.0), seed=seed).recording,
                  fleet / f"drive{seed}.csv")  # fmt: skip
    real = analyze.analyze_whole

    def crash_on_drive2(rec, cfg):  # a bug inside the worker, not a BusdoorError
        if "drive2" in rec.source:
            raise ZeroDivisionError("float division by zero")
        return real(rec, cfg)

    monkeypatch.setattr(analyze, "analyze_whole", crash_on_drive2)  # forked workers inherit it
    out_json = tmp_path / "fleet.json"
    assert main(["analyze", str(fleet), "--jobs", "2", "--json", str(out_json)]) == 1
    printed = capsys.readouterr().out
    rows = [line for line in printed.splitlines() if "drive2.csv" in line]
    assert len(rows) == 1 and "failed: ZeroDivisionError" in rows[0]
    out = json.loads(out_json.read_text())
    assert list(out["failed"]) == [str(fleet / "drive2.csv")]
    assert list(out["recordings"]) == [str(fleet / "drive1.csv")]
