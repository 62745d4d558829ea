"""ROS-free numerical core: k selection, GMM/GMR trajectory models, kinematics, timing, bags.

Nothing under this package may import rclpy or any ``*_msgs`` package.

The public API is importable from here (``from gmmkvs_ros.core import TrajectoryModel,
select_k``); the names are resolved on first use, so importing a submodule (as the CLI
does) does not pull in scikit-learn, pinocchio or matplotlib.
"""
from __future__ import annotations

import importlib
from typing import Any

#: public name -> submodule that defines it
_EXPORTS = {
    "TrajectoryModel": "model",
    "ModelFileError": "model",
    "ModelInputError": "model",
    "NotFittedError": "model",
    "estimate_velocity": "model",
    "select_k": "kselect",
    "KSelection": "kselect",
    "GMR": "gmr",
    "MotionSkill": "skill",
    "Plan": "skill",
    "PlanningError": "skill",
    "SkillInputError": "skill",
    "DMPBaseline": "baselines",
    "ArmKinematics": "kinematics",
    "JOINT_NAMES": "kinematics",
    "shape_error": "metrics",
    "swept_error_area": "metrics",
    "nearest_demo_floor": "metrics",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
