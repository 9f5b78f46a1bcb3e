"""One general linear model M x'' + C x' + K x = b_f f(t) - M r a_b(t), and its modal properties.

x are displacements relative to the base (the portal / door frame); f(t) is a scalar force
signal applied along the force pattern b_f (N per unit signal); a_b(t) is the base
acceleration (m/s^2) acting on the coordinates selected by the influence vector r (1 where a
coordinate moves with the base, 0 where the base does not move it). The accelerometer on the
door measures the absolute acceleration x'' + r a_b = M^-1 (b_f f - C x' - K x).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from busdoor_ros.core.errors import ParameterError

_SYM_RTOL = 1e-12


@dataclass(frozen=True)
class LinearModel:
    """M, C, K (n x n; kg, N s/m, N/m) over named coordinates, plus force and base patterns."""

    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    coords: tuple[str, ...]
    force_pattern: np.ndarray = None  # (n,), default: the first coordinate
    base_influence: np.ndarray = None  # (n,), default: every coordinate moves with the base
    kind: str = "linear"
    params: dict = field(default_factory=dict)  # the physical parameters it was built from

    def __post_init__(self) -> None:
        n = len(self.coords)
        if n == 0:
            raise ParameterError("model: needs at least one coordinate")
        for name in ("M", "C", "K"):
            value = np.array(getattr(self, name), dtype=np.float64, ndmin=2)
            if value.shape != (n, n):
                raise ParameterError(
                    f"model: {name} has shape {value.shape}, expected ({n}, {n}) for "
                    f"coordinates {list(self.coords)}"
                )
            if not np.all(np.isfinite(value)):
                raise ParameterError(f"model: {name} has a NaN or infinite entry")
            if not np.allclose(value, value.T, rtol=_SYM_RTOL, atol=0.0):
                raise ParameterError(f"model: {name} is not symmetric")
            object.__setattr__(self, name, value)
        _require_definite(self.M, "M", "mass", strict=True)
        _require_definite(self.K, "K", "stiffness", strict=False)
        _require_definite(self.C, "C", "damping", strict=False)
        for name, default in (("force_pattern", _unit(n, 0)), ("base_influence", np.ones(n))):
            value = getattr(self, name)
            value = default if value is None else np.asarray(value, dtype=np.float64).ravel()
            if value.shape != (n,) or not np.all(np.isfinite(value)):
                raise ParameterError(f"model: {name} must be {n} finite numbers, got {value}")
            object.__setattr__(self, name, value)

    @property
    def n(self) -> int:
        return len(self.coords)

    def index(self, coord: str) -> int:
        try:
            return self.coords.index(coord)
        except ValueError:
            raise ParameterError(
                f"model {self.kind}: no coordinate {coord!r}; has {list(self.coords)}"
            ) from None

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, Cy, Dy) with state [x, x'], inputs [f, a_b], outputs [x, x', absolute x'']."""
        n = self.n
        Minv = np.linalg.inv(self.M)
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ self.K, -Minv @ self.C]])
        B = np.zeros((2 * n, 2))
        B[n:, 0] = Minv @ self.force_pattern
        B[n:, 1] = -self.base_influence
        Cy = np.vstack([np.eye(2 * n), A[n:]])
        Dy = np.zeros((3 * n, 2))
        Dy[2 * n :, 0] = B[n:, 0]  # absolute acceleration: the base term cancels
        return A, B, Cy, Dy


def _unit(n: int, i: int) -> np.ndarray:
    e = np.zeros(n)
    e[i] = 1.0
    return e


def _require_definite(matrix: np.ndarray, name: str, what: str, strict: bool) -> None:
    """M must be positive definite (else singular or unphysical); K and C positive semidefinite."""
    eig = np.linalg.eigvalsh(matrix)
    scale = max(np.max(np.abs(eig)), np.finfo(float).tiny)
    if strict and eig[0] <= 1e-12 * scale:
        raise ParameterError(
            f"model: {name} ({what} matrix) is singular or not positive definite "
            f"(smallest eigenvalue {eig[0]:.6g})"
        )
    if not strict and eig[0] < -1e-12 * scale:
        raise ParameterError(
            f"model: {name} ({what} matrix) has a negative eigenvalue {eig[0]:.6g}"
        )


# ---------------------------------------------------------------- modal properties


