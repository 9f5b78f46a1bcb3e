"""Butterworth design and second-order-section filtering in plain numpy.

Why not scipy.signal: importing it costs seconds (scipy >= 1.15 pulls in scipy.stats and the
array-API backends), 20 x the 0.1 s a 120 s recording's analysis takes, so `busdoor analyze`
of one file was dominated by it (issue 14). The design follows scipy.signal.butter (analogue
prototype, pre-warped bilinear transform, conjugate poles in sections, the section with the poles
nearest the unit circle last); the filter is scipy's transposed direct form II (sosfilt), run a
block of samples at a time as one matrix product per block (exact state-space algebra, so the
output agrees with sosfilt to rounding, and any chunking gives the same result).
"""

from __future__ import annotations

import numpy as np

BLOCK = 64  # samples per matrix product: short enough to keep rounding at ~1e-15
# The block products go through einsum's own loops, not BLAS: at these sizes BLAS threads only
# contend (16 ms against einsum's 1.8 ms per product on a loaded 2-core machine).


def butter_sos(order: int, wn_hz, btype: str, fs_hz: float) -> np.ndarray:
    """(n_sections, 6) rows [b0, b1, b2, 1, a1, a2] of a digital Butterworth filter, like
    scipy.signal.butter(order, wn_hz, btype, fs=fs_hz, output='sos')."""
    n = int(order)
    wn = np.atleast_1d(np.asarray(wn_hz, dtype=float)) * 2.0 / fs_hz  # of Nyquist
    warped = 4.0 * np.tan(np.pi * wn / 2.0)  # scipy's pre-warp with fs = 2
    p = -np.exp(1j * np.pi * np.arange(-n + 1, n, 2) / (2 * n))  # analogue prototype, k = 1
    z = np.zeros(0, dtype=complex)
    k = 1.0
    if btype == "lowpass":
        p, k = warped[0] * p, k * warped[0] ** n
    elif btype == "highpass":
        k = k * np.real(1.0 / np.prod(-p))
        p, z = warped[0] / p, np.zeros(n, dtype=complex)
    elif btype == "bandpass":
        bw, wo = warped[1] - warped[0], np.sqrt(warped[0] * warped[1])
        p_lp = p * bw / 2.0
        root = np.sqrt(p_lp**2 - wo**2)
        p, z, k = np.concatenate([p_lp + root, p_lp - root]), np.zeros(n, complex), k * bw**n
    else:
        raise ValueError(f"btype must be lowpass, highpass or bandpass, got {btype!r}")
    fs2 = 4.0  # bilinear transform, fs = 2
    k = k * np.real(np.prod(fs2 - z) / np.prod(fs2 - p))
    z_d = np.concatenate([(fs2 + z) / (fs2 - z), -np.ones(p.size - z.size)])
    p_d = (fs2 + p) / (fs2 - p)
    return _sections(z_d, p_d, k)


def _sections(z: np.ndarray, p: np.ndarray, k: float) -> np.ndarray:
    """Pair conjugate poles (farthest from the unit circle first) with two of the zeros (all real
    for a Butterworth: +1 and/or -1, one of each per section when both occur)."""
    upper = sorted((q for q in p if q.imag > 1e-14), key=lambda q: abs(q))
    real_poles = [q.real for q in p if abs(q.imag) <= 1e-14]
    zeros = sorted(np.real(z).tolist())  # -1s first, then +1s
    pos, neg = [x for x in zeros if x > 0], [x for x in zeros if x <= 0]
    sections = []

    def take_zero() -> float:
        return (pos if len(pos) >= len(neg) and pos else neg).pop()

    real_poles.sort(key=abs)
    while real_poles:  # real poles two to a section, an odd one alone (first: farthest out)
        q1 = real_poles.pop(0)
        if len(real_poles) % 2 == 0 and real_poles:
            q2 = real_poles.pop(0)
            z1, z2 = take_zero(), take_zero()
            sections.append(([1.0, -(z1 + z2), z1 * z2], [1.0, -(q1 + q2), q1 * q2]))
        else:
            sections.append(([1.0, -take_zero(), 0.0], [1.0, -q1, 0.0]))
    for q in upper:
        z1, z2 = take_zero(), take_zero()
        sections.append(([1.0, -(z1 + z2), z1 * z2], [1.0, -2.0 * q.real, abs(q) ** 2]))
    sos = np.array([b + a for b, a in sections], dtype=float)
    sos[0, :3] *= k
    return sos


