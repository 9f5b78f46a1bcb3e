"""Door leaves relative to the portal: the ONE force law and its two integrators.

Each leaf's displacement z relative to the portal obeys

    m z'' + F(z, z', t, other leaf) = -m a_b(t),     F = c z' + k z + f_effects

and the leaf sensor measures a_leaf = a_b + z'' = -F / m (the spring, damper and effect forces
are all that accelerate the leaf in y). The linear law (no effect, or only tonal_force) is
integrated exactly in discrete time (matrix exponential, first-order hold on the input);
everything else with fixed-step RK4 on sub-steps, base acceleration linearly interpolated
(the same first-order hold), so both integrators agree when an effect's strength is 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.signal

from busdoor_ros.core.errors import ParameterError

LEAVES = ("left", "right")
UPSAMPLE = 4  # band-limited interpolation of the portal input before integration
EFFECT_NAMES = (
    "none",
    "coupled_leaf",
    "cubic_stiffness",
    "coulomb_friction",
    "impacts",
    "stiffness_drift",
    "tonal_force",
)
# Parameters each effect takes, with defaults where one is natural (None = required).
EFFECT_PARAMS: dict[str, dict[str, float | None]] = {
    "none": {},
    "coupled_leaf": {"k_c_n_per_m": None, "c_c_ns_per_m": 0.0},
    "cubic_stiffness": {"k3_n_per_m3": None},
    "coulomb_friction": {"f_c_n": None, "v_eps_m_per_s": 2e-4},
    "impacts": {"k_stop_n_per_m": None, "gap_m": None},
    "stiffness_drift": {"dk_rel": None},
    "tonal_force": {"f_n": None, "freq_hz": None, "phase_rad": 0.0},
}
# "Noticeable but realistic" strengths for the default door (see docs/sim.md, calibration).
# Draw each parameter uniformly in [lo, hi]; the weaker end of each range still changes the
# door y response by more than 10 % of its energy on the default scenario.
EFFECT_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "none": {},
    "coupled_leaf": {"k_c_n_per_m": (5.0e4, 1.5e5), "c_c_ns_per_m": (0.0, 150.0)},
    "cubic_stiffness": {"k3_n_per_m3": (4.0e11, 1.5e12)},
    "coulomb_friction": {"f_c_n": (5.0, 15.0)},
    "impacts": {"gap_m": (2.0e-4, 3.0e-4), "k_stop_n_per_m": (1.0e6, 4.0e6)},
    "stiffness_drift": {"dk_rel": (-0.25, -0.12)},
    "tonal_force": {"f_n": (25.0, 50.0), "freq_hz": (15.0, 35.0), "phase_rad": (0.0, 2 * math.pi)},
}


@dataclass(frozen=True)
class LeafParams:
    """Linear SDOF of one leaf relative to the portal (thesis ch. 3.2, 5.1, 5.2)."""

    m_kg: float = 80.0
    k_n_per_m: float = 344531.52
    c_ns_per_m: float = 670.0

    def __post_init__(self) -> None:
        if not (self.m_kg > 0 and self.k_n_per_m > 0 and self.c_ns_per_m >= 0):
            raise ParameterError(
                f"LeafParams needs m_kg > 0, k_n_per_m > 0, c_ns_per_m >= 0: {self}"
            )

    @property
    def omega0_rad_s(self) -> float:
        return math.sqrt(self.k_n_per_m / self.m_kg)

    @property
    def f0_hz(self) -> float:
        """Undamped eigenfrequency sqrt(k/m) / 2 pi."""
        return self.omega0_rad_s / (2 * math.pi)

    @property
    def zeta(self) -> float:
        """Damping ratio c / (2 sqrt(k m))."""
        return self.c_ns_per_m / (2 * math.sqrt(self.k_n_per_m * self.m_kg))

    @classmethod
    def from_modal(cls, f0_hz: float, zeta: float, m_kg: float = 80.0) -> LeafParams:
        omega = 2 * math.pi * f0_hz
        return cls(m_kg, m_kg * omega**2, 2 * zeta * m_kg * omega)

    def transmissibility(self, freq_hz: np.ndarray) -> np.ndarray:
        """Complex a_leaf / a_b = (k + i w c) / (k - m w^2 + i w c)."""
        w = 2 * np.pi * np.asarray(freq_hz, dtype=np.float64)
        num = self.k_n_per_m + 1j * w * self.c_ns_per_m
        return num / (self.k_n_per_m - self.m_kg * w**2 + 1j * w * self.c_ns_per_m)


@dataclass(frozen=True)
class Effect:
    """One named unmodelled effect with its parameters (units in the names), on some leaves."""

    name: str
    params: dict[str, float] = field(default_factory=dict)
    leaves: tuple[str, ...] = LEAVES

    def __post_init__(self) -> None:
        if self.name not in EFFECT_NAMES:
            raise ParameterError(f"effect {self.name!r} unknown; choose one of {EFFECT_NAMES}")
        known = EFFECT_PARAMS[self.name]
        extra = sorted(set(self.params) - set(known))
        if extra:
            raise ParameterError(
                f"effect {self.name!r}: unknown parameter(s) {extra}; it takes {sorted(known)}"
            )
        full = {}
        for key, default in known.items():
            value = self.params.get(key, default)
            if value is None:
                raise ParameterError(f"effect {self.name!r}: parameter {key!r} is required")
            if not math.isfinite(float(value)):
                raise ParameterError(
                    f"effect {self.name!r}: parameter {key!r} = {value} is not finite"
                )
            full[key] = float(value)
        bad = [leaf for leaf in self.leaves if leaf not in LEAVES]
        if bad:
            raise ParameterError(f"effect {self.name!r}: unknown leaf/leaves {bad}; use {LEAVES}")
        _check_effect_values(self.name, full)
        object.__setattr__(self, "params", full)
        object.__setattr__(self, "leaves", tuple(self.leaves))


def _check_effect_values(name: str, p: dict[str, float]) -> None:
    def need(ok: bool, what: str) -> None:
        if not ok:
            raise ParameterError(f"effect {name!r}: {what} (got {p})")

    if name == "coupled_leaf":
        need(p["k_c_n_per_m"] >= 0 and p["c_c_ns_per_m"] >= 0, "k_c_n_per_m, c_c_ns_per_m >= 0")
    elif name == "coulomb_friction":
        need(p["f_c_n"] >= 0 and p["v_eps_m_per_s"] > 0, "f_c_n >= 0 and v_eps_m_per_s > 0")
    elif name == "impacts":
        need(p["k_stop_n_per_m"] >= 0 and p["gap_m"] > 0, "k_stop_n_per_m >= 0 and gap_m > 0")
    elif name == "stiffness_drift":
        need(p["dk_rel"] > -1, "dk_rel > -1 (stiffness stays positive)")
    elif name == "tonal_force":
        need(p["freq_hz"] > 0, "freq_hz > 0")


@dataclass(frozen=True)
class _LeafLaw:
    """Per-leaf coefficients of the force law (0 = term off)."""

    m: float
    k: float
    c: float
    dk_per_s: float = 0.0  # relative stiffness change per second
    k3: float = 0.0
    f_c: float = 0.0
    v_eps: float = 1.0
    k_stop: float = 0.0
    gap: float = math.inf
    f_tone: float = 0.0
    w_tone: float = 0.0
    phase: float = 0.0


class ForceLaw:
    """F(z, z', t) of both leaves: the door dynamics, in one place.

    The law is written once, as one expression per leaf in the symbols zl, vl, zr, vr, t (only the
    terms of the effects switched on, coefficients as literals). The same text is evaluated on
    numpy arrays for the outputs and inlined into the RK4 loop for floats, so both see one law:

        F_i = k_i (1 + dk_rel t / T) z_i + c_i z_i' + k3 z_i^3 + f_c tanh(z_i' / v_eps)
              + k_stop copysign(max(|z_i| - gap, 0), z_i) - f_n sin(w t + phase)
              +/- [k_c (z_l - z_r) + c_c (z_l' - z_r')]
    """

    def __init__(
        self, leaves: dict[str, LeafParams], effects: tuple[Effect, ...], duration_s: float
    ):
        missing = [leaf for leaf in LEAVES if leaf not in leaves]
        if missing:
            raise ParameterError(f"leaves: missing {missing}; need {LEAVES}")
        self.effects = tuple(effects)
        self.duration_s = float(duration_s)
        coef = {leaf: dict(m=p.m_kg, k=p.k_n_per_m, c=p.c_ns_per_m) for leaf, p in leaves.items()}
        self.k_c = self.c_c = 0.0
        names = [e.name for e in self.effects if e.name != "none"]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ParameterError(f"effects: {dup} given more than once")
        for effect in self.effects:
            p = effect.params
            if effect.name == "coupled_leaf":
                self.k_c, self.c_c = p["k_c_n_per_m"], p["c_c_ns_per_m"]
                continue
            for leaf in effect.leaves:
                c = coef[leaf]
                if effect.name == "cubic_stiffness":
                    c["k3"] = p["k3_n_per_m3"]
                elif effect.name == "coulomb_friction":
                    c["f_c"], c["v_eps"] = p["f_c_n"], p["v_eps_m_per_s"]
                elif effect.name == "impacts":
                    c["k_stop"], c["gap"] = p["k_stop_n_per_m"], p["gap_m"]
                elif effect.name == "stiffness_drift":
                    c["dk_per_s"] = p["dk_rel"] / self.duration_s
                elif effect.name == "tonal_force":
                    c["f_tone"], c["phase"] = p["f_n"], p["phase_rad"]
                    c["w_tone"] = 2 * math.pi * p["freq_hz"]
        self.laws = tuple(_LeafLaw(**coef[leaf]) for leaf in LEAVES)
        self.expressions = self._expressions()
        self._code = [
            compile(e, f"<force law {leaf}>", "eval")
            for e, leaf in zip(self.expressions, LEAVES, strict=True)
        ]

    def _expressions(self) -> tuple[str, str]:
        exprs = []
        for law, (z, v), other in zip(
            self.laws, (("zl", "vl"), ("zr", "vr")), ("r", "l"), strict=True
        ):
            k = f"{law.k!r} * (1.0 + {law.dk_per_s!r} * t)" if law.dk_per_s else repr(law.k)
            terms = [f"{k} * {z}", f"{law.c!r} * {v}"]
            if law.k3:
                terms.append(f"{law.k3!r} * {z} * {z} * {z}")
            if law.f_c:
                terms.append(f"{law.f_c!r} * tanh({v} * {1.0 / law.v_eps!r})")
            if law.k_stop:
                pen = f"(abs({z}) - {law.gap!r})"
                terms.append(f"{0.5 * law.k_stop!r} * copysign({pen} + abs({pen}), {z})")
            if law.f_tone:
                terms.append(f"-({self._tone(law)})")
            if self.k_c or self.c_c:
                sign = "" if other == "r" else "-"
                terms.append(f"{sign}({self.k_c!r} * (zl - zr) + {self.c_c!r} * (vl - vr))")
            exprs.append(" + ".join(terms))
        return exprs[0], exprs[1]

    @staticmethod
    def _tone(law: _LeafLaw) -> str:
        return f"{law.f_tone!r} * sin({law.w_tone!r} * t + {law.phase!r})"

    @property
    def linear(self) -> bool:
        """True when the exact discrete-time solution applies (linear, uncoupled, constant k)."""
        return all(e.name in ("none", "tonal_force") for e in self.effects)

    def applied_force(self, i: int, t, xp=math):
        """External force on leaf i (tonal_force); the portal sensor does not see it."""
        law = self.laws[i]
        if not law.f_tone:
            return 0.0 * t
        return eval(self._tone(law), {"sin": xp.sin, "t": t})  # noqa: S307 (our own text)

    def forces(self, z, v, t, xp=math):
        """(F_left, F_right) = -m a_leaf: floats with xp=math, arrays with xp=np."""
        names = {
            "tanh": xp.tanh,
            "sin": xp.sin,
            "copysign": xp.copysign,
            "abs": abs,
            "zl": z[0],
            "zr": z[1],
            "vl": v[0],
            "vr": v[1],
            "t": t,
        }
        return tuple(eval(code, names) for code in self._code)  # noqa: S307 (our own text)

    def fastest_rate_rad_s(self) -> float:
        """Largest linearised rate of the law (rad/s or 1/s), to size RK4 sub-steps."""
        rates = []
        for law in self.laws:
            k_max = law.k * (1.0 + max(0.0, law.dk_per_s * self.duration_s))
            rates.append(math.sqrt((k_max + law.k_stop + 2 * self.k_c) / law.m))
            rates.append((law.c + 2 * self.c_c + law.f_c / law.v_eps) / law.m)
        return max(rates)

    def rk4_stepper(self):
        """A compiled loop: RK4 over both leaves in plain floats with the law's text inlined."""
        fl, fr = self.expressions
        im0, im1 = 1.0 / self.laws[0].m, 1.0 / self.laws[1].m
        source = _RK4_TEMPLATE.format(FL=fl, FR=fr, IM0=repr(im0), IM1=repr(im1))
        names = {"tanh": math.tanh, "sin": math.sin, "copysign": math.copysign}
        exec(compile(source, "<rk4 force law>", "exec"), names)  # noqa: S102 (our own text)
        return names["rk4_run"]


