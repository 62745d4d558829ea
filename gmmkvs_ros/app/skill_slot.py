"""The skill a generator plans with, and the robot description it is loaded for (no ROS).

:class:`SkillSlot` holds the generator node's model state: the loaded
:class:`~gmmkvs_ros.robot.skill.MotionSkill`, the robot description (URDF, frames) and the
joint limits of that arm. Models come from a file at start-up, from announcements (JSON with
``model_path``) and again whenever a new robot description arrives, since a skill's
kinematics belong to one arm. A bad file or description keeps what was in service. A plan
that starts while a model is being loaded waits for it (:meth:`SkillSlot.snapshot`), so it
never plans with the model an announcement just replaced.
"""
from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any, Mapping, NamedTuple

from gmmkvs_ros.robot.kinematics import RobotDescription
from gmmkvs_ros.robot.timing import JointLimits, load_joint_limits

__all__ = ["MODEL_LOAD_WAIT", "SkillSlot", "SlotSnapshot"]

#: Seconds a plan waits for a model announced just before it to finish loading.
MODEL_LOAD_WAIT = 15.0


class SlotSnapshot(NamedTuple):
    """The slot at one instant."""

    skill: Any                      # MotionSkill or None
    info: dict                      # loaded, path, reason, k, space, load_time[, sequence]
    model_error: str
    description: RobotDescription | None
    description_error: str


class SkillSlot:
    """The generator's model and robot description, loaded and swapped thread-safely.

    Parameters
    ----------
    joint_limits_path : str or None
        Joint limits YAML (None: the package's); combined with each description's URDF.
    log : logger-like
        Has ``info(str)`` and ``error(str)`` (the node's logger).

    Raises
    ------
    ValueError, OSError
        The joint limits cannot be loaded.
    """

    def __init__(self, joint_limits_path: str | None, log: Any) -> None:
        self._limits_path = joint_limits_path
        self.limits: JointLimits = load_joint_limits(joint_limits_path)
        self._log = log
        self._lock = threading.Lock()
        self._loaded = threading.Condition(self._lock)  # notified when a model load ends
        self._loading = 0  # model loads in progress
        self._skill: Any = None
        self._info: dict[str, Any] = {"loaded": False}
        self._error = ""
        self._description: RobotDescription | None = None
        self._description_error = ""
        self._pending: tuple[Path, str, Mapping | None] | None = None

    def snapshot(self, wait: float = 0.0) -> SlotSnapshot:
        """The current state; with ``wait`` > 0 first waits up to that long for loads in
        progress (a model just announced is planned with, not the old one)."""
        with self._lock:
            if wait > 0:
                self._loaded.wait_for(lambda: self._loading == 0, timeout=wait)
            return SlotSnapshot(self._skill, dict(self._info), self._error, self._description,
                                self._description_error)

    def description_failed(self, why: str) -> None:
        """A description was refused (the one in use, if any, stays)."""
        with self._lock:
            self._description_error = why

    def _begin(self) -> None:
        with self._lock:
            self._loading += 1

    def _end(self) -> None:
        with self._lock:
            self._loading -= 1
            self._loaded.notify_all()

    def announce(self, text: str) -> None:
        """Load the model an announcement (JSON with ``model_path``) names; bad ones are logged."""
        self._begin()  # a plan arriving now waits for this model
        try:
            try:
                info = json.loads(text)  # RecursionError: '[' * 100000 from anyone
                if not isinstance(info, dict) or not isinstance(info.get("model_path"), str):
                    raise TypeError("not a JSON object with a model_path string")
                path = Path(os.path.expanduser(info["model_path"]))
            except (ValueError, TypeError, RecursionError) as err:
                self._log.error(f"ignored model announcement without a model_path: {str(err)[:200]}")
                return
            self.load(path, reason="announcement", announcement=info)
        finally:
            self._end()

    def set_description(self, desc: RobotDescription) -> None:
        """Plan for this description from now on: its limits, then the model reloaded for it."""
        limits = load_joint_limits(self._limits_path, kinematics=desc.kinematics())
        with self._lock:
            if desc == self._description:  # the same URDF latched again
                return
            loaded = self._info.get("path") if self._info.get("loaded") else None
            if self._description is not None and self._description != desc:
                # the skill's kinematics are the old arm's: nothing plans with them again
                self._skill, self._info = None, {"loaded": False}
                self._error = "unloaded: the robot description changed"
            self._description, self.limits, self._description_error = desc, limits, ""
            pending, self._pending = self._pending, None
            self._loading += 1  # a plan arriving now waits for the model reload
        self._log.info(
            f"robot description from {desc.source}: base {desc.base_frame}, flange {desc.tool_frame}")
        try:
            if pending is not None:
                self.load(pending[0], reason=pending[1], announcement=pending[2])
            elif loaded is not None:  # a new description: the model must fit it
                self.load(Path(loaded), reason=f"robot description from {desc.source}")
        finally:
            self._end()

    def load(self, path: Path, *, reason: str, announcement: Mapping | None = None) -> bool:
        """Load the skill at ``path`` for the current description; False when it was kept
        for later (no description yet) or refused (the previous model stays)."""
        from gmmkvs_ros.robot.skill import MotionSkill

        with self._lock:
            desc = self._description
            if desc is None:  # topic source: loaded once the description arrives
                self._pending = (path, reason, announcement)
        if desc is None:
            self._log.info(f"model {path} waits for the robot description")
            return False
        t0 = time.perf_counter()
        try:
            skill = MotionSkill.load(str(path), urdf=desc.urdf, base_frame=desc.base_frame,
                                     tool_frame=desc.tool_frame)
        except Exception as err:  # a bad file keeps the previous model in service
            text = str(err) if isinstance(err, ValueError) else f"{type(err).__name__}: {err}"
            with self._lock:
                self._error = f"could not load {path}: {text}"
            self._log.error(f"model {path} not loaded ({reason}), previous kept: {text}")
            return False
        model = skill.model_
        info = {"loaded": True, "path": str(path), "reason": reason,
                "k": int(model.n_components_), "space": getattr(skill, "space", "?"),
                "load_time": time.perf_counter() - t0}
        if announcement and "sequence" in announcement:
            info["sequence"] = announcement["sequence"]
        with self._lock:
            self._skill, self._info, self._error = skill, info, ""
        self._log.info(f"loaded model {path} (k={info['k']}, space {info['space']}; {reason})")
        return True
