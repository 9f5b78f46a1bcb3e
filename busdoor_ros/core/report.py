"""JSON output of the CLI commands: strict JSON (NaN/inf -> null), numpy scalars as numbers."""

from __future__ import annotations

import json
import math
from pathlib import Path

from busdoor_ros.core.errors import BusdoorError
from busdoor_ros.core.outputs import write_text_atomic


def json_ready(obj):
    """`obj` with NaN/inf as None, tuples as lists and numpy scalars as Python numbers."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if hasattr(obj, "item"):  # numpy scalar
        return json_ready(obj.item())
    return obj


def write_json(path: str | Path, obj) -> None:
    """Strict JSON, written atomically (a crash leaves the old file or none, never half)."""
    text = json.dumps(json_ready(obj), indent=1) + "\n"
    try:
        write_text_atomic(path, text)
    except OSError as exc:
        raise BusdoorError(f"{path}: cannot write ({exc.strerror})") from None
