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

import functools
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.signal

from busdoor_ros.core import effects, thesis
from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.sim import rk4

LEAVES = ("left", "right")
UPSAMPLE = 4  # band-limited interpolation of the portal input before integration
# ... and at least to this rate (4 x 256 Hz): the hold between fine samples attenuates the
# input by sinc^2(f / fs_fine); 4 x 30 Hz would take 2.1 % off a 10 Hz door's input and
# make the sampled transmissibility read zeta 2.4 % high (measured, issue 23)
MIN_HOLD_HZ = 1024.0


@dataclass(frozen=True)
class LeafParams:
    """Linear SDOF of one leaf relative to the portal (thesis ch. 3.2, 5.1, 5.2)."""

    m_kg: float = thesis.LEAF_MASS_KG
    k_n_per_m: float = thesis.LEAF_STIFFNESS_N_PER_M
    c_ns_per_m: float = thesis.LEAF_DAMPING_NS_PER_M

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
    def from_modal(cls, f0_hz: float, zeta: float,
                   m_kg: float = thesis.LEAF_MASS_KG) -> LeafParams:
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
        full = effects.spec(self.name).complete(dict(self.params))
        bad = [leaf for leaf in self.leaves if leaf not in LEAVES]
        if bad:
            raise ParameterError(f"effect {self.name!r}: unknown leaf/leaves {bad}; use {LEAVES}")
        object.__setattr__(self, "params", full)
        object.__setattr__(self, "leaves", tuple(self.leaves))

    @property
    def spec(self) -> effects.EffectSpec:
        return effects.spec(self.name)


@dataclass(frozen=True)
class _LeafLaw:
    """Linear coefficients of one leaf; the effects' terms come from the registry."""

    m: float
    k: float
    c: float


