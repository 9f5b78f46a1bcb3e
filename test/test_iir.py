"""core.iir: numpy's Butterworth and section filter are scipy.signal's (design, output, steady
state) to rounding, chunking never changes the output, and `busdoor analyze` no longer imports
scipy at all (its import was most of a single-recording run, issue 14)."""

import subprocess
import sys

import numpy as np
import pytest
from scipy import signal

from busdoor_ros.core.iir import SosFilter, butter_sos

FS = 256.0
CASES = [
    (1, 5.0, "lowpass"), (4, 40.0, "lowpass"), (8, 25.6, "lowpass"), (12, 30.0, "lowpass"),
    (2, 0.5, "highpass"), (4, 0.3, "highpass"), (5, 2.0, "highpass"),
    (1, (1.0, 30.0), "bandpass"), (3, (1.0, 30.0), "bandpass"), (4, (5.0, 20.0), "bandpass"),
]


@pytest.mark.parametrize(("order", "wn", "btype"), CASES)
def test_design_and_filter_are_scipys(order, wn, btype):
    ours = butter_sos(order, wn, btype, FS)
    ref = signal.butter(order, wn, btype=btype, fs=FS, output="sos")
    freq = np.linspace(0.01, FS / 2 - 0.01, 400)
    _, h_ours = signal.sosfreqz(ours, worN=freq, fs=FS)
    _, h_ref = signal.sosfreqz(ref, worN=freq, fs=FS)
    assert np.max(np.abs(h_ours - h_ref)) < 1e-10
    rng = np.random.default_rng(order)
    x = rng.standard_normal(3000) + 9.8
    flt = SosFilter(ours)
    y = flt(x)
    assert np.max(np.abs(y - signal.sosfilt(ours, x))) < 1e-10
    assert np.max(np.abs(flt.zi - signal.sosfilt(ours, x, zi=np.zeros((len(ours), 2)))[1])) < 1e-9
    assert np.max(np.abs(flt.steady_state(2.5) - 2.5 * signal.sosfilt_zi(ours))) < 1e-9


@pytest.mark.parametrize(("order", "wn", "btype"), CASES)
def test_any_chunking_gives_the_batch_output(order, wn, btype):
    sos = butter_sos(order, wn, btype, FS)
    rng = np.random.default_rng(7)
    x = rng.standard_normal(2000) + 9.8
    batch = SosFilter(sos)(x)
    flt = SosFilter(sos)
    cuts = np.sort(rng.integers(0, x.size, 30))
    chunked = np.concatenate([flt(c) for c in np.split(x, cuts)])
    single = SosFilter(sos)
    one_by_one = np.concatenate([single(x[i : i + 1]) for i in range(300)])
    assert np.max(np.abs(chunked - batch)) < 1e-12
    assert np.max(np.abs(one_by_one - batch[:300])) < 1e-12


def test_settled_highpass_has_no_start_up_transient():
    flt = SosFilter(butter_sos(4, 0.3, "highpass", FS))
    flt.zi = flt.steady_state(9.80665)
    assert np.max(np.abs(flt(np.full(2000, 9.80665)))) < 1e-9


def test_analyze_runs_without_importing_scipy(tmp_path, bundled_sample):
    code = (
        "import sys\n"
        "from busdoor_ros.cli import main\n"
        f"assert main(['analyze', {str(bundled_sample.csv)!r}]) == 0\n"
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'scipy', 'matplotlib', 'rosbags'}))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"
