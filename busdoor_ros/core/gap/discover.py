"""Term discovery by sparse regression (filled in below)."""

from __future__ import annotations


def discover(engine, chosen, floor) -> list[dict]:
    return []
