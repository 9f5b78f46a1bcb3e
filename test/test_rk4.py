"""The compiled RK4 loop (busdoor_ros.core.sim.rk4): the same law, the same float operations."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from busdoor_ros.core import effects
from busdoor_ros.core.sim import LEAVES, Effect, LeafParams, respond, rk4
from busdoor_ros.core.sim.door import ForceLaw
from busdoor_ros.core.sim.rk4 import numbers_as_arguments

FS = 256.0
LEAF_PARAMS = {"left": LeafParams(), "right": LeafParams(k_n_per_m=3.6e5, c_ns_per_m=720.0)}
NAMES = {"tanh": math.tanh, "sin": math.sin, "copysign": math.copysign}
# every force effect at once, some on one leaf only: the law the loop must hold exactly
EVERY_FORCE = (
    Effect("impacts", {"k_stop_n_per_m": 2e6, "gap_m": 2.5e-4}, ("left",)),
    Effect("coulomb_friction", {"f_c_n": 12.0, "v_eps_m_per_s": 5e-4}),
    Effect("tonal_force", {"f_n": 20.0, "freq_hz": 23.0}, ("right",)),
    Effect("cubic_stiffness", {"k3_n_per_m3": 4e11}, ("right",)),
    Effect("stiffness_step", {"dk_rel": -0.2, "t_step_s": 0.7}),
    Effect("coupled_leaf", {"k_c_n_per_m": 8e4, "c_c_ns_per_m": 40.0}),
)


def portal(n: int = 256) -> np.ndarray:
    return np.random.default_rng(7).standard_normal(n) * 2.0


def test_numbers_become_arguments_with_their_signs():
    text = "-2 ** 2 + 3 * -1e5 * zl - 4 * (-0.5) - -7e-3 + abs(zl - 2.5e-4) * -vl"
    values: list[float] = []
    shape = numbers_as_arguments(text, values)
    assert not re.search(r"\d", re.sub(r"P\[\d+\]", "", shape))
    assert values == [2.0, 2.0, 3.0, -1e5, 4.0, -0.5, -7e-3, 2.5e-4]  # -2 ** 2 is -(2 ** 2)
    state = {"zl": 3.1e-4, "vl": -0.02, "P": values, "abs": abs}
    assert eval(shape, state) == eval(text, state)  # noqa: S307 (our own text), bit for bit


@pytest.mark.parametrize("name", [s.name for s in effects.of_kind("force")])
def test_every_force_term_is_zero_with_its_numbers_zero(name):
    """The loop holds every effect; those off have zeros for numbers and must add exactly 0."""
    spec = effects.spec(name)
    rng = np.random.default_rng(3)
    for i in range(2):
        law = ForceLaw(LEAF_PARAMS, (), 10.0)
        values: list[float] = []
        shape = numbers_as_arguments(
            spec.force_text(spec.complete(spec.weak_params()), law._leaf_term(i)), values)
        for _ in range(20):
            x = rng.standard_normal(5) * 1e-3
            state = dict(zip(("zl", "vl", "zr", "vr", "t"), x, strict=True))
            assert eval(shape, {**NAMES, **state, "P": [0.0] * len(values)}) == 0.0  # noqa: S307


def test_the_order_effects_are_given_in_changes_nothing():
    a = respond(portal(), FS, LEAF_PARAMS, EVERY_FORCE)
    b = respond(portal(), FS, LEAF_PARAMS, EVERY_FORCE[::-1])
    for leaf in LEAVES:
        assert np.array_equal(a.z_m[leaf], b.z_m[leaf])
        assert np.array_equal(a.accel_ms2[leaf], b.accel_ms2[leaf])


def _response_json(env: dict) -> dict:
    code = (
        "import json, sys; sys.path[:0] = [sys.argv[1]]; import test_rk4 as t;"
        "r = t.respond(t.portal(), t.FS, t.LEAF_PARAMS, t.EVERY_FORCE);"
        "print(json.dumps({k: [float.hex(float(x)) for x in r.z_m[k]] for k in t.LEAVES}))"
    )
    out = subprocess.run([sys.executable, "-c", code, os.path.dirname(__file__)], env=env,
                         check=True, capture_output=True, text=True, timeout=300)
    return json.loads(out.stdout)


def test_compiled_loop_equals_the_law_run_in_python_bit_for_bit():
    """numba's machine code against the same source interpreted (NUMBA_DISABLE_JIT): every
    effect's term in both leaves' law, stops and a step included."""
    compiled = _response_json(dict(os.environ))
    interpreted = _response_json({**os.environ, "NUMBA_DISABLE_JIT": "1"})
    assert compiled == interpreted
    moved = respond(portal(), FS, LEAF_PARAMS, EVERY_FORCE).z_m["left"]
    assert np.max(np.abs(moved)) > 2.5e-4  # the stops were hit


def test_loop_source_goes_to_the_cache_directory(tmp_path, monkeypatch):
    monkeypatch.setenv("BUSDOOR_CACHE_DIR", str(tmp_path))
    run = rk4.compiled("P[2] * zl", "P[3] * zr")  # numba compiles at the first call
    assert [p.name for p in (tmp_path / "rk4").glob("rk4_*.py")] == [
        f"{run.__module__.removeprefix('busdoor_ros_')}.py"]


def test_a_cache_directory_that_cannot_be_made_falls_back_to_tmp(tmp_path, monkeypatch):
    (tmp_path / "a_file").write_text("")
    monkeypatch.setenv("BUSDOOR_CACHE_DIR", str(tmp_path / "a_file" / "cache"))
    monkeypatch.setattr(rk4.tempfile, "gettempdir", lambda: str(tmp_path / "tmp"))
    assert rk4._cache_dir() == tmp_path / "tmp" / f"busdoor_ros-{os.getuid()}"


def test_a_diverging_leaf_leaves_the_other_finite():
    """A softening spring on the left blows up; the right leaf, without effects and uncoupled,
    must not see it (an off coupling's 0 * (zl - zr) would carry the inf over as NaN)."""
    with np.errstate(all="ignore"):
        r = respond(portal(2000), 200.0, {"left": LeafParams(), "right": LeafParams()},
                    (Effect("cubic_stiffness", {"k3_n_per_m3": -1e13}, ("left",)),))
    assert not np.all(np.isfinite(r.z_m["left"]))
    assert np.all(np.isfinite(r.z_m["right"]))


# In a fresh process: the loop of an undamped leaf (F = k z) from z0 = 1 mm at rest, its largest
# error against z0 cos(w0 t) over 1 s, and whether numba loaded it from the cache or compiled it.
_FREE_DECAY = """
import json, math, sys
import numpy as np
from busdoor_ros.core.sim import rk4
run = rk4.compiled("P[2] * zl", "P[3] * zr")
m, k, n, n_sub, fs = 80.0, 344531.52, 257, 4, 256.0
base = np.zeros(2 * n_sub * (n - 1) + 1)
zl = run(base, base, n, n_sub, 1 / fs / n_sub, 0.0, 1e-3, 0.0, 0.0, 0.0,
         np.array([1 / m, 1 / m, k, k]))[0]
t = np.arange(n) / fs
print(json.dumps({"hits": sum(run.stats.cache_hits.values()),
                  "misses": sum(run.stats.cache_misses.values()),
                  "err_m": float(np.max(np.abs(zl - 1e-3 * np.cos(math.sqrt(k / m) * t))))}))
"""


def _compile_in_a_process(cache: str) -> dict:
    out = subprocess.run([sys.executable, "-c", _FREE_DECAY], check=True, timeout=300,
                         capture_output=True, text=True,
                         env={**os.environ, "BUSDOOR_CACHE_DIR": cache})
    return json.loads(out.stdout)


def test_a_damaged_cache_entry_is_compiled_again(tmp_path):
    """A power cut mid-write leaves empty or truncated files: the loop is built again, runs
    right, and its new cache entry is whole (the next process loads it instead of compiling)."""
    first = _compile_in_a_process(str(tmp_path))
    assert (first["hits"], first["misses"]) == (0, 1)
    files = list((tmp_path / "rk4").glob("rk4_*.py")) + list(
        (tmp_path / "rk4" / "__pycache__").glob("rk4_*"))
    assert len(files) >= 3  # the source, numba's index and its data
    for f in files:
        f.write_bytes(f.read_bytes()[:5])
    rebuilt = _compile_in_a_process(str(tmp_path))
    # RK4's phase error on an oscillator is (w0 h)^5 / 120 per step: 1024 steps of z0 = 1 mm
    wh = math.sqrt(344531.52 / 80.0) / 1024.0
    assert rebuilt["misses"] == 1 and rebuilt["err_m"] < 2 * 1e-3 * 1024 * wh**5 / 120
    assert _compile_in_a_process(str(tmp_path))["hits"] == 1


def test_threads_compiling_one_loop_at_once(tmp_path, monkeypatch):
    import threading

    monkeypatch.setenv("BUSDOOR_CACHE_DIR", str(tmp_path))
    start, runs, errors = threading.Barrier(3), [], []

    def compile_it():
        start.wait()
        try:
            runs.append(rk4.compiled("P[2] * zl + 0.0", "P[3] * zr"))
        except Exception as e:  # noqa: BLE001 (collected: a thread's error fails the test)
            errors.append(e)

    threads = [threading.Thread(target=compile_it) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and len(runs) == 3 and all(r is runs[0] for r in runs)


def test_a_cache_directory_others_can_write_is_not_used(tmp_path, monkeypatch):
    """numba's cache files are pickles: one planted by another user would run as this one."""
    (tmp_path / "shared" / "rk4").mkdir(parents=True)
    (tmp_path / "shared" / "rk4").chmod(0o777)
    monkeypatch.setenv("BUSDOOR_CACHE_DIR", str(tmp_path / "shared"))
    monkeypatch.setattr(rk4.tempfile, "gettempdir", lambda: str(tmp_path / "tmp"))
    assert rk4._cache_dir() == tmp_path / "tmp" / f"busdoor_ros-{os.getuid()}"
