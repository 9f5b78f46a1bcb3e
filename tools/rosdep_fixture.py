"""Write test/fixtures/rosdep_jazzy.yaml: the rosdep keys our package.xml files use, as
ros/rosdistro resolves them for ROS 2 Jazzy on Ubuntu (a few keys, not the whole database).

    .venv/bin/python tools/rosdep_fixture.py ROSDISTRO_CHECKOUT KEY...

System keys come from rosdep/python.yaml or rosdep/base.yaml (their `ubuntu` rule), ROS
packages from jazzy/distribution.yaml (the repository that releases them, and its version).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import yaml

OUT = Path(__file__).resolve().parents[1] / "test" / "fixtures" / "rosdep_jazzy.yaml"


def main(checkout: str, keys: list[str]) -> int:
    def show(path: str) -> dict:
        text = subprocess.run(["git", "-C", checkout, "show", f"HEAD:{path}"],
                              capture_output=True, text=True, check=True).stdout
        return yaml.safe_load(text)

    commit, date = subprocess.run(["git", "-C", checkout, "log", "-1", "--format=%H %cs"],
                                  capture_output=True, text=True, check=True).stdout.split()
    rules = {**show("rosdep/base.yaml"), **show("rosdep/python.yaml")}
    released = {}
    for repo, entry in show("jazzy/distribution.yaml")["repositories"].items():
        release = entry.get("release") or {}
        for package in release.get("packages", [repo]):
            released[package] = {"repository": repo, "version": release.get("version")}
    system = {k: {"ubuntu": rules[k]["ubuntu"]} for k in keys if k in rules}
    ros = {k: released[k] for k in keys if k in released}
    missing = sorted(set(keys) - set(system) - set(ros))
    if missing:
        print(f"rosdep_fixture: not in rosdistro for jazzy: {missing}", file=sys.stderr)
        return 1
    header = (f"# rosdep keys of busdoor_ros' package.xml files, from ros/rosdistro {commit[:12]}"
              f" ({date}),\n# written by tools/rosdep_fixture.py; system: rosdep/*.yaml, ros: "
              "jazzy/distribution.yaml\n")
    document = {"rosdistro_commit": commit, "system": system, "ros": ros}
    OUT.write_text(header + yaml.safe_dump(document, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2:]))
