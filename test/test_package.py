"""The package contract: package.xml format 3 with the ROS dependencies, and a colcon build that
installs every node executable and the ament index marker (the apt ROS 2 Jazzy path)."""

import ast
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXEC_DEPENDS = {
    "rclpy", "sensor_msgs", "std_msgs", "diagnostic_msgs", "geometry_msgs",
    "python3-numpy", "python3-scipy", "rosbags",
}


def node_executables():
    """The NODES list of setup.py, read without running it."""
    tree = ast.parse((ROOT / "setup.py").read_text())
    assign = next(
        n for n in tree.body if isinstance(n, ast.Assign) and n.targets[0].id == "NODES"
    )
    return ast.literal_eval(assign.value)


def test_package_xml_is_format_3_with_ros_dependencies():
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "busdoor_ros"
    assert {e.text for e in root.iter("exec_depend")} >= EXEC_DEPENDS
    assert root.find("export/build_type").text == "ament_python"


def test_colcon_build_installs_every_node(tmp_path):
    colcon = shutil.which("colcon", path=str(Path(sys.executable).parent))
    assert colcon, "colcon missing from the environment (requirements-dev.txt installs it)"
    src = tmp_path / "src" / "busdoor_ros"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "install", "log", "__pycache__", "*.egg-info", "out"))
    subprocess.run(
        [colcon, "build", "--event-handlers", "console_direct-"],
        cwd=tmp_path, check=True, capture_output=True, timeout=300,
    )
    lib = tmp_path / "install" / "busdoor_ros" / "lib" / "busdoor_ros"
    for executable in node_executables():
        assert (lib / executable).is_file(), executable
    marker = "install/busdoor_ros/share/ament_index/resource_index/packages/busdoor_ros"
    assert (tmp_path / marker).is_file()
    share = tmp_path / "install" / "busdoor_ros" / "share" / "busdoor_ros"
    for bundled in (ROOT / "bags").rglob("*"):
        if bundled.is_file():  # the sample, rosbag2 folder included, is installed as it is
            assert (share / bundled.relative_to(ROOT)).is_file(), bundled