class ForceLaw:
    """F(z, z', t) of both leaves: the door dynamics, in one place.

    The law is written once, as one expression per leaf in the symbols zl, vl, zr, vr, t: the
    linear spring and damper plus the `force_text` of every force effect switched on (the effect
    registry, busdoor_ros.core.effects) in registry order, coefficients as literals. The same
    text is evaluated on numpy arrays for the outputs and inlined into the compiled RK4 loop
    (busdoor_ros.core.sim.rk4, its numbers as arguments), so both see one law:

        F_i = k_i z_i + c_i z_i' + sum of the effects' terms on leaf i

    Measurement effects are not part of the door's law (the simulator's sensor model applies
    them); they are ignored here.
    """

    def __init__(
        self, leaves: dict[str, LeafParams], effects_on: tuple[Effect, ...], duration_s: float,
        extra_force: tuple[str, str] = (),
    ):
        """extra_force: one more term per leaf (text in zl, vl, zr, vr, t), e.g. a term found by
        the gap's discovery; the law is then integrated by RK4."""
        self.extra_force = tuple(extra_force)
        missing = [leaf for leaf in LEAVES if leaf not in leaves]
        if missing:
            raise ParameterError(f"leaves: missing {missing}; need {LEAVES}")
        # registry order: one order of the terms' sum whatever the caller's (the RK4 loop's)
        self.effects = tuple(sorted((e for e in effects_on if e.spec.kind == "force"),
                                    key=lambda e: effects.EFFECT_NAMES.index(e.name)))
        self.duration_s = float(duration_s)
        names = [e.name for e in effects_on if e.name != "none"]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ParameterError(f"effects: {dup} given more than once")
        self.laws = tuple(
            _LeafLaw(leaves[leaf].m_kg, leaves[leaf].k_n_per_m, leaves[leaf].c_ns_per_m)
            for leaf in LEAVES
        )
        self.expressions = self._expressions()
        self._code = [
            compile(e, f"<force law {leaf}>", "eval")
            for e, leaf in zip(self.expressions, LEAVES, strict=True)
        ]

    def _terms(self, i: int) -> list[Effect]:
        leaf = LEAVES[i]
        return [e for e in self.effects if e.spec.between_leaves or leaf in e.leaves]

    def _leaf_term(self, i: int) -> effects.LeafTerm:
        own, other = (("zl", "vl"), ("zr", "vr"))[i], (("zr", "vr"), ("zl", "vl"))[i]
        return effects.LeafTerm(own[0], own[1], other[0], other[1], ("", "-")[i],
                                self.laws[i].k, self.duration_s)

    def _law_terms(self, i: int, every: bool = False) -> list[tuple[str, bool]]:
        """(text, on) of each term of leaf i's law, in the order they are summed. every: also
        each force effect that is off, at its weakest parameters (the compiled loop's law puts
        zeros in its numbers), except the coupling between leaves: its 0 times a diverging other
        leaf would carry that leaf's inf over as NaN."""
        law, sym = self.laws[i], self._leaf_term(i)
        on = {e.name: e for e in self._terms(i)}
        terms = [(f"{law.k!r} * {sym.z}", True), (f"{law.c!r} * {sym.v}", True)]
        for spec in effects.of_kind("force"):
            if spec.name in on:
                terms.append((spec.force_text(on[spec.name].params, sym), True))
            elif every and not spec.between_leaves:
                terms.append((spec.force_text(spec.complete(spec.weak_params()), sym), False))
        if self.extra_force and self.extra_force[i]:
            terms.append((f"({self.extra_force[i]})", True))
        return terms

    def _expressions(self) -> tuple[str, str]:
        return tuple(" + ".join(text for text, _ in self._law_terms(i)) for i in range(2))

    @property
    def linear(self) -> bool:
        """True when the exact discrete-time solution applies (LTI: the exact effects and those
        with constant stiffness / damping matrices, e.g. coupled leaves)."""
        return not any(self.extra_force) and all(
            e.spec.exact or e.spec.lti is not None for e in self.effects)

    def coupling_matrices(self):
        """(M, K, C) 2 x 2 of both leaves with the LTI effects' matrices, None when uncoupled."""
        lti = [e for e in self.effects if e.spec.lti is not None]
        if not lti:
            return None
        m = np.diag([law.m for law in self.laws])
        k = np.diag([law.k for law in self.laws])
        c = np.diag([law.c for law in self.laws])
        for e in lti:
            dk, dc = e.spec.lti(e.params)
            k, c = k + np.asarray(dk), c + np.asarray(dc)
        return m, k, c

    def applied_force(self, i: int, t, xp=math):
        """External force on leaf i (the exact effects' applied_text); the portal does not see
        it."""
        texts = [e.spec.applied_text(e.params) for e in self._terms(i) if e.spec.applied_text]
        if not texts:
            return 0.0 * t
        return eval(" + ".join(texts), {"sin": xp.sin, "t": t})  # noqa: S307 (our own text)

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
        for i, law in enumerate(self.laws):
            k, c = law.k, law.c
            for e in self._terms(i):
                dk, dc = e.spec.rate(e.params, law.k, law.c)
                k, c = k + dk, c + dc
            rates.append(math.sqrt(k / law.m))
            rates.append(c / law.m)
        return max(rates)

    def rk4_stepper(self):
        """RK4 over both leaves in floats, compiled (numba) once for every law of the registry:
        the loop's law holds every force effect of one leaf on both leaves (`_law_terms`,
        every), its numbers an argument array with zeros for the effects off, so each such term
        adds an exact 0 (tested) and every fit shares one machine-code loop (two: with and
        without the coupling); a discovered term (extra_force) makes a loop of its own."""
        values = [1.0 / self.laws[0].m, 1.0 / self.laws[1].m]
        texts = []
        for i in range(2):
            terms = []
            for text, on in self._law_terms(i, every=True):
                n = len(values)
                terms.append(rk4.numbers_as_arguments(text, values))
                if not on:
                    values[n:] = [0.0] * (len(values) - n)
            texts.append(" + ".join(terms))
        run, p = rk4.compiled(*texts), np.array(values)
        return lambda *args: run(*args, p)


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
    upsample: int | None = None,
    extra_force: tuple[str, str] = (),
    force_n: dict[str, np.ndarray] | None = None,
) -> DoorResponse:
    """Both leaves' response to the portal y acceleration a_b sampled at fs_hz.

    The samples are taken as a band-limited signal: upsampled `upsample` times (polyphase FIR,
    which keeps the samples themselves) and held linearly in between, so the door sees the
    portal's spectrum up to 30 Hz within 0.3 % (plain first-order hold, upsample=1, would
    attenuate it by sinc^2(f / fs), 4.5 % at 30 Hz); upsample None: UPSAMPLE, or more so that
    the hold runs at MIN_HOLD_HZ or faster (low rates).
    method: 'auto' (exact when the law is linear, else RK4), 'exact' or 'rk4'.
    n_substeps: RK4 steps per sample (default: >= 4, more for stiff stops or friction).
    t0_s: time of the first sample in the force law's clock (drift, tonal force);
    duration_s: the span over which stiffness_drift acts (default: the input's length).
    force_n: per leaf an external force (N) at the same samples that the portal does not see
      (wind, passengers, the latch: unmeasured forcing); band-limited like the portal.
    """
    a_b = np.asarray(base_accel_ms2, dtype=np.float64)
    if a_b.ndim != 1 or a_b.size < 2:
        raise ParameterError(f"base_accel_ms2 must be 1-D with >= 2 samples, got shape {a_b.shape}")
    if not np.all(np.isfinite(a_b)):
        raise ParameterError("base_accel_ms2 holds NaN or inf")
    if not fs_hz > 0:
        raise ParameterError(f"fs_hz must be > 0, got {fs_hz}")
    law = ForceLaw(leaves, tuple(effects), duration_s or a_b.size / fs_hz, extra_force)
    z0 = [float((z0_m or {}).get(leaf, 0.0)) for leaf in LEAVES]
    v0 = [float((v0_m_per_s or {}).get(leaf, 0.0)) for leaf in LEAVES]
    if method == "auto":
        method = "exact" if law.linear else "rk4"
    if upsample is None:
        upsample = max(UPSAMPLE, math.ceil(MIN_HOLD_HZ / fs_hz))
    if int(upsample) != upsample or upsample < 1:
        raise ParameterError(f"upsample must be an integer >= 1, got {upsample}")
    up = int(upsample)
    fine, fs_fine = band_limited_upsample(a_b, up), fs_hz * up
    t_fine = t0_s + np.arange(fine.size) / fs_fine
    forced = _unmeasured(force_n, a_b.size)
    # a force F on a leaf moves it as the portal's -F / m would (m z'' = -m a_b - F(z) + F_d)
    base = [fine - band_limited_upsample(forced[i], up) / leaf_law.m if force_n else fine
            for i, leaf_law in enumerate(law.laws)]
    if method == "exact":
        if not law.linear:
            raise ParameterError(f"method 'exact' needs a linear law; effects {law.effects}")
        z, v = [], []
        u = [-base[i] + law.applied_force(i, t_fine, np) / leaf_law.m
             for i, leaf_law in enumerate(law.laws)]
        if law.coupling_matrices() is None:
            for i, leaf_law in enumerate(law.laws):
                zi, vi = _exact_sdof(leaf_law.m, leaf_law.k, leaf_law.c, u[i], fs_fine, z0[i],
                                     v0[i])
                z.append(zi[::up])
                v.append(vi[::up])
        else:
            m, k, c = law.coupling_matrices()
            zz, vv = _exact_mdof(m, k, c, np.column_stack(u), fs_fine, z0, v0)
            z, v = [zz[::up, i].copy() for i in range(2)], [vv[::up, i].copy() for i in range(2)]
        steps = up
    elif method == "rk4":
        if n_substeps is None:
            n_substeps = int(np.clip(math.ceil(law.fastest_rate_rad_s() / fs_hz), 4, 64))
        per_fine = max(1, math.ceil(n_substeps / up))
        z, v = _rk4(law, base, fs_fine, per_fine, z0, v0, t0_s)
        z, v = [zi[::up] for zi in z], [vi[::up] for vi in v]
        steps = per_fine * up
    else:
        raise ParameterError(f"method must be 'auto', 'exact' or 'rk4', got {method!r}")
    t = t0_s + np.arange(a_b.size) / fs_hz
    f_left, f_right = law.forces(z, v, t, np)
    accel = {
        "left": (forced[0] - f_left) / law.laws[0].m,
        "right": (forced[1] - f_right) / law.laws[1].m,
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


def _expm(big: np.ndarray) -> np.ndarray:
    """scipy.linalg.expm, memoised: the gap fitter simulates one model over several blocks."""
    return _expm_cached(big.shape[0], big.tobytes()).copy()


@functools.lru_cache(maxsize=256)
def _expm_cached(n: int, raw: bytes) -> np.ndarray:
    return scipy.linalg.expm(np.frombuffer(raw, dtype=np.float64).reshape(n, n))


def _exact_mdof(m, k, c, u, fs_hz, z0, v0):
    """Exact discrete-time M z'' + C z' + K z = M u of both leaves (coupled), u (n, 2) piecewise
    linear between samples: the first-order hold of _exact_sdof with 2 x 2 matrices."""
    h = 1.0 / fs_hz
    n_dof = k.shape[0]
    minv = np.linalg.inv(m)
    a = np.block([[np.zeros((n_dof, n_dof)), np.eye(n_dof)], [-minv @ k, -minv @ c]])
    b = np.vstack([np.zeros((n_dof, n_dof)), np.eye(n_dof)])
    ns = 2 * n_dof
    big = np.zeros((ns + 2 * n_dof, ns + 2 * n_dof))
    big[:ns, :ns] = a * h
    big[:ns, ns:ns + n_dof] = b * h
    big[ns:ns + n_dof, ns + n_dof:] = np.eye(n_dof)
    e = _expm(big)
    phi, g_a, g_b = e[:ns, :ns], e[:ns, ns:ns + n_dof], e[:ns, ns + n_dof:]
    w = u[:-1] @ (g_a - g_b).T + u[1:] @ g_b.T
    lam, vec = np.linalg.eig(phi)
    inv = np.linalg.inv(vec)
    q_in = np.empty((u.shape[0], ns), dtype=complex)
    q_in[0] = inv @ np.concatenate([z0, v0])
    q_in[1:] = w @ inv.T
    q = np.column_stack([scipy.signal.lfilter([1.0], [1.0, -lam[j]], q_in[:, j])
                         for j in range(ns)])
    x = (q @ vec.T).real
    return x[:, :n_dof], x[:, n_dof:]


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
    e = _expm(big)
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


def _unmeasured(force_n: dict | None, n: int) -> list[np.ndarray]:
    """The unmeasured force on each leaf (N), zeros where none is given."""
    force_n = force_n or {}
    bad = sorted(set(force_n) - set(LEAVES))
    if bad:
        raise ParameterError(f"force_n: unknown leaves {bad}; choose from {LEAVES}")
    out = []
    for leaf in LEAVES:
        f = np.zeros(n) if leaf not in force_n else np.asarray(force_n[leaf], dtype=np.float64)
        if f.shape != (n,) or not np.all(np.isfinite(f)):
            raise ParameterError(f"force_n[{leaf!r}] must be {n} finite samples, got {f.shape}")
        out.append(f)
    return out


def _rk4(law: ForceLaw, a_b: list[np.ndarray], fs_hz: float, n_sub: int, z0, v0, t0_s: float):
    """Fixed-step RK4 over both leaves in plain floats; each leaf's base linearly
    interpolated."""
    n = a_b[0].size
    # base acceleration at every half sub-step (RK4 evaluates at t, t + h/2, t + h)
    fine_t = np.arange(2 * n_sub * (n - 1) + 1) / (2 * n_sub)
    abl, abr = (np.interp(fine_t, np.arange(n), a) for a in a_b)
    zl, vl, zr, vr = law.rk4_stepper()(
        abl, abr, n, n_sub, 1.0 / (fs_hz * n_sub), float(t0_s), float(z0[0]), float(v0[0]),
        float(z0[1]), float(v0[1])
    )
    return [zl, zr], [vl, vr]
