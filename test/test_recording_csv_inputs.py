"""CSV inputs a new user brings (issue 12): a byte that is not UTF-8, a BOM, quoted cells,
trailing commas, epoch and millisecond stamps, a glitched stamp under --lenient, a 2-row file;
and the C fast path giving exactly the row-by-row parser's numbers (issue 14)."""

import numpy as np
import pytest

from busdoor_ros.cli import main
from busdoor_ros.core import recording
from busdoor_ros.core.errors import RecordingError
from busdoor_ros.core.recording import read_csv, write_csv
from busdoor_ros.core.sim import Scenario, simulate

FS_HZ = 256.0
HEADER = "time [s]," + ",".join(f"{s}_{a} [g]" for s in ("portal", "left", "right") for a in "xyz")


def table(n=600, seed=0):
    rng = np.random.default_rng(seed)
    accel = np.round(0.02 * rng.standard_normal((n, 9)), 6)
    accel[:, 2::3] += 1.0  # gravity on z, in g
    return np.arange(n) / FS_HZ, accel


def lines_of(time_s, accel, fmt=repr):
    return [",".join(fmt(v) for v in row) for row in np.column_stack([time_s, accel]).tolist()]


def test_fast_path_equals_row_by_row_parser_bit_for_bit(tmp_path, monkeypatch):
    rec = simulate(Scenario(duration_s=5.0), seed=4).recording
    path = tmp_path / "sim.csv"
    write_csv(rec, path)
    fast = read_csv(path)
    monkeypatch.setattr(recording, "_fast_table", lambda *args: None)  # force the slow parser
    slow = read_csv(path)
    assert np.array_equal(fast.time_s, slow.time_s)
    for sensor in rec.sensors:
        assert np.array_equal(fast.accel[sensor], slow.accel[sensor])
        assert np.array_equal(fast.accel[sensor], rec.accel[sensor])  # and the values written


def test_non_utf8_byte_names_file_and_row(tmp_path):
    time_s, accel = table()
    rows = [HEADER] + lines_of(time_s, accel)
    data = ("\n".join(rows) + "\n").encode()
    cut = data.index(b"\n", data.index(rows[5].encode()))  # end of file row 6
    path = tmp_path / "latin1.csv"
    path.write_bytes(data[:cut] + b"\xe9" + data[cut:])
    with pytest.raises(RecordingError, match=r"latin1.csv: row 6: byte 0xe9 .* is not UTF-8"):
        read_csv(path)


def test_non_utf8_file_is_one_line_in_the_cli(tmp_path, capsys):
    path = tmp_path / "binary.csv"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    assert main(["analyze", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "binary.csv: row 1" in err and "not UTF-8" in err


def test_bom_quotes_and_trailing_commas_are_accepted(tmp_path):
    time_s, accel = table()
    quoted_header = ",".join(f'"{c}"' for c in HEADER.split(","))
    rows = [quoted_header + ","] + [f'"{line.replace(",", chr(34) + "," + chr(34))}",'
                                    for line in lines_of(time_s, accel)]
    path = tmp_path / "excel.csv"
    path.write_bytes(b"\xef\xbb\xbf" + ("\r\n".join(rows) + "\r\n").encode())
    rec = read_csv(path)
    assert np.array_equal(rec.time_s, time_s)
    assert np.array_equal(rec.accel["left"], accel[:, 3:6])


def test_an_empty_cell_before_the_end_is_still_named(tmp_path):
    time_s, accel = table()
    rows = [HEADER] + lines_of(time_s, accel)
    cells = rows[8].split(",")
    cells[4] = ""
    rows[8] = ",".join(cells)
    path = tmp_path / "hole.csv"
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(RecordingError, match=r"row 9, column 5 \(left_x\): not a number: ''"):
        read_csv(path)


def test_time_in_ms_is_converted_and_an_unknown_time_unit_refused(tmp_path):
    time_s, accel = table()
    header_ms = HEADER.replace("time [s]", "time [ms]")
    path = tmp_path / "ms.csv"
    path.write_text("\n".join([header_ms] + lines_of(time_s * 1000.0, accel)) + "\n")
    rec = read_csv(path)
    assert rec.fs_hz == pytest.approx(FS_HZ, rel=1e-12)
    assert rec.duration_s == pytest.approx((len(time_s) - 1) / FS_HZ, rel=1e-12)
    path.write_text("\n".join([HEADER.replace("time [s]", "time [banana]")]
                              + lines_of(time_s, accel)) + "\n")
    with pytest.raises(RecordingError, match=r"column 1 \('time \[banana\]'\): unknown time unit"):
        read_csv(path)


def test_epoch_ms_stamps_read_as_seconds_are_refused_with_the_fix(tmp_path):
    time_s, accel = table()
    epoch_ms = 1.7726e12 + time_s * 1000.0  # 2026 in epoch milliseconds
    path = tmp_path / "epoch.csv"
    path.write_text("\n".join([HEADER] + lines_of(epoch_ms, accel)) + "\n")
    with pytest.raises(RecordingError, match=r"column 1 \(time\).*look like epoch ms.*time \[ms\]"):
        read_csv(path)
    path.write_text("\n".join([HEADER.replace("[s]", "[ms]")] + lines_of(epoch_ms, accel)) + "\n")
    rec = read_csv(path)
    assert rec.time_s[0] == pytest.approx(1.7726e9)
    assert rec.fs_hz == pytest.approx(FS_HZ, rel=1e-6)


def test_lenient_drops_a_glitched_stamp_not_the_rows_after_it(tmp_path):
    time_s, accel = table(n=13526)
    glitched = time_s.copy()
    glitched[2000] = 99999.0
    path = tmp_path / "glitch.csv"
    path.write_text("\n".join([HEADER] + lines_of(glitched, accel)) + "\n")
    rec = read_csv(path, lenient=True)
    assert rec.n_samples == 13525
    assert rec.skipped_rows["time jumping forward (glitch)"] == 1
    assert 99999.0 not in rec.time_s
    assert np.array_equal(rec.time_s, np.delete(time_s, 2000))


def test_lenient_keeps_the_longer_run_when_the_clock_jumps_back(tmp_path):
    time_s, accel = table(n=1000)
    stepped = time_s.copy()
    stepped[900:] -= 1.0  # the last 100 stamps go back by a second (256 rows' worth)
    path = tmp_path / "back.csv"
    path.write_text("\n".join([HEADER] + lines_of(stepped, accel)) + "\n")
    rec = read_csv(path, lenient=True)
    assert rec.n_samples == 900  # the 100 late rows go, not the 900 before them
    assert rec.skipped_rows["time going backward"] == 100


def test_two_row_csv_is_one_line_error_in_analyze(tmp_path, capsys):
    time_s, accel = table(n=2)
    path = tmp_path / "two.csv"
    path.write_text("\n".join([HEADER] + lines_of(time_s, accel)) + "\n")
    assert read_csv(path).n_samples == 2  # a valid recording ...
    assert main(["analyze", str(path)]) == 2  # ... too short to analyse, said in one line
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "two.csv" in err and "too short" in err