@dataclass(frozen=True)
class ModalProperties:
    """Modes of a LinearModel, lowest undamped frequency first.

    f0_hz: undamped natural frequencies (from K phi = w0^2 M phi), Hz.
    mode_shapes: (n, n) columns phi_i, mass-normalised (phi^T M phi = I), largest entry positive.
    modal_damping: Phi^T C Phi; diagonal exactly when the damping is classical.
    zeta: damping ratios of the decoupled modes, D_ii / (2 w0_i) (exact when classical).
    poles: the 2n eigenvalues of the state matrix (rad/s), sorted by |p| then imaginary part.
    pole_f0_hz, pole_zeta: |p| / 2 pi and -Re p / |p| of the poles with Im p >= 0 (exact also
      for non-classical damping; an over-damped mode gives two real poles, each zeta = 1).
    classical: C M^-1 K symmetric (Caughey & O'Kelly), i.e. the undamped modes decouple C.
    """

    f0_hz: np.ndarray
    mode_shapes: np.ndarray
    modal_damping: np.ndarray
    zeta: np.ndarray
    poles: np.ndarray
    pole_f0_hz: np.ndarray
    pole_zeta: np.ndarray
    classical: bool
    coords: tuple[str, ...]

    def as_dict(self) -> dict:
        return {
            "coords": list(self.coords),
            "f0_hz": self.f0_hz.tolist(),
            "zeta": self.zeta.tolist(),
            "classical_damping": self.classical,
            "mode_shapes": self.mode_shapes.tolist(),
            "poles_re": self.poles.real.tolist(),
            "poles_im": self.poles.imag.tolist(),
            "pole_f0_hz": self.pole_f0_hz.tolist(),
            "pole_zeta": self.pole_zeta.tolist(),
        }


def is_classically_damped(model: LinearModel, rtol: float = 1e-9) -> bool:
    """Caughey's criterion: C M^-1 K = K M^-1 C."""
    P = model.C @ np.linalg.solve(model.M, model.K)
    scale = max(np.abs(P).max(), np.finfo(float).tiny)
    return bool(np.abs(P - P.T).max() <= rtol * scale)


def modal_properties(model: LinearModel) -> ModalProperties:
    w2, phi = scipy.linalg.eigh(model.K, model.M)  # mass-normalised, ascending
    w2 = np.clip(w2, 0.0, None)
    signs = np.sign(phi[np.argmax(np.abs(phi), axis=0), np.arange(model.n)])
    phi = phi * np.where(signs == 0, 1.0, signs)
    w0 = np.sqrt(w2)
    D = phi.T @ model.C @ phi
    with np.errstate(divide="ignore", invalid="ignore"):
        zeta = np.where(w0 > 0, np.diag(D) / (2 * w0), np.inf)
    A = model.state_space()[0]
    poles = np.linalg.eigvals(A)
    poles = poles[np.lexsort((poles.imag, np.abs(poles)))]
    upper = poles[poles.imag >= 0]
    mag = np.abs(upper)
    with np.errstate(divide="ignore", invalid="ignore"):
        pole_zeta = np.where(mag > 0, -upper.real / mag, np.nan)
    return ModalProperties(
        f0_hz=w0 / (2 * np.pi),
        mode_shapes=phi,
        modal_damping=D,
        zeta=zeta,
        poles=poles,
        pole_f0_hz=mag / (2 * np.pi),
        pole_zeta=pole_zeta,
        classical=is_classically_damped(model),
        coords=model.coords,
    )


@dataclass(frozen=True)
class TransferFunction:
    """H(s) = N(s)/D(s) from a force at one coordinate to the displacement of another (m/N)."""

    num: np.ndarray  # polynomial coefficients in s, highest power first
    den: np.ndarray
    zeros: np.ndarray
    poles: np.ndarray
    gain: float


def transfer_function(model: LinearModel, output: str, input: str) -> TransferFunction:
    """Receptance H_io(s) = [(M s^2 + C s + K)^-1]_io, its zeros and poles.

    Zeros are the finite generalised eigenvalues of the Rosenbrock pencil [[A - sI, B], [C, 0]]
    (QZ, well conditioned), not roots of an expanded numerator polynomial.
    """
    n = model.n
    i_out, i_in = model.index(output), model.index(input)
    A = model.state_space()[0]
    B = np.zeros((2 * n, 1))
    B[n:, 0] = np.linalg.solve(model.M, _unit(n, i_in))
    Cout = _unit(2 * n, i_out)[None, :]
    poles = np.linalg.eigvals(A)
    pencil = np.block([[A, B], [Cout, np.zeros((1, 1))]])
    E = np.zeros_like(pencil)
    E[: 2 * n, : 2 * n] = np.eye(2 * n)
    alpha, beta = scipy.linalg.eig(pencil, E, right=False, homogeneous_eigvals=True)
    scale = max(1.0, np.abs(poles).max())
    finite = np.abs(beta) > 1e-10 * np.abs(alpha) / scale
    zeros = alpha[finite] / beta[finite]
    zeros = np.real_if_close(zeros[np.lexsort((zeros.imag, zeros.real))], tol=1e6)
    # gain from one evaluation away from the poles: H(s0) = k prod(s0 - z) / prod(s0 - p)
    s0 = 1j * (scale + 1.0)
    h0 = np.linalg.solve(model.M * s0**2 + model.C * s0 + model.K, _unit(n, i_in))[i_out]
    gain = h0 * np.prod(s0 - poles) / np.prod(s0 - zeros)
    num = np.real_if_close(gain * np.poly(zeros), tol=1e6)
    den = np.real_if_close(np.poly(poles), tol=1e6)
    return TransferFunction(num, den, zeros, poles, float(np.real(gain)))
