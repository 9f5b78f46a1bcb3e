"""The package contract: package.xml format 3 whose every key rosdep resolves for jazzy and
which declares every module the code imports, and a colcon build that installs every node
executable, the launch file and the ament index marker and whose `colcon test` runs pytest
(the apt ROS 2 Jazzy path)."""

import ast
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_XMLS = [ROOT / "package.xml", *sorted((ROOT / "interfaces").glob("*/package.xml"))]
DEPEND_TAGS = ("depend", "build_depend", "buildtool_depend", "build_export_depend",
               "exec_depend", "test_depend", "doc_depend")
# top-level module imported by busdoor_ros/ -> the rosdep key that provides it
MODULE_KEYS = {
    "numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib", "rosbags": "python3-rosbags-pip",
    "rclpy": "rclpy", "sensor_msgs": "sensor_msgs", "std_msgs": "std_msgs",
    "diagnostic_msgs": "diagnostic_msgs", "geometry_msgs": "geometry_msgs",
    "rcl_interfaces": "rcl_interfaces", "builtin_interfaces": "builtin_interfaces",
    "ament_index_python": "ament_index_python", "busdoor_interfaces": "busdoor_interfaces",
    "launch": "launch", "launch_ros": "launch_ros",
    "backports": "python3-rosbags-pip",  # backports.zstd before 3.14: rosbags' own dependency
}
NEWER_STDLIB = {"compression"}  # compression.zstd, python >= 3.14
# `busdoor fleet` runs in the office, not on the bus: its engine and store are the pip extra
# 'fleet' (rosdistro has no key for dask), imported only by busdoor_ros/core/fleet.
FLEET_ONLY = {"dask", "distributed", "duckdb", "tqdm"}


def node_executables():
    """The NODES list of setup.py, read without running it."""
    tree = ast.parse((ROOT / "setup.py").read_text())
    assign = next(
        n for n in tree.body if isinstance(n, ast.Assign) and n.targets[0].id == "NODES"
    )
    return ast.literal_eval(assign.value)


def depends(package_xml: Path) -> set[str]:
    root = ET.parse(package_xml).getroot()
    return {e.text.strip() for tag in DEPEND_TAGS for e in root.iter(tag)}


def imported_modules(folder: Path) -> set[str]:
    """Top-level modules of every absolute import in the .py files below `folder`."""
    return set().union(*(imported_modules_of(path) for path in folder.rglob("*.py")))


def imported_modules_of(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            found.add(node.module.split(".")[0])
    return found


def test_package_xml_is_format_3_with_ros_dependencies():
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "busdoor_ros"
    assert root.find("export/build_type").text == "ament_python"
    interfaces = ET.parse(ROOT / "interfaces/busdoor_interfaces/package.xml").getroot()
    assert interfaces.find("export/build_type").text == "ament_cmake"
    assert interfaces.findtext("member_of_group") == "rosidl_interface_packages"


def test_every_package_xml_key_resolves_for_jazzy():
    """Each key is a system key with an ubuntu rule or a package released into jazzy, as
    ros/rosdistro lists them (test/fixtures/rosdep_jazzy.yaml), or a package of this repo."""
    fixture = yaml.safe_load((ROOT / "test/fixtures/rosdep_jazzy.yaml").read_text())
    ours = {ET.parse(p).getroot().findtext("name") for p in PACKAGE_XMLS}
    known = {k for k, rule in fixture["system"].items() if rule.get("ubuntu")}
    known |= set(fixture["ros"]) | ours
    for package_xml in PACKAGE_XMLS:
        unknown = depends(package_xml) - known
        assert not unknown, f"{package_xml.relative_to(ROOT)}: no rosdep key {sorted(unknown)}"


def test_every_import_is_a_declared_dependency():
    """A module the code imports and the standard library lacks is in package.xml, or is the
    fleet extra's and imported by the fleet package alone."""
    third_party = imported_modules(ROOT / "busdoor_ros") | imported_modules(ROOT / "launch")
    third_party -= set(sys.stdlib_module_names) | NEWER_STDLIB | {"busdoor_ros"}
    outside_fleet = set()
    for path in (ROOT / "busdoor_ros").rglob("*.py"):
        if "fleet" not in path.relative_to(ROOT).parts:
            outside_fleet |= imported_modules_of(path)
    assert not FLEET_ONLY & outside_fleet, "the fleet extra is imported outside core/fleet"
    setup = (ROOT / "setup.py").read_text()
    assert all(f'"{m}' in setup or f'"dask[{m}]' in setup for m in FLEET_ONLY), "extras_require"
    third_party -= FLEET_ONLY
    unmapped = third_party - set(MODULE_KEYS)
    assert not unmapped, f"imports with no rosdep key in MODULE_KEYS: {sorted(unmapped)}"
    declared = depends(ROOT / "package.xml")
    missing = {MODULE_KEYS[m] for m in third_party} - declared
    assert not missing, f"package.xml lacks {sorted(missing)}"


def test_license_file_is_the_apache_license_package_xml_names():
    for package_xml in PACKAGE_XMLS:
        assert ET.parse(package_xml).getroot().findtext("license") == "Apache-2.0"
        text = (package_xml.parent / "LICENSE").read_text()
        assert "Apache License" in text and "Version 2.0, January 2004" in text


# colcon test runs these (quick, no DDS): enough to prove it runs pytest and counts right
COLCON_TESTS = ("test_dsp.py", "test_serial_lines.py")


def _colcon() -> str:
    colcon = shutil.which("colcon", path=str(Path(sys.executable).parent))
    assert colcon, "colcon missing from the environment (requirements-dev.txt installs it)"
    return colcon


@pytest.fixture(scope="module")
def colcon_ws(tmp_path_factory):
    """A workspace with this checkout as src/busdoor_ros (its test/ cut to COLCON_TESTS),
    built with colcon."""
    ws = tmp_path_factory.mktemp("ws")
    src = ws / "src" / "busdoor_ros"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "install", "log", "__pycache__", "*.egg-info", "out"))
    for test_file in (src / "test").glob("test_*.py"):
        if test_file.name not in COLCON_TESTS:
            test_file.unlink()
    subprocess.run(
        [_colcon(), "build", "--packages-select", "busdoor_ros", "--event-handlers",
         "console_direct-"], cwd=ws, check=True, capture_output=True, timeout=300,
    )
    return ws


