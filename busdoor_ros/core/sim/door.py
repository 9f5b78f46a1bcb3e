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
    """F(z, z', t) for both leaves: the door dynamics, in one place.

    `forces` works on floats (math) and on numpy arrays (np) alike, so the RK4 integrator and the
    output stage evaluate the very same expression.
    """

    def __init__(
        self, leaves: dict[str, LeafParams], effects: tuple[Effect, ...], duration_s: float
    ):
        missing = [leaf for leaf in LEAVES if leaf not in leaves]
        if missing:
            raise ParameterError(f"leaves: missing {missing}; need {LEAVES}")
        self.effects = tuple(effects)
        self.duration_s = float(duration_s)
        coef = {
            leaf: dict(m=p.m_kg, k=p.k_n_per_m, c=p.c_ns_per_m) for leaf, p in leaves.items()
        }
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
                    c["dk_per_s"] = p["dk_rel"] / duration_s
                elif effect.name == "tonal_force":
                    c["f_tone"], c["phase"] = p["f_n"], p["phase_rad"]
                    c["w_tone"] = 2 * math.pi * p["freq_hz"]
        self.laws = tuple(_LeafLaw(**coef[leaf]) for leaf in LEAVES)

    @property
    def linear(self) -> bool:
        """True when the exact discrete-time solution applies (linear, uncoupled, constant k)."""
        return all(e.name in ("none", "tonal_force") for e in self.effects)

    def applied_force(self, i: int, t, xp=math):
        """External force on leaf i (tonal_force); the portal sensor does not see it."""
        law = self.laws[i]
        if not law.f_tone:
            return 0.0 * t
        return law.f_tone * xp.sin(law.w_tone * t + law.phase)

    def forces(self, z, v, t, xp=math):
        """(F_left, F_right): internal forces plus minus the applied force, F = -m a_leaf."""
        out = []
        for i, law in enumerate(self.laws):
            zi, vi = z[i], v[i]
            k = law.k * (1.0 + law.dk_per_s * t) if law.dk_per_s else law.k
            f = k * zi + law.c * vi
            if law.k3:
                f = f + law.k3 * zi * zi * zi
            if law.f_c:
                f = f + law.f_c * xp.tanh(vi / law.v_eps)
            if law.k_stop:
                pen = abs(zi) - law.gap
                f = f + law.k_stop * xp.copysign(0.5 * (pen + abs(pen)), zi)
            if law.f_tone:
                f = f - law.f_tone * xp.sin(law.w_tone * t + law.phase)
            out.append(f)
        if self.k_c or self.c_c:
            fc = self.k_c * (z[0] - z[1]) + self.c_c * (v[0] - v[1])
            out = [out[0] + fc, out[1] - fc]
        return out[0], out[1]

    def fastest_rate_rad_s(self) -> float:
        """Largest linearised rate of the law (rad/s or 1/s), to size RK4 sub-steps."""
        rates = []
        for law in self.laws:
            k_max = law.k * (1.0 + max(0.0, law.dk_per_s * self.duration_s))
            rates.append(math.sqrt((k_max + law.k_stop + 2 * self.k_c) / law.m))
            rates.append((law.c + 2 * self.c_c + law.f_c / law.v_eps) / law.m)
        return max(rates)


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
            n_substeps = int(np.clip(math.ceil(law.fastest_rate_rad_s() / (0.5 * fs_hz)), 4, 64))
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
    q = np.column_stack(
        [scipy.signal.lfilter([1.0], [1.0, -lam[j]], q_in[:, j]) for j in range(2)]
    )
    x = (q @ vec.T).real
    return x[:, 0].copy(), x[:, 1].copy()


def _rk4(law: ForceLaw, a_b: np.ndarray, fs_hz: float, n_sub: int, z0, v0, t0_s: float):
    """Fixed-step RK4 over both leaves in plain floats; a_b linearly interpolated."""
    n = a_b.size
    h = 1.0 / (fs_hz * n_sub)
    # base acceleration at every half sub-step (RK4 evaluates at t, t + h/2, t + h)
    fine_t = np.arange(2 * n_sub * (n - 1) + 1) / (2 * n_sub * fs_hz)
    ab = np.interp(fine_t, np.arange(n) / fs_hz, a_b).tolist()
    m0, m1 = law.laws[0].m, law.laws[1].m
    forces = law.forces
    z = np.empty((2, n))
    v = np.empty((2, n))
    zl, zr = z0
    vl, vr = v0
    z[:, 0] = z0
    v[:, 0] = v0
    hh = 0.5 * h
    j = 0  # index into the half-step grid
    for s in range(1, n):
        for _ in range(n_sub):
            t = t0_s + j * hh
            a0, a1, a2 = ab[j], ab[j + 1], ab[j + 2]
            f_l, f_r = forces((zl, zr), (vl, vr), t)
            k1zl, k1vl, k1zr, k1vr = vl, -a0 - f_l / m0, vr, -a0 - f_r / m1
            f_l, f_r = forces(
                (zl + hh * k1zl, zr + hh * k1zr), (vl + hh * k1vl, vr + hh * k1vr), t + hh
            )
            k2zl, k2vl = vl + hh * k1vl, -a1 - f_l / m0
            k2zr, k2vr = vr + hh * k1vr, -a1 - f_r / m1
            f_l, f_r = forces(
                (zl + hh * k2zl, zr + hh * k2zr), (vl + hh * k2vl, vr + hh * k2vr), t + hh
            )
            k3zl, k3vl = vl + hh * k2vl, -a1 - f_l / m0
            k3zr, k3vr = vr + hh * k2vr, -a1 - f_r / m1
            f_l, f_r = forces(
                (zl + h * k3zl, zr + h * k3zr), (vl + h * k3vl, vr + h * k3vr), t + h
            )
            k4zl, k4vl = vl + h * k3vl, -a2 - f_l / m0
            k4zr, k4vr = vr + h * k3vr, -a2 - f_r / m1
            zl += h / 6 * (k1zl + 2 * k2zl + 2 * k3zl + k4zl)
            vl += h / 6 * (k1vl + 2 * k2vl + 2 * k3vl + k4vl)
            zr += h / 6 * (k1zr + 2 * k2zr + 2 * k3zr + k4zr)
            vr += h / 6 * (k1vr + 2 * k2vr + 2 * k3vr + k4vr)
            j += 2
        z[0, s], z[1, s], v[0, s], v[1, s] = zl, zr, vl, vr
    return [z[0], z[1]], [v[0], v[1]]
