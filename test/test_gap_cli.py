"""`busdoor gap diagnose`: the JSON contract, the report, clean errors on bad input."""

from __future__ import annotations

import json

import pytest

from busdoor_ros.cli import main
from busdoor_ros.core.effects import EFFECT_NAMES
from busdoor_ros.core.gap.diagnose import VERDICTS
from busdoor_ros.core.recording import write_csv
from busdoor_ros.core.sim import Effect, Scenario, simulate


@pytest.fixture(scope="module")
def tonal_csv(tmp_path_factory):
    effect = Effect("tonal_force", {"f_n": 80.0, "freq_hz": 27.0, "phase_rad": 0.3})
    sim = simulate(Scenario(duration_s=30.0, effects=(effect,)), seed=11)
    path = tmp_path_factory.mktemp("gap") / "tonal.csv"
    write_csv(sim.recording, path)
    return path


def test_diagnose_json_contract_and_report(tonal_csv, tmp_path, capsys):
    out, report = tmp_path / "out.json", tmp_path / "report"
    assert main(["gap", "diagnose", str(tonal_csv), "--json", str(out),
                 "--report", str(report)]) == 0
    d = json.loads(out.read_text())
    assert d["effect"] == "tonal_force" and d["effect"] in EFFECT_NAMES
    # an 80 N tone is far above the 0.002 g sensor noise: significant, named, brought down
    assert d["verdict"] in VERDICTS and d["verdict"] != "adequate"
    assert d["effects"][0] == "tonal_force" and set(d["effects"]) <= set(EFFECT_NAMES)
    assert 0 < d["gap_floor"] < d["gap_before"] and 0 <= d["unexplained_share"] <= 1
    assert d["floor"]["threshold"] >= d["gap_floor"] and len(d["floor"]["replicates"]) >= 2
    assert set(d["floor"]["noise_rms_ms2"]) == {"portal", "left", "right"}
    assert isinstance(d["combinations"], list) and isinstance(d["discovered"], list)
    assert isinstance(d["gap_before"], float) and isinstance(d["gap_after"], float)
    assert 0 <= d["gap_after"] < d["gap_before"]
    assert {c["effect"] for c in d["ranking"]} == set(EFFECT_NAMES)
    assert all(isinstance(c["gap"], float) for c in d["ranking"])
    chosen = next(c for c in [*d["ranking"], *d["combinations"]]
                  if c["effects"] == d["effects"])
    assert chosen["gap"] == d["gap_after"]
    kinds = {w["kind"] for w in d["where"]}
    assert {"band", "window", "sensor_axis", "amplitude"} <= kinds
    for w in d["where"]:
        assert set(w) >= {"kind", "range", "share"} and 0 <= w["share"] <= 1
    p = d["params"]
    assert set(p["baseline"]) == {"left", "right"}
    assert {"f0_hz", "zeta", "k_n_per_m", "c_ns_per_m"} <= set(p["baseline"]["left"])
    assert p["effect"]["name"] == "tonal_force"
    assert p["effect"]["params"]["freq_hz"] == pytest.approx(27.0, abs=0.01)
    # held-out and training time ranges never overlap
    for a, b in d["held_out_s"]:
        for c, e in d["train_s"]:
            assert e <= a or c >= b
    text = (report / "report.md").read_text()
    assert "tonal_force" in text
    for png in ("spectra.png", "residual_spectrogram.png", "gap_splits.png"):
        assert (report / png).stat().st_size > 1000
    printed = capsys.readouterr().out
    assert printed.startswith(d["verdict"]) and "effect tonal_force" in printed
    # two leaves: the difference mode's gaps and floor, printed where it holds a gap
    dm = d["difference_mode"]
    assert set(dm) >= {"gap_before", "gap_after", "gap_floor", "significant_before"}
    assert d["floor"]["difference_mode"]["threshold"] >= dm["gap_floor"] > 0
    assert ("difference mode" in printed) == dm["significant_before"]


@pytest.mark.parametrize("content,needle", [
    (None, "cannot read"),
    ("time,portal_y\n", "missing column"),
    ("1,2,3\n", "columns"),
])
def test_bad_input_one_line_exit_2(tmp_path, capsys, content, needle):
    path = tmp_path / "bad.csv"
    if content is not None:
        path.write_text(content)
    assert main(["gap", "diagnose", str(path), "--json", str(tmp_path / "o.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("busdoor gap: error:") and "\n" not in err and needle in err
    assert not (tmp_path / "o.json").exists()


def test_too_short_recording_is_an_error(tmp_path, capsys):
    sim = simulate(Scenario(duration_s=10.0), seed=1)
    path = tmp_path / "short.csv"
    write_csv(sim.recording, path)
    assert main(["gap", "diagnose", str(path), "--json", str(tmp_path / "o.json")]) == 2
    assert "too short" in capsys.readouterr().err
