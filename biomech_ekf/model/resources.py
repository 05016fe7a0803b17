"""Resources shipped with the package: its ``config/`` folder (models, marker maps, fusion.yaml)
and the default model file in it, wherever the package is installed."""

from __future__ import annotations

import sys
from pathlib import Path

from biomech_ekf.errors import ConfigError


def config_dir() -> Path:
    """The package's ``config/`` folder (models, marker maps, fusion.yaml), wherever it is installed.

    Looked for in the source tree (a checkout, an editable install), the ament index (a colcon
    install), ``share/biomech_ekf/config`` of the prefix the package is installed in (``pip
    install``, ``--prefix``, ``--user``, ``setup.py install``: ``setup.py`` installs config/ there
    as data_files), and of ``sys.prefix``.
    """
    here = Path(__file__).resolve()
    candidates = [here.parents[2] / "config"]
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("biomech_ekf")) / "config")
    except Exception:  # not a ROS install, or the package is not in the ament index
        pass
    # PREFIX/lib/pythonX.Y/site-packages/biomech_ekf/model/resources.py → PREFIX/share/biomech_ekf
    if len(here.parents) > 5:
        candidates.append(here.parents[5] / "share" / "biomech_ekf" / "config")
    candidates.append(Path(sys.prefix) / "share" / "biomech_ekf" / "config")
    for candidate in candidates:
        if (candidate / "models" / "full_body.yaml").is_file():
            return candidate
    raise ConfigError(
        "the package's config/ folder (config/models/full_body.yaml) is not installed beside it; "
        f"looked in {', '.join(str(c) for c in candidates)}; reinstall biomech_ekf or pass a model file."
    )


def default_model_file() -> Path:
    """The default full-body model shipped with the package (see :func:`config_dir`)."""
    return config_dir() / "models" / "full_body.yaml"
