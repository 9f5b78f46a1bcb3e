"""The thesis' models by name, from physical (m, k, c) or modal (f0, zeta) parameters.

    sdof    ch. 4-6  one mass: m, k, c                                   coordinate u
    2dof    ch. 7    two masses in a chain wall-k1-m1-k2-m2-k3-wall,
                     dampers c1, c2, c3 beside the springs               coordinates 1, 2
    2d      ch. 8    one mass in x and y between two walls:
                     k1x, k2x, k1y, k2y, c1x, c2x, c1y, c2y              coordinates x, y
    2d2dof  ch. 9    the chain of ch. 7 in x and in y (k1x..k3y, c1x..c3y)
                                                                         coordinates 1x, 2x, 1y, 2y

Defaults are the thesis' own: ch. 5 for sdof (m = 80 kg, k = 344531.52293809 N/m from app. A,
c = 670 N s/m), app. E.2 for 2dof, app. F.2 for 2d, app. G.1 for 2d2dof. The base (portal,
door frame) moves in y: it drives coordinates u, 1, 2, y, 1y, 2y. A force acts on u, 1, y or
1y by default (ch. 8 puts it in y); another coordinate can be named.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.models.linear import LinearModel, modal_properties
from busdoor_ros.core.thesis import LEAF_DAMPING_NS_PER_M, LEAF_MASS_KG, LEAF_STIFFNESS_N_PER_M

MODEL_KINDS = ("sdof", "2dof", "2d", "2d2dof")

DEFAULTS: dict[str, dict[str, float]] = {
    "sdof": {"m": LEAF_MASS_KG, "k": LEAF_STIFFNESS_N_PER_M, "c": LEAF_DAMPING_NS_PER_M},
    "2dof": {
        "m1": 40.0,
        "m2": 40.0,
        "k1": 10000.0,
        "k2": 20000.0,
        "k3": 10000.0,
        "c1": 100.0,
        "c2": 300.0,
        "c3": 100.0,
    },
    "2d": {
        "m": 80.0,
        "k1x": 8000.0,
        "k2x": 5000.0,
        "k1y": 9000.0,
        "k2y": 1000.0,
        "c1x": 200.0,
        "c2x": 100.0,
        "c1y": 200.0,
        "c2y": 100.0,
    },
    "2d2dof": {
        "m1": 40.0,
        "m2": 40.0,
        "k1x": 8000.0,
        "k2x": 5000.0,
        "k3x": 8000.0,
        "k1y": 9000.0,
        "k2y": 1000.0,
        "k3y": 9000.0,
        "c1x": 200.0,
        "c2x": 100.0,
        "c3x": 200.0,
        "c1y": 200.0,
        "c2y": 100.0,
        "c3y": 200.0,
    },
}
# Optional modal parameters; when given they replace the totals k, c of their direction.
MODAL_NAMES = {"sdof": ("f0_hz", "zeta"), "2d": ("f0x_hz", "zetax", "f0y_hz", "zetay")}
COORDS = {"sdof": ("u",), "2dof": ("1", "2"), "2d": ("x", "y"), "2d2dof": ("1x", "2x", "1y", "2y")}
FORCE_COORD = {"sdof": "u", "2dof": "1", "2d": "y", "2d2dof": "1y"}
BASE_INFLUENCE = {
    "sdof": (1.0,),
    "2dof": (1.0, 1.0),
    "2d": (0.0, 1.0),
    "2d2dof": (0.0, 0.0, 1.0, 1.0),
}


def k_from_f0(m_kg: float, f0_hz: float) -> float:
    """k = m (2 pi f0)^2 (eq. 5.2)."""
    return m_kg * (2 * math.pi * f0_hz) ** 2


def c_from_zeta(m_kg: float, k_n_per_m: float, zeta: float) -> float:
    """c = 2 zeta sqrt(k m) (definition below eq. 4.10)."""
    return 2 * zeta * math.sqrt(k_n_per_m * m_kg)


def check_kind(kind: str) -> str:
    if kind not in MODEL_KINDS:
        raise ParameterError(f"model: {kind!r} is not one of {MODEL_KINDS}")
    return kind


def model_param_names(kind: str) -> tuple[str, ...]:
    return tuple(DEFAULTS[check_kind(kind)]) + MODAL_NAMES.get(kind, ())


def physical_params(kind: str, params: Mapping[str, float] | None = None) -> dict[str, float]:
    """Defaults overlaid with `params`, modal names resolved to k, c; every value checked."""
    check_kind(kind)
    params = dict(params or {})
    allowed = model_param_names(kind)
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ParameterError(
            f"model {kind}: unknown parameter(s) {unknown}; known: {list(allowed)}"
        )
    for name, value in params.items():
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise ParameterError(f"model {kind}: {name} must be a number, got {value!r}") from None
        if not math.isfinite(value):
            raise ParameterError(f"model {kind}: {name} must be finite, got {value}")
        params[name] = value
    out = {**DEFAULTS[kind], **{n: v for n, v in params.items() if n in DEFAULTS[kind]}}
    if kind == "sdof":
        _apply_modal(out, params, "f0_hz", "zeta", "m", ("k",), ("c",))
    elif kind == "2d":
        _apply_modal(out, params, "f0x_hz", "zetax", "m", ("k1x", "k2x"), ("c1x", "c2x"))
        _apply_modal(out, params, "f0y_hz", "zetay", "m", ("k1y", "k2y"), ("c1y", "c2y"))
    for name, value in out.items():
        if name[0] in "mk" and value <= 0:
            what = "mass" if name[0] == "m" else "stiffness"
            raise ParameterError(f"model {kind}: {name} ({what}) must be > 0, got {value}")
        if name[0] == "c" and value < 0:
            raise ParameterError(f"model {kind}: {name} (damping) must be >= 0, got {value}")
    return out


def _apply_modal(out, given, f0_name, zeta_name, m_name, k_names, c_names) -> None:
    """Set the direction's total k (and c) from f0 (and zeta), keeping the split between sides."""
    if f0_name not in given and zeta_name not in given:
        return
    if f0_name in given and given[f0_name] <= 0:
        raise ParameterError(f"{f0_name} must be > 0 Hz, got {given[f0_name]}")
    if zeta_name in given and given[zeta_name] < 0:
        raise ParameterError(f"{zeta_name} must be >= 0, got {given[zeta_name]}")
    m = out[m_name]
    k_tot = sum(out[n] for n in k_names)
    if f0_name in given:
        k_new = k_from_f0(m, given[f0_name])
        for n in k_names:
            out[n] *= k_new / k_tot
        k_tot = k_new
    if zeta_name in given:
        c_tot = sum(out[n] for n in c_names)
        c_new = c_from_zeta(m, k_tot, given[zeta_name])
        for n in c_names:
            out[n] = c_new * (out[n] / c_tot if c_tot > 0 else 1.0 / len(c_names))


