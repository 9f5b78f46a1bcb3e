"""`busdoor model simulate`: header contract, same numbers as the core, errors as one line."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from busdoor_ros.cli import main
from busdoor_ros.core.models import build, sdof_response, simulate
from busdoor_ros.core.models.closed_forms import Forcing
from busdoor_ros.core.recording import read_csv


def _read(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


@pytest.mark.parametrize(
    "model,header",
    [
        ("sdof", ["time", "u", "v", "a"]),
        ("2dof", ["time", "u_1", "v_1", "a_1", "u_2", "v_2", "a_2"]),
        ("2d", ["time", "u_x", "v_x", "a_x", "u_y", "v_y", "a_y"]),
        ("2d2dof", ["time"] + [f"{q}_{c}" for c in ("1x", "2x", "1y", "2y") for q in "uva"]),
    ],
)
def test_header_contract(tmp_path, model, header):
    out = tmp_path / "sim.csv"
    assert (
        main(["model", "simulate", "--model", model, "--duration", "0.5", "--csv", str(out)]) == 0
    )
    got, table = _read(out)
    assert got == header
    assert table.shape == (129, len(header))
    np.testing.assert_array_equal(table[:, 0], np.arange(129) / 256.0)


def test_sdof_constant_force_is_the_closed_form(tmp_path):
    out = tmp_path / "c.csv"
    argv = [
        "model",
        "simulate",
        "--forcing",
        "constant",
        "--set",
        "F=3000",
        "--set",
        "u0=3",
        "--set",
        "c=870",
        "--duration",
        "1",
        "--fs",
        "512",
        "--csv",
        str(out),
    ]
    assert main(argv) == 0
    _, table = _read(out)
    ref = sdof_response(
        table[:, 0], 80.0, 344531.52293809, 870.0, 3.0, 0.0, Forcing("constant", 3000.0)
    )
    for col, q in zip((1, 2, 3), (ref.u, ref.v, ref.a), strict=True):
        assert np.abs(table[:, col] - q).max() <= 1e-9 * np.abs(q).max()


def test_modal_and_initial_state_names(tmp_path):
    out = tmp_path / "m.csv"
    argv = [
        "model",
        "simulate",
        "--model",
        "2d",
        "--forcing",
        "free",
        "--set",
        "f0y_hz=3",
        "--set",
        "zetay=0.02",
        "--set",
        "u0_y=0.01",
        "--set",
        "v0_x=0.1",
        "--csv",
        str(out),
    ]
    assert main(argv) == 0
    header, table = _read(out)
    y = header.index("u_y")
    assert table[0, y] == 0.01 and table[0, header.index("v_x")] == 0.1
    w0 = 2 * math.pi * 3.0
    ref = sdof_response(table[:, 0], 80.0, 80.0 * w0**2, 2 * 0.02 * 80.0 * w0, 0.01, 0.0)
    assert np.abs(table[:, y] - ref.u).max() <= 1e-9 * 0.01


def test_base_recording_drives_the_model(tmp_path, bundled_sample):
    out = tmp_path / "b.csv"
    argv = [
        "model",
        "simulate",
        "--forcing",
        "base",
        "--base",
        str(bundled_sample.csv),
        "--duration",
        "2",
        "--csv",
        str(out),
    ]
    assert main(argv) == 0
    _, table = _read(out)
    rec = read_csv(bundled_sample.csv).select(None, 2.0)
    ref = simulate(build("sdof"), rec.time_s, base_ms2=rec.axis_ms2("portal", "y"))
    np.testing.assert_array_equal(table[:, 0], rec.time_s)
    np.testing.assert_array_equal(table[:, 3], ref.a[:, 0])  # repr round-trips exactly


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["--set", "m=-1"], "m (mass) must be > 0"),
        (["--set", "k2=5"], "unknown name"),
        (["--set", "c"], "NAME=VALUE"),
        (["--forcing", "base"], "needs --base"),
        (["--model", "2dof", "--force-on", "y"], "force_on"),
    ],
)
def test_errors_are_one_line_exit_2(tmp_path, capsys, argv, needle):
    code = main(["model", "simulate", *argv, "--csv", str(tmp_path / "x.csv")])
    err = capsys.readouterr().err
    assert code == 2 and needle in err and err.count("\n") == 1