# One RK4 step per sub-step; stage states are written into zl, vl, zr, vr, t so that the force
# law's text applies unchanged. Base acceleration `ab` is given at every half sub-step.
_RK4_TEMPLATE = """
def rk4_run(ab, n, n_sub, h, t0, zl, vl, zr, vr):
    hh = 0.5 * h
    h6 = h / 6.0
    out_zl = [zl] * n
    out_vl = [vl] * n
    out_zr = [zr] * n
    out_vr = [vr] * n
    j = 0
    for s in range(1, n):
        for _ in range(n_sub):
            Zl = zl; Vl = vl; Zr = zr; Vr = vr
            T = t0 + j * hh
            a0 = ab[j]; a1 = ab[j + 1]; a2 = ab[j + 2]
            t = T
            k1zl = vl; k1zr = vr
            k1vl = -a0 - ({FL}) * {IM0}
            k1vr = -a0 - ({FR}) * {IM1}
            t = T + hh
            zl = Zl + hh * k1zl; vl = Vl + hh * k1vl; zr = Zr + hh * k1zr; vr = Vr + hh * k1vr
            k2zl = vl; k2zr = vr
            k2vl = -a1 - ({FL}) * {IM0}
            k2vr = -a1 - ({FR}) * {IM1}
            zl = Zl + hh * k2zl; vl = Vl + hh * k2vl; zr = Zr + hh * k2zr; vr = Vr + hh * k2vr
            k3zl = vl; k3zr = vr
            k3vl = -a1 - ({FL}) * {IM0}
            k3vr = -a1 - ({FR}) * {IM1}
            t = T + h
            zl = Zl + h * k3zl; vl = Vl + h * k3vl; zr = Zr + h * k3zr; vr = Vr + h * k3vr
            k4zl = vl; k4zr = vr
            k4vl = -a2 - ({FL}) * {IM0}
            k4vr = -a2 - ({FR}) * {IM1}
            zl = Zl + h6 * (k1zl + 2.0 * (k2zl + k3zl) + k4zl)
            vl = Vl + h6 * (k1vl + 2.0 * (k2vl + k3vl) + k4vl)
            zr = Zr + h6 * (k1zr + 2.0 * (k2zr + k3zr) + k4zr)
            vr = Vr + h6 * (k1vr + 2.0 * (k2vr + k3vr) + k4vr)
            j += 2
        out_zl[s] = zl; out_vl[s] = vl; out_zr[s] = zr; out_vr[s] = vr
    return out_zl, out_vl, out_zr, out_vr
"""


