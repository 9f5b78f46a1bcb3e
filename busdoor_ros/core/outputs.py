"""Writing outputs safely: never over an input, never half a file (temp name + atomic rename).

Every file or folder a command writes goes through atomic_output(): the content is written to a
hidden temporary name in the same folder and renamed onto the final name only when complete,
so a crash (or a full disk) leaves the old file or nothing, never a torn JSON, CSV or bag.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from busdoor_ros.core.errors import ParameterError


@contextlib.contextmanager
def atomic_output(path: str | Path, *, directory: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success rename it onto `path` (a folder is
    never renamed over an existing one), on any error remove it."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    if tmp.exists() or tmp.is_symlink():
        _remove(tmp)
    try:
        yield tmp
        if directory and path.exists():
            raise ParameterError(f"{path}: exists already, not overwriting")
        os.replace(tmp, path)
    except BaseException:
        _remove(tmp)
        raise


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(OSError):
            path.unlink()


def write_text_atomic(path: str | Path, text: str) -> None:
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def _same_or_inside(a: Path, b: Path) -> bool:
    """a is b (same file, also through links) or lies inside folder b."""
    with contextlib.suppress(OSError):
        if a.exists() and b.exists() and os.path.samefile(a, b):
            return True
    ra, rb = a.resolve(), b.resolve()
    return ra == rb or rb in ra.parents


def check_outputs(inputs: dict[str, str], outputs: dict[str, str]) -> None:
    """Refuse an output that is (or is inside, or contains) an input, and an output whose
    folder does not exist. Keys name the option (for the message), '-' is stdout."""
    for out_name, out_value in outputs.items():
        if out_value in (None, "", "-"):
            continue
        out = Path(out_value)
        parent = out.absolute().parent
        if not parent.is_dir():
            raise ParameterError(f"{out_name} {out_value}: folder {parent} does not exist")
        for in_name, in_value in inputs.items():
            if in_value in (None, "", "-"):
                continue
            src = Path(in_value)
            if _same_or_inside(out, src) or _same_or_inside(src, out):
                raise ParameterError(
                    f"{out_name} {out_value}: is the input {in_name} {in_value}; "
                    "refusing to overwrite an input, choose another output path"
                )
    names = [v for v in outputs.values() if v not in (None, "", "-")]
    resolved = [Path(v).resolve() for v in names]
    if len(set(resolved)) < len(resolved):
        raise ParameterError(f"outputs {names}: two outputs share one path")


def check_inside_roots(path: str | Path, roots: list[str], parameter: str) -> Path:
    """`path` resolved (symlinks, '..', '~'), refused unless inside one of `roots` (none given =
    anywhere): a node's file parameters cannot reach outside what the operator configured."""
    resolved = Path(path).expanduser().resolve()
    if not roots:
        return resolved
    allowed = [Path(r).expanduser().resolve() for r in roots]
    if not any(resolved == r or r in resolved.parents for r in allowed):
        raise ParameterError(
            f"parameter {parameter}: {path} is outside allowed_roots {[str(r) for r in allowed]}"
        )
    return resolved
