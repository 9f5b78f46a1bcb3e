"""The Recording type and the thesis' CSV layout: accepted variants, exact round trips, and errors
that name the file, row and column."""

import numpy as np
import pytest

from busdoor_ros.core.errors import RecordingError
from busdoor_ros.core.recording import (
    AXES,
    G_MS2,
    SENSORS,
    Recording,
    g_to_ms2,
    ms2_to_g,
    read_csv,
    stamps_ns,
    time_s_from_ns,
    write_csv,
)

FS_HZ = 256.0


def thesis_rows(n=64, seed=0):
    """Rows like Ventura's: time, then portal/left/right x,y,z in g with 6 decimals."""
    rng = np.random.default_rng(seed)
    time_s = np.arange(n) / FS_HZ
    accel = np.round(0.02 * rng.standard_normal((n, 9)), 6)
    accel[:, 2::3] += 1.0  # gravity on every z axis
    return time_s, accel


def write_rows(path, time_s, accel, header=None):
    lines = [header] if header else []
    table = np.column_stack([time_s, accel]).tolist()
    lines += [",".join(map(repr, row)) for row in table]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def thesis_csv(tmp_path):
    time_s, accel = thesis_rows()
    return write_rows(tmp_path / "thesis.csv", time_s, accel), time_s, accel


def test_headerless_thesis_layout_is_g_by_definition(thesis_csv):
    path, time_s, accel = thesis_csv
    rec = read_csv(path)
    assert rec.sensors == SENSORS and rec.units == "g"
    np.testing.assert_array_equal(rec.time_s, time_s)
    np.testing.assert_array_equal(rec.accel["left"], accel[:, 3:6])
    np.testing.assert_array_equal(rec.axis_ms2("right", "y"), accel[:, 7] * G_MS2)
    assert rec.fs_hz == pytest.approx(FS_HZ)


def test_header_in_any_order_with_a_subset_of_sensors(tmp_path):
    time_s, accel = thesis_rows()
    # right z, y, x then time, then left x, y, z: a reordered subset without the portal
    cols = [8, 7, 6, None, 3, 4, 5]
    header = "right_z [m/s^2],right_y [m/s^2],right_x [m/s^2],time,left_x,left_y,left_z"
    table = np.column_stack([time_s if c is None else accel[:, c] * G_MS2 for c in cols])
    lines = [header] + [",".join(map(repr, row)) for row in table.tolist()]
    path = tmp_path / "subset.csv"
    path.write_text("\n".join(lines) + "\n")
    rec = read_csv(path)
    assert set(rec.sensors) == {"left", "right"} and rec.units == "m/s^2"
    np.testing.assert_array_equal(rec.accel["right"], accel[:, 6:9] * G_MS2)
    np.testing.assert_array_equal(rec.time_s, time_s)


def test_units_must_be_explicit_with_a_header(tmp_path):
    time_s, accel = thesis_rows()
    header = "time," + ",".join(f"{s}_{a}" for s in SENSORS for a in AXES)
    path = write_rows(tmp_path / "nounits.csv", time_s, accel, header)
    with pytest.raises(RecordingError, match=r"row 1: the header gives no unit"):
        read_csv(path)
    assert read_csv(path, units="g").units == "g"


def test_option_contradicting_the_header_is_refused(tmp_path):
    time_s, accel = thesis_rows()
    header = "time," + ",".join(f"{s}_{a} [g]" for s in SENSORS for a in AXES)
    path = write_rows(tmp_path / "g.csv", time_s, accel, header)
    with pytest.raises(RecordingError, match=r"header says units 'g' but 'm/s\^2'"):
        read_csv(path, units="m/s^2")


def test_write_read_and_unit_conversion_round_trips_are_exact(thesis_csv, tmp_path):
    path, _, _ = thesis_csv
    rec = read_csv(path)
    write_csv(rec, tmp_path / "again.csv", units="m/s^2")
    back = read_csv(tmp_path / "again.csv").in_units("g")
    np.testing.assert_array_equal(back.time_s, rec.time_s)
    for sensor in SENSORS:
        np.testing.assert_array_equal(back.accel[sensor], rec.accel[sensor])


def test_ms2_to_g_inverts_the_forward_conversion_bit_for_bit():
    values_g = np.round(np.random.default_rng(3).standard_normal(20000), 6)
    np.testing.assert_array_equal(ms2_to_g(g_to_ms2(values_g)), values_g)
    # any float's m/s^2 image maps back onto itself, whatever its digits
    values_ms2 = g_to_ms2(np.random.default_rng(4).standard_normal(20000))
    np.testing.assert_array_equal(g_to_ms2(ms2_to_g(values_ms2)), values_ms2)


def test_every_path_converts_g_with_standard_gravity(tmp_path):
    """1 g = 9.80665 m/s^2 (CGPM 1901) wherever a g value becomes m/s^2: Recording, CSV read,
    the serial line parser and a bag written from g; a path using 9.81 fails here."""
    from busdoor_ros.core.bags import read_bag, write_bag
    from busdoor_ros.core.serial_lines import LineParser

    values_g = np.array([[0.5, -1.0, 1.0]] * 4)
    standard = values_g * 9.80665
    rec = Recording(np.arange(4) / 256.0, {"left": values_g}, "g")
    np.testing.assert_array_equal(rec.accel_ms2("left"), standard)
    np.testing.assert_array_equal(rec.in_units("m/s^2").accel["left"], standard)
    write_csv(rec, tmp_path / "g.csv")
    np.testing.assert_array_equal(read_csv(tmp_path / "g.csv").accel_ms2("left"), standard)
    sample = LineParser(("left",), "s", "g").parse(b"0.0,0.5,-1.0,1.0")
    np.testing.assert_array_equal(sample.accel_ms2[0], standard[0])
    write_bag(rec, tmp_path / "bag")
    np.testing.assert_array_equal(read_bag(tmp_path / "bag").accel["left"], standard)


