"""Locate the package's data (config/, msg_samples/) with or without an installed share dir.

``colcon build`` and ``pip install .`` install data under ``<prefix>/share/gmmkvs_ros``;
``pip install -e .`` installs none, so every lookup falls back to the source tree.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = "gmmkvs_ros"
_SOURCE_ROOT = Path(__file__).resolve().parents[2]


def _candidates() -> list[Path]:
    found: list[Path] = []
    try:  # ament index first: what `ros2 run` on a robot sees
        from ament_index_python.packages import get_package_share_directory

        found.append(Path(get_package_share_directory(PACKAGE)))
    except Exception:  # not installed with colcon, or ament_index absent
        pass
    found.append(Path(sys.prefix) / "share" / PACKAGE)
    found.append(_SOURCE_ROOT)
    return found


def share_dir() -> Path:
    """Directory holding ``config/`` and ``msg_samples/`` (share dir or source tree)."""
    override = os.environ.get("GMMKVS_SHARE_DIR")
    if override:
        return Path(override)
    for cand in _candidates():
        if (cand / "config").is_dir():
            return cand
    raise FileNotFoundError(
        f"cannot find the {PACKAGE} data directory (config/); reinstall the package "
        "or set GMMKVS_SHARE_DIR to the folder that holds config/ and msg_samples/"
    )


def config_path(name: str) -> Path:
    """Path of a file in ``config/`` (e.g. ``aubo_c5.urdf``)."""
    return share_dir() / "config" / name


def samples_dir() -> Path:
    """Directory of the sample demonstrations."""
    return share_dir() / "msg_samples"