@dataclass
class DoorResponse:
    """Leaf states at the sample times: z (m), z' (m/s), absolute y acceleration (m/s^2)."""

    z_m: dict[str, np.ndarray]
    v_m_per_s: dict[str, np.ndarray]
    accel_ms2: dict[str, np.ndarray]
    method: str
    n_substeps: int = 1


def respond(
    base_accel_ms2: np.ndarray,
    fs_hz: float,
    leaves: dict[str, LeafParams],
    effects: tuple[Effect, ...] = (),
    *,
    z0_m: dict[str, float] | None = None,
    v0_m_per_s: dict[str, float] | None = None,
    method: str = "auto",
    n_substeps: int | None = None,
    t0_s: float = 0.0,
    duration_s: float | None = None,
    upsample: int = UPSAMPLE,
) -> DoorResponse:
    """Both leaves' response to the portal y acceleration a_b sampled at fs_hz.

    The samples are taken as a band-limited signal: upsampled `upsample` times (polyphase FIR,
    which keeps the samples themselves) and held linearly in between, so the door sees the
    portal's spectrum up to 30 Hz within 0.3 % (plain first-order hold, upsample=1, would
    attenuate it by sinc^2(f / fs), 4.5 % at 30 Hz).
    method: 'auto' (exact when the law is linear, else RK4), 'exact' or 'rk4'.
    n_substeps: RK4 steps per sample (default: >= 4, more for stiff stops or friction).
    t0_s: time of the first sample in the force law's clock (drift, tonal force);
    duration_s: the span over which stiffness_drift acts (default: the input's length).
    """
    a_b = np.asarray(base_accel_ms2, dtype=np.float64)
    if a_b.ndim != 1 or a_b.size < 2:
        raise ParameterError(f"base_accel_ms2 must be 1-D with >= 2 samples, got shape {a_b.shape}")
    if not np.all(np.isfinite(a_b)):
        raise ParameterError("base_accel_ms2 holds NaN or inf")
    if not fs_hz > 0:
        raise ParameterError(f"fs_hz must be > 0, got {fs_hz}")
    law = ForceLaw(leaves, tuple(effects), duration_s or a_b.size / fs_hz)
    z0 = [float((z0_m or {}).get(leaf, 0.0)) for leaf in LEAVES]
    v0 = [float((v0_m_per_s or {}).get(leaf, 0.0)) for leaf in LEAVES]
    if method == "auto":
        method = "exact" if law.linear else "rk4"
    if int(upsample) != upsample or upsample < 1:
        raise ParameterError(f"upsample must be an integer >= 1, got {upsample}")
    up = int(upsample)
    fine, fs_fine = band_limited_upsample(a_b, up), fs_hz * up
    t_fine = t0_s + np.arange(fine.size) / fs_fine
    if method == "exact":
        if not law.linear:
            raise ParameterError(f"method 'exact' needs a linear law; effects {law.effects}")
        z, v = [], []
        for i, leaf_law in enumerate(law.laws):
            u = -fine + law.applied_force(i, t_fine, np) / leaf_law.m
            zi, vi = _exact_sdof(leaf_law.m, leaf_law.k, leaf_law.c, u, fs_fine, z0[i], v0[i])
            z.append(zi[::up])
            v.append(vi[::up])
        steps = up
    elif method == "rk4":
        if n_substeps is None:
            n_substeps = int(np.clip(math.ceil(law.fastest_rate_rad_s() / fs_hz), 4, 64))
        per_fine = max(1, math.ceil(n_substeps / up))
        z, v = _rk4(law, fine, fs_fine, per_fine, z0, v0, t0_s)
        z, v = [zi[::up] for zi in z], [vi[::up] for vi in v]
        steps = per_fine * up
    else:
        raise ParameterError(f"method must be 'auto', 'exact' or 'rk4', got {method!r}")
    t = t0_s + np.arange(a_b.size) / fs_hz
    f_left, f_right = law.forces(z, v, t, np)
    accel = {
        "left": -f_left / law.laws[0].m,
        "right": -f_right / law.laws[1].m,
    }
    return DoorResponse(
        dict(zip(LEAVES, z, strict=True)), dict(zip(LEAVES, v, strict=True)), accel, method, steps
    )


