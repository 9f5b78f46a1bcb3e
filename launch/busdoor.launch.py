"""The busdoor graph as one process per node, for an apt ROS 2 Jazzy install:

    ros2 launch busdoor_ros busdoor.launch.py [namespace:=/bus7] [source:=driver]
        [config:=/etc/busdoor/graph.yaml] [params_files:=a.yaml,b.yaml] [static_tf:=true]

The nodes are those `graph` runs in one process from the same YAML (busdoor_ros.graph's plan,
built by busdoor_ros.launch_plan, which the tests check without launch); every node reads
the config file and then params_files. static_tf adds static transforms of the sensor frames
(config/frames.yaml).
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from busdoor_ros.launch_plan import node_entries, static_tf_entries
from launch import LaunchDescription

ARGUMENTS = {  # name: (default, description)
    "namespace": ("", "namespace of every node ('' = the config's, /busdoor by default)"),
    "source": ("", "replay | driver ('' = the config's)"),
    "config": ("", "graph YAML ('' = the package's config/graph.yaml)"),
    "params_files": ("", "more parameter files, comma-separated, read after the config"),
    "static_tf": ("false", "publish the sensor frames of config/frames.yaml"),
}


def _actions(context):
    share = Path(get_package_share_directory("busdoor_ros"))
    value = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    config = Path(value["config"] or share / "config" / "graph.yaml")
    extra = [p for p in value["params_files"].split(",") if p]
    entries = node_entries(config, value["source"] or None, value["namespace"] or None, extra)
    if value["static_tf"].lower() in ("true", "1", "yes"):
        namespace = entries[0]["namespace"] if entries else "/busdoor"
        entries += static_tf_entries(share / "config" / "frames.yaml", namespace)
    return [Node(**entry) for entry in entries]


def generate_launch_description():
    declared = [
        DeclareLaunchArgument(name, default_value=default, description=text)
        for name, (default, text) in ARGUMENTS.items()
    ]
    return LaunchDescription([*declared, OpaqueFunction(function=_actions)])
