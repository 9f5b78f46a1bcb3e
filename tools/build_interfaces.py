"""Build interfaces/busdoor_interfaces with colcon against the ROS 2 Jazzy wheels of this venv.

    .venv/bin/python tools/build_interfaces.py        # the Makefile's venv step runs this

The venv is the ROS prefix (the wheels put `share/<pkg>/cmake`, the ament index and `lib/` in
it). Two fixes make the generated package build and load there (../shared/notes/rosidl-on-pip.md):

1. The wheels' exported CMake files of rosidl_generator_py name the include folders of the
   interpreter the wheels were built with (`/opt/python/cp3XX-.../include/python3.XX` and its
   numpy); CMake stops on "includes non-existent path". They are rewritten to this venv's
   (redone on every build: reinstalling a message wheel brings the old paths back) as new
   files: uv installs by hard links to its cache, and an edit in place would hand this venv's
   paths to the next venv built from that cache (another folder's, then gone).
2. The package is installed under `<venv>/busdoor_interfaces/install`; a .pth file in the venv
   puts its site-packages on sys.path and its lib/ on LD_LIBRARY_PATH before the wheels'
   bootstrapper (ros_wheels_bootstrapper.pth, which re-executes the interpreter once with
   LD_LIBRARY_PATH set) runs, so the venv's python and every console script import it.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "busdoor_interfaces"
PTH_NAME = "busdoor_interfaces.pth"  # sorts before ros_wheels_bootstrapper.pth: runs first
# a python or numpy include folder of another interpreter: the wheel builder's
# (/opt/python/cp3XX-...) or another venv's, which an installer's cache shares by hard links
_FOREIGN_INCLUDE = re.compile(
    r"/[^;\"\s]*?/(?:include/python3\.\d+|site-packages/numpy/(?:_core|core)/include)(?=[;\"\s]|$)")


def fix_exported_includes(prefix: Path) -> list[Path]:
    """Rewrite the wheel builder's python and numpy include paths in the exported CMake files."""
    import numpy

    python_include = sysconfig.get_paths()["include"]
    numpy_include = numpy.get_include()

    def local(match: re.Match) -> str:
        return numpy_include if "numpy" in match.group(0) else python_include

    fixed = []
    for path in sorted((prefix / "share").glob("*/cmake/*.cmake")):
        text = path.read_text()
        new = _FOREIGN_INCLUDE.sub(local, text)
        if new != text:
            path.unlink()  # a new file: the old one may be a hard link into uv's cache
            path.write_text(new)
            fixed.append(path)
    return fixed


def site_packages(install: Path) -> Path:
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    return install / "lib" / version / "site-packages"


def pth_text(install: Path) -> str:
    """Line 1: the package's site-packages (sys.path). Line 2 (python runs lines that start with
    `import`): its lib/ on LD_LIBRARY_PATH; when missing, the bootstrapper's guard is dropped
    so that it re-executes the interpreter with the new path, once."""
    lib = str(install / "lib")
    code = (
        "import os; _p = os.environ.get('LD_LIBRARY_PATH', ''); "
        f"_l = {lib!r}; "
        "_l in _p.split(os.pathsep) or (os.environ.update(LD_LIBRARY_PATH=os.pathsep.join("
        "x for x in (_l, _p) if x)), os.environ.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None))"
    )
    return f"{site_packages(install)}\n{code}\n"


def build(prefix: Path, jobs: int = 2) -> Path:
    """colcon build of the package into <prefix>/busdoor_interfaces/install; returns that."""
    colcon = shutil.which("colcon", path=str(Path(sys.executable).parent))
    if colcon is None:
        raise SystemExit("build_interfaces: colcon missing (requirements-dev.txt installs it)")
    work = prefix / PACKAGE
    install = work / "install"
    env = dict(os.environ)
    for var in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        env[var] = os.pathsep.join(p for p in (str(prefix), env.get(var, "")) if p)
    env["MAKEFLAGS"] = f"-j{jobs}"
    cmd = [
        colcon, "--log-base", str(work / "log"), "build",
        "--base-paths", str(ROOT / "interfaces"),
        "--build-base", str(work / "build"), "--install-base", str(install),
        "--merge-install", "--event-handlers", "console_cohesion+", "console_stderr-",
        "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}",
        "-DBUILD_TESTING=OFF", "-DCMAKE_BUILD_TYPE=Release",
    ]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        sys.stderr.write(done.stdout[-6000:] + done.stderr[-4000:])
        raise SystemExit(f"build_interfaces: colcon build of {PACKAGE} failed")
    return install


def main() -> int:
    prefix = Path(sys.prefix)
    start = time.monotonic()
    fixed = fix_exported_includes(prefix)
    install = build(prefix)
    purelib = Path(sysconfig.get_paths()["purelib"])
    (purelib / PTH_NAME).write_text(pth_text(install))
    print(f"build_interfaces: {PACKAGE} built in {time.monotonic() - start:.1f} s "
          f"({len(fixed)} CMake export file(s) fixed) -> {install}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