class SosFilter:
    """A cascade of sections whose state (scipy's zi layout, (n_sections, 2)) carries across
    calls: filtering in chunks of any size gives the batch output."""

    def __init__(self, sos: np.ndarray) -> None:
        self.sos = np.asarray(sos, dtype=float)
        self._blocks = [_BlockSection(row) for row in self.sos]
        self._state = np.zeros((self.sos.shape[0], 2))  # in each section's modal coordinates

    @property
    def zi(self) -> np.ndarray:
        """The state in scipy's sosfilt layout (a copy)."""
        return np.array([b.to_tdf @ s for b, s in zip(self._blocks, self._state, strict=True)])

    @zi.setter
    def zi(self, value: np.ndarray) -> None:
        value = np.asarray(value, dtype=float).reshape(self._state.shape)
        self._state = np.array([b.from_tdf @ v for b, v in zip(self._blocks, value, strict=True)])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        y = np.asarray(x, dtype=np.float64)
        for i, section in enumerate(self._blocks):
            y, self._state[i] = section.run(y, self._state[i])
        return y

    def steady_state(self, x0: float) -> np.ndarray:
        """The zi of a constant input x0 held forever (scipy's sosfilt_zi * x0)."""
        zi, scale = np.zeros_like(self.zi), float(x0)
        for i, (b0, b1, b2, _, a1, a2) in enumerate(self.sos):
            gain = (b0 + b1 + b2) / (1.0 + a1 + a2)
            zi[i] = scale * np.array([gain - b0, b2 - a2 * gain])
            scale *= gain
        return zi


class _BlockSection:
    """One transposed-direct-form-II section as a state-space system s' = A s + B x, y = C s + D x,
    advanced BLOCK samples per step with precomputed matrices. The blocks run in the modal
    coordinates of A (a scaled rotation for a conjugate pole pair), whose powers never grow, so
    rounding stays at the level of sosfilt's own; the carried state is scipy's zi."""

    def __init__(self, row: np.ndarray) -> None:
        b0, b1, b2, _, a1, a2 = (float(v) for v in row)
        a = np.array([[-a1, 1.0], [-a2, 0.0]])
        b = np.array([b1 - a1 * b0, b2 - a2 * b0])
        self.to_tdf = _modal_basis(a)  # s_tdf = V s_modal
        self.from_tdf = np.linalg.inv(self.to_tdf)
        m = self.from_tdf @ a @ self.to_tdf
        bm, cm = self.from_tdf @ b, self.to_tdf[0]  # C = [1, 0] in TDF-II coordinates
        powers = [np.eye(2)]
        for _ in range(BLOCK):
            powers.append(m @ powers[-1])
        powers = np.array(powers)  # M^0 .. M^BLOCK
        self.out_state = powers[:BLOCK].transpose(0, 2, 1) @ cm  # y_j = C M^j s0: (BLOCK, 2)
        h = np.concatenate([[b0], self.out_state[: BLOCK - 1] @ bm])  # impulse response
        idx = np.arange(BLOCK)
        lag = idx[:, None] - idx[None, :]
        self.toeplitz = np.where(lag >= 0, h[np.clip(lag, 0, None)], 0.0)  # (BLOCK, BLOCK)
        self.in_state = (powers[BLOCK - 1 - idx] @ bm).T  # s_end from inputs: (2, BLOCK)
        self.powers = powers

    def run(self, x: np.ndarray, s0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = x.size
        nb = n // BLOCK
        y = np.empty(n)
        s = np.array(s0, dtype=float)  # modal coordinates
        if nb:
            blocks = x[: nb * BLOCK].reshape(nb, BLOCK)
            driven = np.einsum("ij,kj->ik", blocks, self.in_state).tolist()  # (nb, 2)
            (m00, m01), (m10, m11) = self.powers[BLOCK].tolist()
            s0, s1 = float(s[0]), float(s[1])
            walked = []
            for d0, d1 in driven:  # the only sequential step: nb 2x2 updates in plain floats
                walked.append((s0, s1))
                s0, s1 = m00 * s0 + m01 * s1 + d0, m10 * s0 + m11 * s1 + d1
            states = np.array(walked)
            s = np.array([s0, s1])
            y[: nb * BLOCK] = (np.einsum("ij,kj->ik", blocks, self.toeplitz)
                               + np.einsum("ij,kj->ik", states, self.out_state)).ravel()
        m = n - nb * BLOCK
        if m:
            tail = x[nb * BLOCK :]
            y[nb * BLOCK :] = self.toeplitz[:m, :m] @ tail + self.out_state[:m] @ s
            s = self.powers[m] @ s + self.in_state[:, BLOCK - m :] @ tail
        return y, s


def _modal_basis(a: np.ndarray) -> np.ndarray:
    """Real V with V^-1 A V a scaled rotation (complex poles) or diagonal (distinct real poles);
    the identity when A is defective or V badly conditioned (then A's own powers are used)."""
    values, vectors = np.linalg.eig(a)
    if abs(values[0].imag) > 0:
        v = vectors[:, 0]
        basis = np.column_stack([v.real, v.imag])
    else:
        basis = vectors.real
    if not np.all(np.isfinite(basis)) or np.linalg.cond(basis) > 1e8:
        return np.eye(2)
    return basis
