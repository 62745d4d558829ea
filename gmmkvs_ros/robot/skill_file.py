"""The MotionSkill file format: skill metadata inside a TrajectoryModel file.

:func:`skill_metadata` is what :meth:`MotionSkill.save <gmmkvs_ros.robot.skill.MotionSkill.save>`
writes next to the model; :func:`read_skill_metadata`, :func:`check_same_arm`,
:func:`check_model` and :func:`held_orientation` are the checks
:meth:`MotionSkill.load <gmmkvs_ros.robot.skill.MotionSkill.load>` runs before a skill
plans anything. Version 1 files (state mode only, no workspace, no reference poses) still
load. No ROS here.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import numpy as np

from gmmkvs_ros.learning.errors import ModelFileError
from gmmkvs_ros.learning.model import TrajectoryModel
from gmmkvs_ros.robot.kinematics import ArmKinematics, read_urdf

__all__ = ["FLANGE_POSE_TOLERANCE", "SKILL_FORMAT", "SKILL_VERSION", "check_model",
           "check_same_arm", "held_orientation", "read_skill_metadata", "skill_metadata",
           "urdf_identity"]

SKILL_FORMAT = "gmmkvs_ros.MotionSkill"
#: 2 adds the model mode (version-1 skills are state mode and still load).
SKILL_VERSION = 2
READABLE_SKILL_VERSIONS = (1, 2)
#: Largest difference of the flange poses (m for positions, rotation-matrix entries ~ rad)
#: at the reference joint vectors for which two descriptions count as the same arm: far
#: below what a learned path resolves, far above rounding (e.g. rpy written as 1.5708).
FLANGE_POSE_TOLERANCE = 1e-4


def urdf_identity(urdf: str | Path | None) -> dict[str, str]:
    """SHA-256 of the URDF text and where it came from (KinematicsError if unreadable)."""
    text, source = read_urdf(urdf)
    return {"sha256": hashlib.sha256(text.encode()).hexdigest(), "source": source}


def skill_metadata(skill: Any, plan_params: tuple[str, ...]) -> dict:
    """The ``"skill"`` metadata of a fitted MotionSkill (JSON-serialisable)."""
    held = skill.held_orientation_
    return {
        "format": SKILL_FORMAT,
        "version": SKILL_VERSION,
        "space": skill.space,
        "mode": skill.mode,
        "joint_names": list(skill.kinematics_.joint_names),
        "tool_offset": list(skill.tool_offset),
        "held_orientation": None if held is None else held.tolist(),
        "target_joints": skill.target_joints_.tolist(),
        "workspace": getattr(skill, "workspace_", None),
        "urdf": {**urdf_identity(skill.urdf), "base_frame": skill.base_frame,
                 "tool_frame": skill.tool_frame,
                 # where this arm puts the flange: what load() compares
                 "reference_poses": skill.kinematics_.reference_poses().tolist()},
        "params": {
            "n_components": skill.n_components, "k_max": skill.k_max, "theta": skill.theta,
            "stabilize": skill.stabilize, "random_state": skill.random_state,
            "model_params": skill.model_params,
            **{p: getattr(skill, p) for p in plan_params},
        },
    }


def read_skill_metadata(model: TrajectoryModel, path: str | os.PathLike) -> dict:
    """The skill metadata of a loaded model file, of a readable version.

    Raises
    ------
    ModelFileError
        No MotionSkill metadata, or a version this code does not read.
    """
    meta = model.metadata_.get("skill") if isinstance(model.metadata_, dict) else None
    if not isinstance(meta, dict) or meta.get("format") != SKILL_FORMAT:
        raise ModelFileError(
            f"{path}: a TrajectoryModel file without MotionSkill metadata; "
            "train it with MotionSkill (gmmkvs train) to plan arm trajectories")
    if meta.get("version") not in READABLE_SKILL_VERSIONS:
        raise ModelFileError(f"{path}: skill version {meta.get('version')!r} not supported "
                             f"(this code reads {READABLE_SKILL_VERSIONS}); retrain")
    return meta


def check_same_arm(meta: dict, path: str | os.PathLike, kin: ArmKinematics,
                   urdf: str | Path | None, check_urdf: bool) -> None:
    """Refuse a skill trained for other joints or (with ``check_urdf``) another arm.

    The flange poses at the reference joint vectors must agree within
    :data:`FLANGE_POSE_TOLERANCE`; files without them need the same URDF text (SHA-256).
    """
    if tuple(meta["joint_names"]) != tuple(kin.joint_names):
        raise ModelFileError(f"{path}: trained for joints {meta['joint_names']}, "
                             f"this arm has {kin.joint_names}")
    trained = meta["urdf"]
    if check_urdf and "reference_poses" in trained:
        diff = np.abs(np.asarray(trained["reference_poses"], dtype=float) - kin.reference_poses())
        if not diff.max() <= FLANGE_POSE_TOLERANCE:  # also refuses NaN
            raise ModelFileError(
                f"{path}: trained for a different arm: the flange "
                f"({trained.get('tool_frame')} in {trained.get('base_frame')}, URDF "
                f"{trained['source']}) lies {diff.max():.3g} away from where this "
                f"URDF puts {kin.tool_frame} in {kin.base_frame}; retrain with this robot "
                "description, or fix base_frame/tool_frame")
    elif check_urdf and trained["sha256"] != urdf_identity(urdf)["sha256"]:
        raise ModelFileError(
            f"{path}: trained with a different URDF ({trained['source']}); "
            "retrain for this arm or pass check_urdf=False if only comments changed")


def check_model(model: TrajectoryModel, path: str | os.PathLike, space: str, mode: str,
                dim: int) -> None:
    """Refuse a model whose width or mode is not the skill's (``dim`` features)."""
    if model.n_features_in_ != dim or model.mode != mode:
        raise ModelFileError(f"{path}: model has {model.n_features_in_} features "
                             f"in {model.mode} mode; a {space} {mode}-mode "
                             f"skill needs {dim} in {mode} mode")


def held_orientation(meta: dict, path: str | os.PathLike) -> np.ndarray | None:
    """The stored held orientation (3, 3), None, or ModelFileError if not a rotation."""
    held = meta["held_orientation"]
    R = None if held is None else np.asarray(held, dtype=float)
    if R is not None and (R.shape != (3, 3) or not np.all(np.isfinite(R))
                          or not np.allclose(R.T @ R, np.eye(3), atol=1e-6)
                          or np.linalg.det(R) <= 0):
        raise ModelFileError(f"{path}: held_orientation is not a rotation matrix")
    return R
