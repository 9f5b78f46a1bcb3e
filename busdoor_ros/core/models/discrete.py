"""Exact discrete-time simulation of a LinearModel: matrix exponential with ZOH or FOH input.

x_{k+1} = Phi x_k + Ga u_k + Gb u_{k+1} with Phi = e^{A h} and, from one block exponential
(Van Loan / Franklin-Powell),
    exp([[A, B, 0], [0, 0, I/h], [0, 0, 0]] h) = [[Phi, G1, G2], ...]
    G1 = int_0^h e^{A s} ds B,   G2 = int_0^h e^{A (h-s)} (s/h) ds B.
ZOH (input held over the step): Ga = G1, Gb = 0.  FOH (input linear between samples, exact for
piecewise-linear input): Ga = G1 - G2, Gb = G2. The exponential is computed by scipy's
scaling-and-squaring Pade, so stiff or heavily damped parameters stay exact and stable (|eig
Phi| < 1); no step-size limit as with an explicit integrator.

For speed the recursion is lifted over blocks of L samples: states inside a block are
Phi^j x_start plus lower-triangular block-Toeplitz maps of the inputs, computed as matrix
products; the block starts' own recursion is lifted the same way over groups of G blocks, so
the Python loop runs once per L*G = 1024 samples. Every step is still the exact recursion.
A Stream carries (x, last input) across calls, so feeding a signal in chunks gives the batch
result (to rounding).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from busdoor_ros.core.errors import ParameterError
from busdoor_ros.core.models.linear import LinearModel

HOLDS = ("zoh", "foh")
_BLOCK = 32  # samples per lifted block
_GROUP = 32  # blocks per group in the second level (the block starts' own recursion)


@dataclass(frozen=True)
class Discretization:
    """x_{k+1} = Phi x_k + Ga u_k + Gb u_{k+1};  y_k = Cy x_k + Dy u_k."""

    dt_s: float
    hold: str
    Phi: np.ndarray
    Ga: np.ndarray
    Gb: np.ndarray
    Cy: np.ndarray
    Dy: np.ndarray
    powers: np.ndarray  # (L+1, ns, ns): Phi^0 .. Phi^L
    P: np.ndarray  # (L ns, ns): Phi^1 .. Phi^L stacked, block-start state -> the block's states
    T: np.ndarray  # (m, 2L, L ns): per input channel, [u_prev; u] of a block -> forced states
    group_powers: np.ndarray  # (G+1, ns, ns): (Phi^L)^0 .. (Phi^L)^G
    Pg: np.ndarray  # (G ns, ns): a group's first block start -> its next G block starts
    Tg: np.ndarray  # (G ns, G ns): the blocks' end-of-block forced states -> block starts

    @property
    def block(self) -> int:
        return self.powers.shape[0] - 1


def discretize(model: LinearModel, dt_s: float, hold: str = "foh") -> Discretization:
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise ParameterError(f"discretize: dt must be > 0 s, got {dt_s}")
    if hold not in HOLDS:
        raise ParameterError(f"discretize: hold {hold!r} is not one of {HOLDS}")
    A, B, Cy, Dy = model.state_space()
    ns, m = B.shape
    E = np.zeros((ns + 2 * m, ns + 2 * m))
    E[:ns, :ns] = A * dt_s
    E[:ns, ns : ns + m] = B * dt_s
    E[ns : ns + m, ns + m :] = np.eye(m)
    F = scipy.linalg.expm(E)
    Phi, G1, G2 = F[:ns, :ns], F[:ns, ns : ns + m], F[:ns, ns + m :]
    Ga, Gb = (G1, np.zeros_like(G1)) if hold == "zoh" else (G1 - G2, G2)
    L = _BLOCK
    powers = np.empty((L + 1, ns, ns))
    powers[0] = np.eye(ns)
    for j in range(1, L + 1):
        powers[j] = Phi @ powers[j - 1]
    # Inside a block starting after state x_s: x_{s+j} = Phi^j x_s + sum_{i=1..j} Phi^(j-i)
    # (Ga u_{s+i-1} + Gb u_{s+i}), j = 1..L. Per channel c, rows i-1 (u_prev) and L+i-1 (u)
    # map to the states of columns (j-1) ns .. j ns.
    T = np.zeros((m, 2 * L, L, ns))
    for j in range(1, L + 1):
        for i in range(1, j + 1):
            T[:, i - 1, j - 1] = (powers[j - i] @ Ga).T
            T[:, L + i - 1, j - 1] = (powers[j - i] @ Gb).T
    P = powers[1:].reshape(L * ns, ns)
    # Second level, the same lifting one floor up: block starts s_{b+1} = Phi^L s_b + g_b.
    G = _GROUP
    group_powers = np.empty((G + 1, ns, ns))
    group_powers[0] = np.eye(ns)
    for j in range(1, G + 1):
        group_powers[j] = powers[L] @ group_powers[j - 1]
    Tg = np.zeros((G, ns, G, ns))  # (j-1, i) = (Phi^L)^(j-1-i): g_i -> s_j, j = 1..G
    for j in range(1, G + 1):
        for i in range(j):
            Tg[j - 1, :, i] = group_powers[j - 1 - i]
    return Discretization(
        dt_s,
        hold,
        Phi,
        Ga,
        Gb,
        Cy,
        Dy,
        powers,
        P,
        T.reshape(m, 2 * L, L * ns),
        group_powers,
        group_powers[1:].reshape(G * ns, ns),
        Tg.reshape(G * ns, G * ns),
    )


class Stream:
    """Streaming simulation with carried state; outputs [x, x', absolute x''] per sample.

    x0: initial state [u0, v0] at the first sample. Inputs per sample: [f, a_b].
    """

    def __init__(self, disc: Discretization, x0: np.ndarray | None = None) -> None:
        self.disc = disc
        ns = disc.Phi.shape[0]
        self.x = np.zeros(ns) if x0 is None else np.asarray(x0, dtype=float).copy()
        if self.x.shape != (ns,):
            raise ParameterError(
                f"stream: initial state must have {ns} entries, got {self.x.shape}"
            )
        self.u_prev: np.ndarray | None = None  # input of the last processed sample
        self.n_samples = 0

    def reset_model(self, disc: Discretization) -> None:
        """Switch to new matrices (same state size), keeping state and last input: the twin."""
        if disc.Phi.shape != self.disc.Phi.shape:
            raise ParameterError("stream: a new model must have the same number of coordinates")
        self.disc = disc

    def process(self, inputs: np.ndarray) -> np.ndarray:
        """(N, m) inputs -> (N, n_out) outputs for the next N samples."""
        d = self.disc
        U = np.asarray(inputs, dtype=float)
        if U.ndim == 1:
            U = U[:, None]
        N, m = U.shape
        ns = d.Phi.shape[0]
        if m != d.Ga.shape[1]:
            raise ParameterError(f"stream: expected {d.Ga.shape[1]} input channels, got {m}")
        if N == 0:
            return np.zeros((0, d.Cy.shape[0]))
        X = np.empty((N, ns))
        start = 0
        if self.u_prev is None:  # the first sample is the initial state itself
            X[0] = self.x
            self.u_prev = U[0]
            start = 1
        if N - start == 1:  # the node's case: one sample per message
            self.x = d.Phi @ self.x + d.Ga @ self.u_prev + d.Gb @ U[start]
            X[start] = self.x
        elif start < N:
            X[start:] = self._lifted(U[start:], np.vstack([self.u_prev, U[start:-1]]))
            self.x = X[-1].copy()
        self.u_prev = U[-1].copy()
        self.n_samples += N
        # Cy = [I; A_acc]: the state is the first outputs, only the accelerations need products
        Y = np.empty((N, d.Cy.shape[0]))
        Y[:, :ns] = X
        Y[:, ns:] = X @ d.Cy[ns:].T + U @ d.Dy[ns:].T
        return Y

    def step(self, u: np.ndarray) -> np.ndarray:
        """One sample (the node's case): process(u[None])[0] with less overhead."""
        d = self.disc
        if self.u_prev is None:
            self.u_prev = u
        else:
            self.x = d.Phi @ self.x + d.Ga @ self.u_prev + d.Gb @ u
            self.u_prev = u
        self.n_samples += 1
        return d.Cy @ self.x + d.Dy @ u

    def _lifted(self, U: np.ndarray, Uprev: np.ndarray) -> np.ndarray:
        d = self.disc
        L = d.block
        N, m = U.shape
        ns = d.Phi.shape[0]
        nb = -(-N // L)
        pad = nb * L - N
        forced = np.zeros((nb, L * ns))
        for c in range(m):  # channel by channel, skipping silent ones (no force in base mode)
            if not (np.any(U[:, c]) or np.any(Uprev[:, c])):
                continue
            both = np.hstack(
                [
                    np.concatenate([Uprev[:, c], np.zeros(pad)]).reshape(nb, L),
                    np.concatenate([U[:, c], np.zeros(pad)]).reshape(nb, L),
                ]
            )
            forced += both @ d.T[c]
        forced = forced.reshape(nb, L, ns)
        starts = self._block_starts(forced[:, -1])
        # powers[1..L] map a block-start state to the block's L states.
        X = (starts @ d.P.T).reshape(nb, L, ns) + forced
        return X.reshape(nb * L, ns)[:N]

    def _block_starts(self, g: np.ndarray) -> np.ndarray:
        """s_0 = x, s_{b+1} = Phi^L s_b + g_b for all b, lifted over groups of G blocks."""
        d = self.disc
        nb, ns = g.shape
        G = d.group_powers.shape[0] - 1
        ng = -(-nb // G)
        gp = np.vstack([g, np.zeros((ng * G - nb, ns))]).reshape(ng, G * ns)
        forced = gp @ d.Tg.T  # (ng, G ns): s_{b0+j} - (Phi^L)^j s_{b0}, j = 1..G
        heads = np.empty((ng, ns))
        x = self.x
        PhiLG = d.group_powers[G]
        for k in range(ng):
            heads[k] = x
            x = PhiLG @ x + forced[k, -ns:]
        after = (heads @ d.Pg.T + forced).reshape(ng, G, ns)  # s_{b0+1} .. s_{b0+G}
        starts = np.concatenate([heads[:, None, :], after[:, :-1]], axis=1)
        return starts.reshape(ng * G, ns)[:nb]


@dataclass(frozen=True)
class Simulation:
    """Samples of a simulated model: u, v relative to the base, a absolute (n_t, n_coords)."""

    time_s: np.ndarray
    u: np.ndarray
    v: np.ndarray
    a: np.ndarray
    coords: tuple[str, ...]


def simulate(
    model: LinearModel,
    time_s: np.ndarray,
    force_n: np.ndarray | None = None,
    base_ms2: np.ndarray | None = None,
    u0=None,
    v0=None,
    hold: str = "foh",
) -> Simulation:
    """Simulate at uniformly spaced time_s with force signal f (N) and base acceleration (m/s^2)."""
    t = np.asarray(time_s, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ParameterError("simulate: need at least two sample times")
    steps = np.diff(t)
    dt = float(np.mean(steps))
    if not np.allclose(steps, dt, rtol=1e-6, atol=0):
        raise ParameterError("simulate: sample times must be uniformly spaced")
    n = model.n
    U = np.zeros((t.size, 2))
    for col, sig, name in ((0, force_n, "force"), (1, base_ms2, "base acceleration")):
        if sig is not None:
            sig = np.asarray(sig, dtype=float)
            if sig.shape != t.shape:
                raise ParameterError(f"simulate: {name} has {sig.shape}, expected {t.shape}")
            U[:, col] = sig
    x0 = np.concatenate([_vec(u0, n, "u0"), _vec(v0, n, "v0")])
    Y = Stream(discretize(model, dt, hold), x0).process(U)
    return Simulation(t, Y[:, :n], Y[:, n : 2 * n], Y[:, 2 * n :], model.coords)


def _vec(value, n: int, name: str) -> np.ndarray:
    if value is None:
        return np.zeros(n)
    v = np.asarray(value, dtype=float).ravel()
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ParameterError(f"simulate: {name} must be {n} finite numbers, got {value}")
    return v