def test_colcon_finds_both_packages_with_the_readme_command(colcon_ws):
    """The README's apt workspace command: the interface package nested in the checkout."""
    listed = subprocess.run(
        [_colcon(), "list", "--base-paths", "src", "src/busdoor_ros/interfaces"],
        cwd=colcon_ws, check=True, capture_output=True, text=True, timeout=60,
    ).stdout
    names = {line.split()[0]: line.split()[-1] for line in listed.splitlines()}
    assert names == {"busdoor_ros": "(ros.ament_python)",
                     "busdoor_interfaces": "(ros.ament_cmake)"}


def test_colcon_test_runs_and_counts_the_tests(colcon_ws):
    """colcon test runs pytest (extras_require 'test') and reports what pytest collects."""
    tests = colcon_ws / "src" / "busdoor_ros" / "test"
    collected = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", *COLCON_TESTS],
        cwd=tests, check=True, capture_output=True, text=True, timeout=120,
    ).stdout
    expected = int(re.search(r"(\d+) tests? collected", collected).group(1))
    assert expected > 10
    subprocess.run(
        [_colcon(), "test", "--packages-select", "busdoor_ros", "--event-handlers",
         "console_direct-"], cwd=colcon_ws, check=True, capture_output=True, timeout=300,
    )
    result = subprocess.run(
        [_colcon(), "test-result", "--all"], cwd=colcon_ws, capture_output=True, text=True,
        timeout=60,
    )
    summary = re.search(r"Summary: (\d+) tests?, (\d+) errors?, (\d+) failures?", result.stdout)
    assert summary, result.stdout
    assert [int(g) for g in summary.groups()] == [expected, 0, 0], result.stdout


def test_colcon_build_installs_every_node(colcon_ws):
    tmp_path = colcon_ws
    lib = tmp_path / "install" / "busdoor_ros" / "lib" / "busdoor_ros"
    for executable in node_executables():
        assert (lib / executable).is_file(), executable
    marker = "install/busdoor_ros/share/ament_index/resource_index/packages/busdoor_ros"
    assert (tmp_path / marker).is_file()
    share = tmp_path / "install" / "busdoor_ros" / "share" / "busdoor_ros"
    for bundled in (ROOT / "bags").rglob("*"):
        if bundled.is_file():  # the sample, rosbag2 folder included, is installed as it is
            assert (share / bundled.relative_to(ROOT)).is_file(), bundled
    installed = {p.relative_to(share).as_posix() for p in share.rglob("*") if p.is_file()}
    assert "launch/busdoor.launch.py" in installed and "LICENSE" in installed
    for config in (ROOT / "config").iterdir():  # parameter, aggregator and layout files
        assert f"config/{config.name}" in installed, config.name
