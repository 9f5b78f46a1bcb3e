"""What launch/busdoor.launch.py starts, without importing launch (not on PyPI): the nodes of
graph's plan as one process each, and the static transforms of the sensor frames."""

from __future__ import annotations

from pathlib import Path

import yaml

from busdoor_ros.core.errors import ParameterError
from busdoor_ros.graph import load_plan, node_specs


def node_entries(config: Path, source: str | None = None, namespace: str | None = None,
                 extra_params: list[str] | None = None) -> list[dict]:
    """Keyword arguments of launch_ros.actions.Node for every node of the plan in `config`
    (graph's node_specs), each process reading `config`, then the `extra_params` files."""
    plan = load_plan(config, source, namespace)
    params = [str(config), *(extra_params or [])]
    return [
        {"package": "busdoor_ros", "executable": s.kind, "name": s.name,
         "namespace": s.namespace, "parameters": params, "output": "screen"}
        for s in node_specs(plan)
    ]


def static_tf_entries(frames: Path, namespace: str = "/busdoor") -> list[dict]:
    """tf2_ros static_transform_publisher nodes, one per sensor frame of `frames`
    (config/frames.yaml: parent frame, and per sensor its frame id, xyz in m, rpy in rad)."""
    try:
        document = yaml.safe_load(Path(frames).read_text())["frames"]
        parent, sensors = document["parent"], document["sensors"]
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise ParameterError(f"{frames}: cannot read the sensor frames ({exc!r})") from None
    entries = []
    for sensor, frame in sensors.items():
        x, y, z = (float(v) for v in frame["xyz_m"])
        roll, pitch, yaw = (float(v) for v in frame.get("rpy_rad", (0.0, 0.0, 0.0)))
        arguments = ["--x", x, "--y", y, "--z", z, "--roll", roll, "--pitch", pitch,
                     "--yaw", yaw, "--frame-id", parent, "--child-frame-id", frame["frame_id"]]
        entries.append({
            "package": "tf2_ros", "executable": "static_transform_publisher",
            "name": f"tf_{sensor}", "namespace": namespace,
            "arguments": [str(a) for a in arguments], "output": "screen",
        })
    return entries