def test_stamps_round_trip_exactly_for_nanosecond_times():
    time_s = np.array([0.0, 0.00390625, 1.2345678, 52.836, 1234.000000001])
    np.testing.assert_array_equal(time_s_from_ns(stamps_ns(time_s)), time_s)


def set_cell(rows, row, col, value):
    cells = rows[row].split(",")
    cells[col] = value
    return rows[:row] + [",".join(cells)] + rows[row + 1 :]


@pytest.mark.parametrize(
    ("edit", "pattern"),
    [
        (lambda rows: [], r"empty file"),
        (lambda rows: rows[:5] + [rows[5].rsplit(",", 1)[0]] + rows[6:],
         r"row 6: missing columns: 9 cells, expected 10"),
        (lambda rows: rows[:5] + [rows[5] + ",0.1"] + rows[6:],
         r"row 6: extra columns: 11 cells, expected 10"),
        (lambda rows: set_cell(rows, 7, 8, "1.2.3"), r"row 8, column 9 \(right_y\): not a number"),
        (lambda rows: set_cell(rows, 3, 0, "nan"), r"row 4, column 1 \(time\): nan is not"),
        (lambda rows: set_cell(rows, 3, 0, "inf"), r"row 4, column 1 \(time\): inf is not"),
    ],
)
def test_bad_rows_name_file_row_and_column(thesis_csv, edit, pattern):
    path, _, _ = thesis_csv
    rows = path.read_text().splitlines()
    path.write_text("\n".join(edit(rows)) + "\n")
    with pytest.raises(RecordingError, match=pattern) as info:
        read_csv(path)
    assert str(path) in str(info.value)


def test_headerless_file_with_wrong_width_points_to_the_header(tmp_path):
    time_s, accel = thesis_rows()
    path = write_rows(tmp_path / "seven.csv", time_s, accel[:, :6])
    with pytest.raises(RecordingError, match=r"missing columns: found 7, the thesis layout has 10"):
        read_csv(path)


def test_time_must_increase_strictly(thesis_csv):
    path, time_s, accel = thesis_csv
    backward = time_s.copy()
    backward[10] = backward[8]
    write_rows(path, backward, accel)
    with pytest.raises(RecordingError, match=r"line 11\), column time: time not strictly"):
        read_csv(path)
    duplicated = time_s.copy()
    duplicated[10] = duplicated[9]
    write_rows(path, duplicated, accel)
    with pytest.raises(RecordingError, match=r"line 11\), column time: duplicated stamp"):
        read_csv(path)


def test_a_late_stamp_is_kept_and_its_jitter_reported_not_refused(thesis_csv):
    # arrival stamps jitter; a bag with them is accepted, so the same stamps in a CSV are too
    path, time_s, accel = thesis_csv
    jittered = time_s.copy()
    jittered[20] += 0.3 / FS_HZ  # a 30 % late sample
    write_rows(path, jittered, accel)
    rec = read_csv(path)
    assert rec.n_samples == len(time_s)
    assert rec.fs_hz == pytest.approx(FS_HZ, rel=1e-3)  # the line through the stamps
    assert rec.alignment["portal"]["jitter_rel"] == pytest.approx(0.3, abs=0.02)


def test_a_nan_or_inf_sample_is_bridged_and_counted_per_sensor(thesis_csv):
    path, time_s, accel = thesis_csv
    rows = path.read_text().splitlines()
    rows = set_cell(rows, 3, 4, "nan")  # left_x
    rows = set_cell(rows, 7, 2, "inf")  # portal_y
    path.write_text("\n".join(rows) + "\n")
    rec = read_csv(path)
    assert rec.n_samples == len(time_s)  # nothing dropped: the cubic bridged both
    assert rec.glitches == {"left": {"NaN or inf": 1}, "portal": {"NaN or inf": 1}}
    assert np.isfinite(rec.accel["left"]).all() and np.isfinite(rec.accel["portal"]).all()


def test_gravity_in_the_wrong_unit_is_caught(thesis_csv):
    path, time_s, accel = thesis_csv
    write_rows(path, time_s, accel * G_MS2)  # m/s^2 values in a file read as g
    with pytest.raises(RecordingError, match=r"column 4 \(portal_z\): \|mean\| = 9.8.* looks like"):
        read_csv(path)
    assert read_csv(path, units="m/s^2").units == "m/s^2"


def test_lenient_mode_counts_every_skipped_row(thesis_csv):
    path, time_s, accel = thesis_csv
    rows = path.read_text().splitlines()
    rows = set_cell(rows, 3, 4, "x")  # non-numeric
    rows[5] = rows[5] + ",1"  # extra column
    rows = set_cell(rows, 9, 2, "nan")  # not finite
    rows.insert(12, rows[11])  # duplicated stamp
    path.write_text("\n".join(rows) + "\n")
    rec = read_csv(path, lenient=True)
    assert rec.skipped_rows == {
        "non-numeric": 1,
        "extra columns": 1,
        "duplicated stamp": 1,
        "samples missing in 2 short gap(s) (kept)": 2,  # the gaps the two bad rows left
    }
    assert rec.glitches == {"portal": {"NaN or inf": 1}}  # a sample's glitch, bridged
    assert rec.n_samples == len(time_s) - 2


def test_recording_rejects_misshapen_channels():
    with pytest.raises(RecordingError, match=r"sensor 'left' has shape \(4, 2\)"):
        Recording(np.arange(4.0), {"left": np.zeros((4, 2))})
