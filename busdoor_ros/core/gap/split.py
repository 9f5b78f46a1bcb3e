"""Train / held-out split in interleaved time blocks, with guards between them.

The recording is cut into n_blocks equal contiguous blocks; even blocks train, odd blocks are
held out (so drift over the recording is seen by both). Training samples closer than guard_s to
a held-out block are dropped: the zero-phase filters used to integrate the door motion have a
memory well below guard_s, so no training regressor carries information from a held-out sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from busdoor_ros.core.errors import ParameterError


@dataclass(frozen=True)
class BlockSplit:
    """Sample index ranges [i0, i1) of training and held-out blocks."""

    n_samples: int
    fs_hz: float
    train: tuple[tuple[int, int], ...]
    held_out: tuple[tuple[int, int], ...]
    guard_s: float

    def mask(self, which: str) -> np.ndarray:
        ranges = self.train if which == "train" else self.held_out
        keep = np.zeros(self.n_samples, dtype=bool)
        for i0, i1 in ranges:
            keep[i0:i1] = True
        return keep

    def held_out_s(self) -> list[tuple[float, float]]:
        return [(i0 / self.fs_hz, i1 / self.fs_hz) for i0, i1 in self.held_out]


def split_blocks(
    n_samples: int, fs_hz: float, n_blocks: int = 8, guard_s: float = 1.0, skip_s: float = 1.0,
    held_out_parity: int = 1,
) -> BlockSplit:
    """Interleaved blocks; the first skip_s (simulation start-up transient) is never used.
    held_out_parity 0: the even blocks held out (the second fold of a cross-fit)."""
    if n_blocks < 2:
        raise ParameterError(f"gap split: n_blocks must be >= 2, got {n_blocks}")
    skip = int(round(skip_s * fs_hz))
    guard = int(round(guard_s * fs_hz))
    edges = np.linspace(skip, n_samples, n_blocks + 1).round().astype(int)
    if np.min(np.diff(edges)) <= 2 * guard + int(fs_hz):
        raise ParameterError(
            f"gap split: recording of {n_samples / fs_hz:.3g} s too short for {n_blocks} blocks "
            f"with {guard_s} s guards (need > {2 * guard_s + 1:.3g} s per block)"
        )
    train, held = [], []
    for b in range(n_blocks):
        i0, i1 = int(edges[b]), int(edges[b + 1])
        if b % 2 == held_out_parity:
            held.append((i0, i1))
        else:
            lo = i0 + (guard if b > 0 else 0)
            hi = i1 - (guard if b < n_blocks - 1 else 0)
            train.append((lo, hi))
    return BlockSplit(n_samples, fs_hz, tuple(train), tuple(held), guard_s)
