"""The public, ROS-free API of gmmkvs_ros in one import.

The code lives in the layers (:mod:`gmmkvs_ros.learning`, :mod:`gmmkvs_ros.robot`,
:mod:`gmmkvs_ros.data`, :mod:`gmmkvs_ros.experiments`; see docs/architecture.md); this module
only names what users import. None of those layers imports rclpy or any ``*_msgs`` package.

The public API is importable from here (``from gmmkvs_ros.core import TrajectoryModel,
select_k``); the names are resolved on first use, so importing a submodule (as the CLI
does) does not pull in scikit-learn, pinocchio or matplotlib.
"""
from __future__ import annotations

import importlib
from typing import Any

#: public name -> module that defines it
_EXPORTS = {
    "TrajectoryModel": "gmmkvs_ros.learning.model",
    "ModelFileError": "gmmkvs_ros.learning.errors",
    "ModelInputError": "gmmkvs_ros.learning.errors",
    "NotFittedError": "gmmkvs_ros.learning.errors",
    "estimate_velocity": "gmmkvs_ros.learning.features",
    "select_k": "gmmkvs_ros.learning.kselect",
    "KSelection": "gmmkvs_ros.learning.kselect",
    "GMR": "gmmkvs_ros.learning.gmr",
    "MotionSkill": "gmmkvs_ros.robot.skill",
    "Plan": "gmmkvs_ros.robot.skill",
    "PlanningError": "gmmkvs_ros.robot.spaces",
    "SkillInputError": "gmmkvs_ros.robot.skill",
    "DMPBaseline": "gmmkvs_ros.experiments.baselines",
    "ArmKinematics": "gmmkvs_ros.robot.kinematics",
    "JOINT_NAMES": "gmmkvs_ros.data.arm",
    "shape_error": "gmmkvs_ros.experiments.metrics",
    "swept_error_area": "gmmkvs_ros.experiments.metrics",
    "nearest_demo_floor": "gmmkvs_ros.experiments.metrics",
}

__all__ = list(sorted(_EXPORTS))


def __getattr__(name: str) -> Any:
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