def _chain(m1, m2, k1, k2, k3):
    return np.array([[k1 + k2, -k2], [-k2, k2 + k3]])


def build(
    kind: str, params: Mapping[str, float] | None = None, force_on: str | None = None
) -> LinearModel:
    """The LinearModel of a thesis model; `force_on` names the coordinate a force acts on."""
    p = physical_params(kind, params)
    if kind == "sdof":
        M, C, K = [[p["m"]]], [[p["c"]]], [[p["k"]]]
    elif kind == "2dof":
        M = np.diag([p["m1"], p["m2"]])
        K = _chain(p["m1"], p["m2"], p["k1"], p["k2"], p["k3"])
        C = _chain(p["m1"], p["m2"], p["c1"], p["c2"], p["c3"])
    elif kind == "2d":
        M = np.diag([p["m"], p["m"]])
        K = np.diag([p["k1x"] + p["k2x"], p["k1y"] + p["k2y"]])
        C = np.diag([p["c1x"] + p["c2x"], p["c1y"] + p["c2y"]])
    else:  # 2d2dof, coordinates 1x, 2x, 1y, 2y (the ordering of eq. 9.3)
        M = np.diag([p["m1"], p["m2"], p["m1"], p["m2"]])
        z = np.zeros((2, 2))
        K = np.block(
            [
                [_chain(0, 0, p["k1x"], p["k2x"], p["k3x"]), z],
                [z, _chain(0, 0, p["k1y"], p["k2y"], p["k3y"])],
            ]
        )
        C = np.block(
            [
                [_chain(0, 0, p["c1x"], p["c2x"], p["c3x"]), z],
                [z, _chain(0, 0, p["c1y"], p["c2y"], p["c3y"])],
            ]
        )
    coords = COORDS[kind]
    force_on = FORCE_COORD[kind] if force_on is None else force_on
    if force_on not in coords:
        raise ParameterError(f"model {kind}: force_on {force_on!r} is not one of {list(coords)}")
    force = np.array([1.0 if c == force_on else 0.0 for c in coords])
    return LinearModel(M, C, K, coords, force, np.array(BASE_INFLUENCE[kind]), kind, p)


