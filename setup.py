"""ament_python package; works with colcon (apt ROS 2 Jazzy) and with pip (PyPI wheels)."""

from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "busdoor_ros"
NODES = ["replay_node", "analyzer_node", "model_node", "gap_node", "driver_node", "recorder_node"]


def bundled_files(top: str) -> list[tuple[str, list[str]]]:
    """(folder, files) pairs below `top`: data_files copies files only, so rosbag2 folders of the
    bundled sample are listed with their layout."""
    folders = sorted({p.parent for p in Path(top).rglob("*") if p.is_file()})
    return [(str(f), [str(p) for p in sorted(f.iterdir()) if p.is_file()]) for f in folders]


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "bench"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml") + glob("config/*.json")
                                           + glob("config/*.xml"))),
        (f"share/{PACKAGE}/deploy", sorted(glob("deploy/*"))),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}", ["LICENSE"]),
    ]
    + [(f"share/{PACKAGE}/{folder}", files) for folder, files in bundled_files("bags")],
    # ROS dependencies live in package.xml (apt/rosdep) or requirements.txt (PyPI).
    install_requires=["setuptools"],
    # colcon test runs pytest only when the package asks for it here (else: 0 tests, success)
    extras_require={
        "test": ["pytest"],
        # busdoor fleet (office machines): the engine, the store, the progress bar
        "fleet": ["dask[distributed]>=2024.8", "duckdb>=1.1", "tqdm>=4.66"],
    },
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
