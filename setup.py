"""biomech_ekf: ament_python package that also installs with plain pip."""

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "biomech_ekf"
HERE = Path(__file__).parent


def _tree(folder: str) -> list[tuple[str, list[str]]]:
    """data_files entries installing every file under ``folder`` to share/PACKAGE/folder."""
    entries: dict[str, list[str]] = {}
    for path in sorted((HERE / folder).rglob("*")):
        if path.is_file() and "__pycache__" not in path.parts:
            relative = path.relative_to(HERE)
            entries.setdefault(f"share/{PACKAGE}/{relative.parent}", []).append(str(relative))
    return sorted(entries.items())


setup(
    name=PACKAGE,
    version="0.1.0",
    description="Markers + IMUs fused in one EKF over a multibody model: joint angles, "
    "velocities, accelerations and torques, live in ROS 2 or offline on rosbag2 files.",
    long_description=(HERE / "README.md").read_text(encoding="utf-8"),
    long_description_content_type="text/markdown",
    license="BSD-3-Clause",
    python_requires=">=3.10",
    packages=find_packages(exclude=["test", "test.*"]),
    include_package_data=True,
    package_data={PACKAGE: ["py.typed"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        *_tree("config"),
        *_tree("launch"),
    ],
    install_requires=[
        "numpy>=1.24",
        "scipy>=1.10",
        "pin>=3.0",
        "numba>=0.59",  # the compiled per-sensor kernels of the update (biomech_ekf/*/kernels, *_equations)
        "rosbags>=0.10",
        "pyyaml>=6.0",
        "threadpoolctl>=3.1",
        "tqdm>=4.60",
        "matplotlib>=3.7",
    ],
    extras_require={
        "ros": ["ros-jazzy-rclpy[fastrtps]", "ros-jazzy-common-interfaces"],
        "test": [
            "pytest>=7",
            "ruff>=0.5,<0.18",  # pinned below the next releases: a new rule or check must not turn CI red overnight
            "mypy>=1.10,<2.6",
            "setuptools>=64",
            "wheel",
            "catkin_pkg>=1.0",
            "ezc3d>=1.5",
            "ray>=2.9",  # so the test of batch --ray (a local Ray instance) runs instead of skipping
        ],
        "bench": ["biorbd"],
        "lab": ["ezc3d>=1.5"],  # C3D import (biomech-ekf import FILE.c3d)
        "cluster": ["ray>=2.9"],  # biomech-ekf batch --ray ADDRESS|local
    },
    entry_points={
        "console_scripts": [
            "biomech-ekf = biomech_ekf.cli.main:main",
            "fusion_node = biomech_ekf.nodes.fusion_node:main",
            "calibration_node = biomech_ekf.nodes.calibration_node:main",
            "play = biomech_ekf.nodes.player_node:main",
        ],
    },
    zip_safe=False,
)
