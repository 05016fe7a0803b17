"""The installed layout ``ros2 run`` / ``ros2 launch`` expect (what colcon's ament_python build makes).

colcon installs an ament_python package with ``setup.py install --prefix P
--single-version-externally-managed``; setup.cfg routes the console scripts to
``P/lib/biomech_ekf`` (where ``ros2 run biomech_ekf fusion_node`` looks), and ``data_files`` put
the ament index marker, package.xml, config/ and launch/ under ``P/share``. The test does the same
into a temporary prefix from a copy of the source tree (nothing is written into the checkout), with
no network and no dependency resolution (every subprocess has a timeout).

A plain ``pip install --prefix P .`` builds a wheel instead: wheels carry no ``install_scripts``
setting, so pip puts the scripts in ``P/bin`` (data files still go to ``P/share``); that is fine
for the ``biomech-ekf`` CLI but not for ``ros2 run``. (This venv has no ``wheel`` package, so pip
cannot build the project without build isolation anyway.)
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXPECTED = [
    "lib/biomech_ekf/fusion_node",
    "lib/biomech_ekf/calibration_node",
    "lib/biomech_ekf/play",
    "share/ament_index/resource_index/packages/biomech_ekf",
    "share/biomech_ekf/package.xml",
    "share/biomech_ekf/config/fusion.yaml",
    "share/biomech_ekf/launch/fusion.launch.py",
    "share/biomech_ekf/config/models/rigid_body/rigid_body.yaml",
]


@pytest.fixture(scope="module")
def prefix(tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("install")
    source = work / "src"
    shutil.copytree(
        ROOT,
        source,
        ignore=shutil.ignore_patterns(
            ".git",
            "build",
            "install",
            "log",
            "*.egg-info",
            "__pycache__",
            ".pytest_cache",
            ".ruff_cache",
            ".mypy_cache",
            "*.pyc",
        ),
    )
    prefix = work / "prefix"
    env = {**os.environ, "PIP_NO_INDEX": "1", "SETUPTOOLS_USE_DISTUTILS": "local"}
    proc = subprocess.run(
        [
            sys.executable,
            "setup.py",
            "-q",
            "install",
            "--prefix",
            str(prefix),
            "--single-version-externally-managed",
            "--record",
            str(work / "record.txt"),
        ],
        cwd=source,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return prefix


def test_colcon_style_install_layout(prefix: Path) -> None:
    missing = [p for p in EXPECTED if not (prefix / p).is_file()]
    installed = sorted(str(p.relative_to(prefix)) for p in prefix.rglob("*") if p.is_file())
    assert not missing, f"not installed: {missing}; installed: {installed[:40]}"
    for script in ("fusion_node", "calibration_node", "play"):
        assert os.access(prefix / "lib" / "biomech_ekf" / script, os.X_OK), script


def test_installed_fusion_node_runs_from_the_prefix(prefix: Path) -> None:
    """The installed script imports the installed package and refuses bad parameters with exit 2."""
    site = next(prefix.glob("lib/python*/site-packages"))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(prefix), os.environ.get("AMENT_PREFIX_PATH", "")])
    model = prefix / "share/biomech_ekf/config/models/rigid_body/rigid_body.yaml"
    probe = "import biomech_ekf, sys; print(biomech_ekf.__file__)"
    where = subprocess.run(
        [sys.executable, "-c", probe], cwd=prefix, env=env, capture_output=True, text=True, timeout=60
    )
    assert where.stdout.strip().startswith(str(site)), where.stdout + where.stderr
    script = str(prefix / "lib/biomech_ekf/fusion_node")
    proc = subprocess.run(
        [script, "--ros-args", "-p", "variant:=bogus", "-p", f"model_file:={model}"],
        cwd=prefix,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "variant 'bogus' is unknown" in proc.stderr and "Traceback" not in proc.stderr


def test_the_installed_package_finds_its_config_without_the_ament_index(prefix: Path, tmp_path: Path) -> None:
    """A pip-style install (no ament index, another sys.prefix): config/ is found in PREFIX/share
    from the installed package's own location, for the default model and the bench's data files."""
    site = next(prefix.glob("lib/python*/site-packages"))
    env = {k: v for k, v in os.environ.items() if k != "AMENT_PREFIX_PATH"}
    env["PYTHONPATH"] = str(site)
    probe = (
        "from biomech_ekf.pipeline.parameters import config_dir, default_model_file\n"
        "from biomech_ekf.bench.speed import model_files\n"
        "from biomech_ekf.model.body_model import BodyModel\n"
        "print(config_dir())\n"
        "print((config_dir() / 'marker_maps' / 'opensim_gait10dof.yaml').is_file())\n"
        "print(all(BodyModel.load(path).n > 0 for path in model_files().values()))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == [str(prefix / "share" / "biomech_ekf" / "config"), "True", "True"]


def test_package_xml_is_a_valid_ament_python_manifest() -> None:
    """colcon builds a package as ament_python only when catkin_pkg validates its manifest."""
    from catkin_pkg.package import parse_package

    package = parse_package(str(ROOT / "package.xml"))
    package.validate()
    assert package.name == "biomech_ekf"
    assert package.get_build_type() == "ament_python"
    assert {"rclpy", "sensor_msgs", "visualization_msgs", "trajectory_msgs", "diagnostic_msgs"} <= {
        d.name for d in package.exec_depends
    }
