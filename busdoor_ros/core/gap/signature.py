"""What the residual of an unexplained gap goes with (filled in below)."""

from __future__ import annotations


def signature(engine, chosen, floor) -> list[dict]:
    return []
