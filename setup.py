"""ament_python package; works with colcon (apt ROS 2 Jazzy) and with pip (PyPI wheels)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "busdoor_ros"
NODES = ["replay_node", "analyzer_node", "model_node", "gap_node", "driver_node", "recorder_node"]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "bench"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/bags", glob("bags/*")),
    ],
    # ROS dependencies live in package.xml (apt/rosdep) or requirements.txt (PyPI).
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="busdoor_ros developers",
    maintainer_email="busdoor@example.com",
    description="Live bus door vibration monitoring on ROS 2 Jazzy.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [f"{n} = {PACKAGE}.nodes.{n}:main" for n in NODES]
        + [f"busdoor = {PACKAGE}.cli:main", f"graph = {PACKAGE}.graph:main"],
    },
)