def band_limited_upsample(x: np.ndarray, up: int) -> np.ndarray:
    """(n - 1) up + 1 samples; x[i] stays at i * up (the FIR is a Nyquist filter)."""
    if up == 1:
        return x
    pad = min(64, x.size - 1)  # mirror the ends so the FIR sees no step to zero
    padded = np.pad(x, pad, mode="reflect")
    fine = scipy.signal.resample_poly(padded, up, 1)
    fine = fine[pad * up : pad * up + (x.size - 1) * up + 1].copy()
    fine[::up] = x  # exact already up to rounding; make it bit for bit
    return fine


def _exact_sdof(m, k, c, u, fs_hz, z0, v0):
    """Exact discrete-time z'' = u - (c z' + k z)/m with u piecewise linear between samples."""
    h = 1.0 / fs_hz
    a = np.array([[0.0, 1.0], [-k / m, -c / m]])
    b = np.array([0.0, 1.0])
    # expm([[A, B, 0], [0, 0, 1/h], [0, 0, 0]] h) holds Phi and the hold integrals of u_k, slope.
    big = np.zeros((4, 4))
    big[:2, :2] = a * h
    big[:2, 2] = b * h
    big[2, 3] = 1.0
    e = scipy.linalg.expm(big)
    phi, g_a, g_b = e[:2, :2], e[:2, 2], e[:2, 3]
    # x[k+1] = Phi x[k] + w[k], w[k] = (g_a - g_b) u[k] + g_b u[k+1]
    w = np.outer(u[:-1], g_a - g_b) + np.outer(u[1:], g_b)
    lam, vec = np.linalg.eig(phi)
    if np.linalg.cond(vec) > 1e8:  # (near) critical damping: defective Phi, plain recursion
        x = np.empty((u.size, 2))
        x[0] = (z0, v0)
        for i in range(u.size - 1):
            x[i + 1] = phi @ x[i] + w[i]
        return x[:, 0], x[:, 1]
    inv = np.linalg.inv(vec)
    q_in = np.empty((u.size, 2), dtype=complex)
    q_in[0] = inv @ np.array([z0, v0])
    q_in[1:] = w @ inv.T
    q = np.column_stack([scipy.signal.lfilter([1.0], [1.0, -lam[j]], q_in[:, j]) for j in range(2)])
    x = (q @ vec.T).real
    return x[:, 0].copy(), x[:, 1].copy()


def _rk4(law: ForceLaw, a_b: np.ndarray, fs_hz: float, n_sub: int, z0, v0, t0_s: float):
    """Fixed-step RK4 over both leaves in plain floats; a_b linearly interpolated."""
    n = a_b.size
    # base acceleration at every half sub-step (RK4 evaluates at t, t + h/2, t + h)
    fine_t = np.arange(2 * n_sub * (n - 1) + 1) / (2 * n_sub)
    ab = np.interp(fine_t, np.arange(n), a_b).tolist()
    zl, vl, zr, vr = law.rk4_stepper()(
        ab, n, n_sub, 1.0 / (fs_hz * n_sub), t0_s, z0[0], v0[0], z0[1], v0[1]
    )
    return [np.array(zl), np.array(zr)], [np.array(vl), np.array(vr)]