def dominant_mode(model: LinearModel) -> int:
    """The mode the base drives most: largest |phi_i^T M r| (the y mode of the 2D models)."""
    props = modal_properties(model)
    participation = np.abs(props.mode_shapes.T @ model.M @ model.base_influence)
    return int(np.argmax(participation))


def retune(model: LinearModel, f0_hz: float, zeta: float) -> LinearModel:
    """The same model with its dominant mode moved to f0_hz and zeta (the digital twin).

    All stiffnesses scale by b^2 and all dampers by a, b = f0_new / f0_old, a = b zeta_new /
    zeta_old: mode shapes are kept, every frequency scales by b and, with classical damping,
    every damping ratio by zeta_new / zeta_old. An undamped model gets its dampers from the
    dominant mode's modal damping 2 zeta w0 spread like its stiffness.
    """
    if not (math.isfinite(f0_hz) and f0_hz > 0):
        raise ParameterError(f"retune: f0 must be > 0 Hz, got {f0_hz}")
    if not (math.isfinite(zeta) and zeta >= 0):
        raise ParameterError(f"retune: zeta must be >= 0, got {zeta}")
    if model.kind == "sdof":
        p = dict(model.params)
        p["k"] = k_from_f0(p["m"], f0_hz)
        p["c"] = c_from_zeta(p["m"], p["k"], zeta)
        return build("sdof", p, _force_coord(model))
    props = modal_properties(model)
    i = dominant_mode(model)
    b = f0_hz / props.f0_hz[i]
    z_old = props.zeta[i]
    if z_old == 0 and zeta > 0:
        raise ParameterError(f"retune: model {model.kind} has no damping to scale to zeta={zeta}")
    a = b * zeta / z_old if z_old > 0 else 0.0
    if model.kind not in MODEL_KINDS:  # a general matrix model: scale the matrices themselves
        return LinearModel(
            model.M,
            a * model.C,
            b * b * model.K,
            model.coords,
            model.force_pattern,
            model.base_influence,
            model.kind,
            {},
        )
    p = {}
    for name, value in model.params.items():
        if name[0] == "k":
            p[name] = value * b * b
        elif name[0] == "c":
            p[name] = value * a
        else:
            p[name] = value
    return build(model.kind, p, _force_coord(model))


def _force_coord(model: LinearModel) -> str:
    return model.coords[int(np.argmax(np.abs(model.force_pattern)))]


def build_matrix(mass, damping, stiffness, base_influence=None, force_on: int = 0) -> LinearModel:
    """A general model from row-major flattened n x n matrices (node parameters), coords 1..n."""
    flat = {}
    for name, values in (
        ("mass_matrix", mass),
        ("damping_matrix", damping),
        ("stiffness_matrix", stiffness),
    ):
        arr = np.asarray(values, dtype=float).ravel()
        flat[name] = arr
    n = math.isqrt(flat["mass_matrix"].size)
    if n == 0 or n * n != flat["mass_matrix"].size:
        raise ParameterError(
            f"model matrix: mass_matrix has {flat['mass_matrix'].size} entries, not n*n"
        )
    for name, arr in flat.items():
        if arr.size != n * n:
            raise ParameterError(
                f"model matrix: {name} has {arr.size} entries, expected {n * n} ({n} x {n} "
                "like mass_matrix)"
            )
    coords = tuple(str(i + 1) for i in range(n))
    if not 0 <= force_on < n:
        raise ParameterError(f"model matrix: force_on index {force_on} outside 0..{n - 1}")
    force = np.zeros(n)
    force[force_on] = 1.0
    M, C, K = (flat[k].reshape(n, n) for k in ("mass_matrix", "damping_matrix", "stiffness_matrix"))
    base = np.ones(n) if base_influence is None or len(base_influence) == 0 else base_influence
    return LinearModel(M, C, K, coords, force, base, "matrix", {})
