"""MotionSkill: a learned motion of the AUBO-C5, from joint-space demonstrations to a
validated joint trajectory.

The learning space is a parameter (``space="cartesian"``: the tool position, back to the
joints by IK along the path; ``"joint"``: the six joint positions) and becomes a space
object (:mod:`gmmkvs_ros.robot.spaces`) when the skill is fitted or loaded. The model is a
:class:`~gmmkvs_ros.learning.model.TrajectoryModel` (``mode`` "phase" by default, the
paper's "state" DS selectable). :meth:`MotionSkill.plan` runs its stages in order: the
measured start state -> model space -> rollout to the goal (the learned target or
``plan(goal=...)``) -> joint path (no jump above ``max_joint_step``, ``limit_margin`` from
the limits) -> timing (:func:`~gmmkvs_ros.robot.timing.time_parameterize`) -> the gate
(:func:`~gmmkvs_ros.robot.gate.validate_joint_trajectory`, then the workspace and
self-collision check of :class:`~gmmkvs_ros.robot.collision.WorkspaceGate` on every sample
of the interpolated motion). A failed stage raises
:class:`~gmmkvs_ros.robot.spaces.PlanningError` with the reason; a partial trajectory is never
returned. The file format is in
:mod:`gmmkvs_ros.robot.skill_file`. No ROS here.
"""
from __future__ import annotations

import math
import numbers
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from gmmkvs_ros.robot.collision import (
    WorkspaceError,
    WorkspaceGate,
    WorkspaceReport,
    WorkspaceSettings,
    demonstrated_workspace,
)
from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.robot.gate import ValidationReport, validate_joint_trajectory
from gmmkvs_ros.robot.link_points import CollisionModelError
from gmmkvs_ros.robot.kinematics import (
    DEFAULT_BASE_FRAME,
    DEFAULT_TOOL_FRAME,
    ArmKinematics,
    KinematicsError,
)
from gmmkvs_ros.learning.errors import ModelFileError
from gmmkvs_ros.learning.model import DEFAULT_MAX_STEPS, TrajectoryModel
from gmmkvs_ros.robot.skill_file import (
    check_model,
    check_same_arm,
    held_orientation,
    read_skill_metadata,
    skill_metadata,
)
from gmmkvs_ros.robot.spaces import (
    SPACES,
    CartesianSpace,
    JointSpace,
    PlanningError,
    check_margin,
    make_space,
    resample_path,
)
from gmmkvs_ros.robot.timing import (
    JointLimits,
    JointTrajectory,
    TimingError,
    load_joint_limits,
    time_parameterize,
)
from gmmkvs_ros.errors import RobotError

__all__ = ["MotionSkill", "Plan", "SkillInputError"]

_MODES = ("phase", "state")
_ORIENTATIONS = ("demonstrated", "start")


class SkillInputError(RobotError, ValueError):
    """Bad hyperparameter or demonstrations given to MotionSkill; the message says the fix."""


@dataclass(frozen=True)
class Plan:
    """A validated plan.

    Attributes
    ----------
    trajectory : JointTrajectory
        Passed :func:`validate_joint_trajectory` against the start state.
    tool_path : ndarray (n, 3) or None
        Learned Cartesian tool path (m) the joint path follows (cartesian space), else None.
    joint_path : ndarray (m, 6)
        Geometric joint path before timing.
    final_distance : float
        Distance from where the trajectory ends to the goal (the learned target unless
        ``plan(goal=...)``): metres (tool position, cartesian) or rad (joint).
    timings : dict of str to float
        Seconds spent in ``rollout``, ``ik``, ``timing``, ``validation`` and ``workspace``.
    validation : ValidationReport
    workspace : WorkspaceReport
        The workspace / self-collision verdict (its ``notes`` say when a default box was
        used or a check is switched off).
    """

    trajectory: JointTrajectory
    tool_path: np.ndarray | None
    joint_path: np.ndarray
    final_distance: float
    timings: dict[str, float]
    validation: ValidationReport = field(repr=False, default=None)  # type: ignore[assignment]
    workspace: WorkspaceReport = field(repr=False, default=None)  # type: ignore[assignment]


@contextmanager
def _timed(timings: dict[str, float], stage: str):
    """Record the seconds a ``with`` block takes as ``timings[stage]``."""
    t0 = time.perf_counter()
    yield
    timings[stage] = time.perf_counter() - t0


def _num(name: str, value: Any, lo: float, hi: float = math.inf, *, lo_open: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise SkillInputError(f"{name} must be a finite number, got {value!r}")
    ok = (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        lb = "(" if lo_open else "["
        raise SkillInputError(f"{name} must be in {lb}{lo}, {hi}], got {value!r}")
    return float(value)


class MotionSkill:
    """Learn a motion from joint-space demonstrations, plan validated joint trajectories.

    Parameters
    ----------
    space : {"cartesian", "joint"}
        Learning space (see module docstring).
    n_components, k_max, theta, stabilize, random_state
        Passed to :class:`~gmmkvs_ros.learning.model.TrajectoryModel` (state mode).
    tool_offset : array_like (3,)
        Tool point in the flange frame (m); the Cartesian path is the tool's.
    orientation : {"demonstrated", "start"}
        Cartesian space: tool orientation along the path. "demonstrated" turns smoothly
        (slerp over path progress) from the start orientation to the mean final
        demonstrated orientation; "start" holds the start orientation.
    urdf : str or Path, optional
        URDF path or XML (default config/aubo_c5.urdf).
    base_frame, tool_frame : str
        Frame the Cartesian path is expressed in and the flange link (see
        :class:`~gmmkvs_ros.robot.kinematics.ArmKinematics`; defaults the driver's).
    limits : JointLimits or path, optional
        Joint limits (default :func:`load_joint_limits`).
    rollout_dt : float
        Rollout step (s) of the learned model.
    rollout_tol : float, optional
        Rollout stops within this distance of the target (m or rad); default 1e-3.
    max_duration : float
        Longest rollout (s) before the plan is refused as "does not reach the target".
    max_joint_step : float
        Largest joint change (rad) between consecutive IK solutions.
    path_step : float, optional
        Spacing of the path handed to IK / timing: the rollout polyline is resampled at
        equal arc length <= this. Default 0.005 m (cartesian) or 0.02 rad (joint).
    limit_margin : float
        Distance (rad) every path point keeps from the joint limits.
    min_manipulability : float
        Smallest Yoshikawa manipulability allowed along a Cartesian path.
    model_params : dict, optional
        Extra keyword arguments for TrajectoryModel (e.g. ``{"n_init": 5}``).
    mode : {"phase", "state"}
        TrajectoryModel mode: "phase" (default; GMR of position given the motion's phase,
        exactly from the start to the goal at the demonstrated pace, docs/accuracy.md) or
        "state" (the paper's dynamical system, docs/stability.md).

    Attributes
    ----------
    model_ : TrajectoryModel
    kinematics_ : ArmKinematics
    limits_ : JointLimits
    space_ : CartesianSpace or JointSpace
        The learning space (:mod:`gmmkvs_ros.robot.spaces`): model features, joint path,
        goal check and tool positions (FK) for reporting.
    held_orientation_ : ndarray (3, 3) or None
        Mean final demonstrated tool orientation (cartesian space).
    target_joints_ : ndarray (6,)
        Mean final demonstrated joint state.
    workspace_ : dict or None
        Demonstrated workspace (:func:`~gmmkvs_ros.robot.collision.demonstrated_workspace`:
        bounding box of the link bodies, the link origins and the tool over every
        demonstration sample, m); None for skill files written before it was recorded;
        without ``"envelopes"`` (files written before the bodies were included) it is the
        box of the origins and the tool, and the gate checks only those against it.
    """

    def __init__(
        self,
        space: str = "cartesian",
        n_components: str | int = "kvs",
        k_max: int = 15,
        theta: float | str = "auto",
        stabilize: bool = True,
        random_state: int | None = 0,
        tool_offset: Sequence[float] = (0.0, 0.0, 0.0),
        *,
        orientation: str = "demonstrated",
        urdf: str | Path | None = None,
        base_frame: str = DEFAULT_BASE_FRAME,
        tool_frame: str = DEFAULT_TOOL_FRAME,
        limits: JointLimits | str | Path | None = None,
        rollout_dt: float = 0.01,
        rollout_tol: float | None = None,
        max_duration: float = 60.0,
        max_joint_step: float = 0.1,
        path_step: float | None = None,
        limit_margin: float = 0.05,
        min_manipulability: float = 2e-3,
        model_params: dict | None = None,
        mode: str = "phase",
    ) -> None:
        self.space = space
        self.n_components = n_components
        self.k_max = k_max
        self.theta = theta
        self.stabilize = stabilize
        self.random_state = random_state
        self.tool_offset = tuple(float(v) for v in np.asarray(tool_offset, dtype=float).ravel())
        self.orientation = orientation
        self.urdf = urdf
        self.base_frame = base_frame
        self.tool_frame = tool_frame
        self.limits = limits
        self.rollout_dt = rollout_dt
        self.rollout_tol = rollout_tol
        self.max_duration = max_duration
        self.max_joint_step = max_joint_step
        self.path_step = path_step
        self.limit_margin = limit_margin
        self.min_manipulability = min_manipulability
        self.model_params = dict(model_params or {})
        self.mode = mode

    _PLAN_PARAMS = ("orientation", "rollout_dt", "rollout_tol", "max_duration",
                    "max_joint_step", "path_step", "limit_margin", "min_manipulability")

    def __repr__(self) -> str:
        return (f"MotionSkill(space={self.space!r}, mode={self.mode!r}, "
                f"n_components={self.n_components!r}, "
                f"tool_offset={self.tool_offset})")

    # ------------------------------------------------------------------ checks
    def _validate_params(self) -> None:
        if self.space not in SPACES:
            raise SkillInputError(f"space must be one of {SPACES}, got {self.space!r}")
        if self.mode not in _MODES:
            raise SkillInputError(f"mode must be one of {_MODES}, got {self.mode!r}")
        if self.orientation not in _ORIENTATIONS:
            raise SkillInputError(
                f"orientation must be one of {_ORIENTATIONS}, got {self.orientation!r}")
        if len(self.tool_offset) != 3:
            raise SkillInputError(
                f"tool_offset must be 3 numbers (m, flange frame), got {self.tool_offset}")
        if not all(math.isfinite(v) for v in self.tool_offset):
            raise SkillInputError(f"tool_offset must be finite (m), got {self.tool_offset}")
        _num("rollout_dt", self.rollout_dt, 0.0, 1.0)
        if self.rollout_tol is not None:
            _num("rollout_tol", self.rollout_tol, 0.0, 1.0)
        _num("max_duration", self.max_duration, 0.0)
        # plan() rolls out at most max_duration / rollout_dt steps: bound it, so that a
        # model that never reaches its target is refused in bounded time and memory.
        if self.max_duration / self.rollout_dt > DEFAULT_MAX_STEPS:
            raise SkillInputError(
                f"max_duration / rollout_dt = {self.max_duration / self.rollout_dt:.3g} rollout "
                f"steps; at most {DEFAULT_MAX_STEPS} are allowed: shorten max_duration or "
                "raise rollout_dt")
        _num("max_joint_step", self.max_joint_step, 0.0, math.pi)
        if self.path_step is not None:
            _num("path_step", self.path_step, 0.0, 0.5)
        _num("limit_margin", self.limit_margin, 0.0, 1.0, lo_open=False)
        _num("min_manipulability", self.min_manipulability, 0.0, 1.0, lo_open=False)

    def _setup(self) -> None:
        self._validate_params()
        try:
            self.kinematics_ = ArmKinematics(self.urdf, tool_offset=self.tool_offset,
                                             base_frame=self.base_frame, tool_frame=self.tool_frame)
        except KinematicsError as err:
            raise SkillInputError(str(err)) from err
        lim = self.limits
        try:
            self.limits_ = lim if isinstance(lim, JointLimits) else load_joint_limits(
                lim, kinematics=self.kinematics_)
        except TimingError as err:
            raise SkillInputError(str(err)) from err
        if tuple(self.limits_.joint_names) != tuple(self.kinematics_.joint_names):
            raise SkillInputError("limits and URDF name different joints")
        if self.limit_margin < self.limits_.position_margin:
            raise SkillInputError(
                f"limit_margin {self.limit_margin} is below the validator's position_margin "
                f"{self.limits_.position_margin}: every plan would be refused; raise it")
        self.space_: CartesianSpace | JointSpace = make_space(
            self.space, self.kinematics_, self.limits_, self.limit_margin,
            orientation=self.orientation, min_manipulability=self.min_manipulability)
        self._gates: dict[tuple, WorkspaceGate] = {}

    @property
    def held_orientation_(self) -> np.ndarray | None:
        """Mean final demonstrated tool orientation (3, 3) (cartesian space), else None."""
        return self.space_.held_orientation

    @held_orientation_.setter
    def held_orientation_(self, value: np.ndarray | None) -> None:
        self.space_.held_orientation = value

    def _check_fitted(self) -> None:
        if not hasattr(self, "model_"):
            raise SkillInputError("this MotionSkill is not fitted; call fit() or MotionSkill.load()")

    # ------------------------------------------------------------------ fit
    def fit(self, times: Sequence[np.ndarray], joint_positions: Sequence[np.ndarray]) -> "MotionSkill":
        """Learn from demonstrations.

        Parameters
        ----------
        times : list of ndarray (n_i,)
            Seconds, strictly increasing per demonstration.
        joint_positions : list of ndarray (n_i, 6)
            Joint positions (rad) in :data:`JOINT_NAMES` order.

        Returns
        -------
        self
        """
        self._setup()
        if isinstance(times, np.ndarray) and times.ndim == 1:
            times = [times]
        if isinstance(joint_positions, np.ndarray) and joint_positions.ndim == 2:
            joint_positions = [joint_positions]
        if len(times) != len(joint_positions) or len(times) == 0:
            raise SkillInputError(
                f"need one times array per demonstration: got {len(times)} times and "
                f"{len(joint_positions)} position arrays")
        Q = []
        for i, q in enumerate(joint_positions):
            q = np.asarray(q, dtype=float)
            if q.ndim != 2 or q.shape[1] != 6:
                raise SkillInputError(
                    f"demonstration {i}: joint positions must have shape (n, 6) in order "
                    f"{JOINT_NAMES}, got {q.shape}")
            if not np.all(np.isfinite(q)):
                raise SkillInputError(f"demonstration {i} contains NaN or inf joint positions")
            Q.append(q)
        T = [np.asarray(t, dtype=float) for t in times]
        kin = self.kinematics_
        finals = np.array([q[-1] for q in Q])
        self.target_joints_ = finals.mean(axis=0)
        try:
            self.workspace_ = demonstrated_workspace(kin, Q)
        except CollisionModelError:  # the package's capsules are another arm's: the box of
            # the origins (checked at those only; plan() needs collision_urdf for this arm)
            self.workspace_ = demonstrated_workspace(kin, Q, bodies=False)
        data = self.space_.features(Q)
        model = TrajectoryModel(
            n_components=self.n_components, k_max=self.k_max, theta=self.theta, mode=self.mode,
            stabilize=self.stabilize, random_state=self.random_state, **self.model_params)
        model.fit(data, T)  # ModelInputError (a ValueError) names the problem
        self.model_ = model
        return self

    # ------------------------------------------------------------------ plan
    def plan(
        self,
        q_start: np.ndarray | Sequence[float],
        velocity_scaling: float | None = None,
        acceleration_scaling: float | None = None,
        waypoint_period: float | None = None,
        *,
        current_velocities: np.ndarray | None = None,
        goal: np.ndarray | Sequence[float] | None = None,
        workspace: WorkspaceSettings | None = None,
    ) -> Plan:
        """Plan a validated joint trajectory from the measured joint state to the target.

        Parameters
        ----------
        q_start : array_like (6,)
            Measured joint positions (rad), :data:`JOINT_NAMES` order.
        velocity_scaling, acceleration_scaling : float in (0, 1], optional
            Fractions of the joint limits (default from config/joint_limits.yaml).
        waypoint_period : float, optional
            Spacing (s) of the trajectory points (default from the limits file).
        current_velocities : array_like (6,), optional
            Measured joint velocities for the check of the first segment (default zero).
        goal : array_like, optional
            Where the motion ends instead of the learned target: the tool position (3,)
            in the base frame (m, cartesian space) or the joint vector (6,) (rad, joint
            space). Must be finite and (cartesian) reachable with the held orientation.
        workspace : WorkspaceSettings, optional
            Keep-in box, table and self-collision settings (default
            ``WorkspaceSettings()``: every check on, the demonstrated workspace + 0.1 m).

        Returns
        -------
        Plan

        Raises
        ------
        PlanningError
            With the reason; never a partial trajectory.
        """
        self._check_fitted()
        q0 = self._check_start(q_start, velocity_scaling, acceleration_scaling)
        space, timings = self.space_, {}
        target = self._goal(goal, q0)
        with _timed(timings, "rollout"):
            path = self._rollout(space.to_model(q0), target)
        with _timed(timings, "ik"):
            joint_path, tool_path = space.from_model(path, q0)
            self._check_joint_path(joint_path)
        with _timed(timings, "timing"):
            try:
                traj = time_parameterize(joint_path, self.limits_, velocity_scaling,
                                         acceleration_scaling, waypoint_period, approach_from=q0)
            except TimingError as err:
                raise PlanningError(f"time parameterisation failed: {err}") from err
        with _timed(timings, "validation"):
            report = validate_joint_trajectory(
                traj, self.limits_, q0, current_velocities=current_velocities,
                velocity_scaling=velocity_scaling, acceleration_scaling=acceleration_scaling)
        if not report.ok:
            raise PlanningError("trajectory rejected by validation: " + "; ".join(report.reasons))
        with _timed(timings, "workspace"):
            ws = self.check_workspace(traj, q0, current_velocities, workspace)
        if not ws.ok:
            raise PlanningError(
                "trajectory rejected by the workspace and collision check: " + "; ".join(ws.reasons))
        final = space.distance(traj.positions[-1], target)
        return Plan(traj, tool_path, joint_path, final, timings, report, ws)

    # ------------------------------------------------------------------ plan stages
    def _check_start(self, q_start: Any, velocity_scaling: float | None,
                     acceleration_scaling: float | None) -> np.ndarray:
        """The measured joint state (6,) if it and the scalings can be planned from."""
        lim = self.limits_
        q0 = np.asarray(q_start, dtype=float)
        if q0.shape != (6,) or not np.all(np.isfinite(q0)):
            raise PlanningError(
                f"start joint state must be 6 finite numbers in order {JOINT_NAMES}, got {q_start!r}")
        try:
            lim.scaled(velocity_scaling, acceleration_scaling)
        except TimingError as err:
            raise PlanningError(str(err)) from err
        outside = np.nonzero((q0 < lim.lower) | (q0 > lim.upper))[0]
        if outside.size:
            j = int(outside[0])
            raise PlanningError(
                f"start {JOINT_NAMES[j]} = {q0[j]:.4f} rad is outside its limits "
                f"[{lim.lower[j]}, {lim.upper[j]}]; move the arm back inside first")
        check_margin(q0[None], lim, self.limit_margin, "the start state")
        return q0

    def _goal(self, goal: Any, q0: np.ndarray) -> np.ndarray:
        """The goal in the model's space: the learned target, or a validated ``goal``."""
        if goal is None:
            return np.asarray(self.model_.target_, dtype=float)
        return self.space_.check_goal(goal, q0, self.target_joints_)

    def _rollout(self, x0: np.ndarray, target: np.ndarray) -> np.ndarray:
        """The generated model path from x0 to the target, resampled at ``path_step``."""
        tol = 1e-3 if self.rollout_tol is None else float(self.rollout_tol)
        n_max = int(math.ceil(self.max_duration / self.rollout_dt))
        try:
            # exactly from x0 to exactly the goal (state mode: closed within tol, or an
            # error naming the distance left after max_duration)
            path = self.model_.generate(x0, self.rollout_dt, target, tol=tol,
                                        max_duration=n_max * self.rollout_dt)
        except ValueError as err:
            raise PlanningError(
                f"the learned motion does not reach the goal from this start: {err}") from err
        # Only the path's geometry is used (timing re-times it): resample the rollout
        # polyline at equal spacing <= path_step (small steps for warm-started IK, no
        # micrometre creep near the target).
        step = self.path_step if self.path_step is not None else self.space_.default_path_step
        return resample_path(path, step)

    def _check_joint_path(self, joint_path: np.ndarray) -> None:
        """Refuse a joint path that jumps more than ``max_joint_step`` or nears a limit."""
        steps = np.abs(np.diff(joint_path, axis=0))
        if steps.size and steps.max() > self.max_joint_step:
            i, j = np.unravel_index(int(np.argmax(steps)), steps.shape)
            raise PlanningError(
                f"the joint path jumps {steps[i, j]:.3f} rad on {JOINT_NAMES[j]} between points "
                f"{i} and {i + 1} (threshold {self.max_joint_step}); {self.space_.jump_hint}")
        check_margin(joint_path, self.limits_, self.limit_margin, "the path")

    def workspace_gate(self, settings: WorkspaceSettings | None = None) -> WorkspaceGate:
        """The (cached) workspace and self-collision gate of this skill.

        Raises
        ------
        PlanningError
            The settings or the URDF's collision geometry cannot be used.
        """
        self._check_fitted()
        settings = settings or WorkspaceSettings()
        ws = getattr(self, "workspace_", None)
        key = (settings, repr(ws))  # a replaced workspace_ gets a new gate
        gate = self._gates.get(key)
        if gate is None:
            try:
                gate = WorkspaceGate(self.kinematics_, None, settings, ws)
            except (WorkspaceError, CollisionModelError) as err:
                raise PlanningError(f"workspace check unavailable: {err}") from err
            self._gates[key] = gate
        return gate

    def check_workspace(self, traj: JointTrajectory, q_now: np.ndarray,
                        v_now: np.ndarray | None = None,
                        settings: WorkspaceSettings | None = None) -> WorkspaceReport:
        """Workspace and self-collision verdict on the motion from the measured state.

        Parameters
        ----------
        traj : JointTrajectory
            Passed :func:`validate_joint_trajectory`.
        q_now, v_now : array_like (6,)
            Measured joint positions (rad) and velocities (rad/s, default zero).
        settings : WorkspaceSettings, optional

        Returns
        -------
        WorkspaceReport
        """
        return self.workspace_gate(settings).check(traj, q_now, v_now)

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike) -> None:
        """Write the skill atomically (a TrajectoryModel file with the skill in its metadata)."""
        self._check_fitted()
        try:
            meta = skill_metadata(self, self._PLAN_PARAMS)
        except KinematicsError as err:  # the URDF went away since fit()
            raise SkillInputError(str(err)) from err
        self.model_.save(path, metadata={"skill": meta})

    @classmethod
    def load(cls, path: str | os.PathLike, *, urdf: str | Path | None = None,
             limits: JointLimits | str | Path | None = None,
             check_urdf: bool = True, base_frame: str = DEFAULT_BASE_FRAME,
             tool_frame: str = DEFAULT_TOOL_FRAME) -> "MotionSkill":
        """Read a file written by :meth:`save`.

        Parameters
        ----------
        urdf, limits, base_frame, tool_frame : optional
            The arm to plan for (default the package's). With ``check_urdf`` that arm must
            be kinematically the one the skill was trained with, since a Cartesian skill's
            tool path means nothing on a different arm: its flange poses at reference joint
            values must agree within :data:`~gmmkvs_ros.robot.skill_file.FLANGE_POSE_TOLERANCE` (link names, extra fixed
            links and comments may differ). Files without those poses need the same URDF
            text (SHA-256).

        Raises
        ------
        ModelFileError
            Not a skill file, unsupported version, or trained for another arm / joints.
        """
        model = TrajectoryModel.load(path)
        meta = read_skill_metadata(model, path)
        try:
            p = meta["params"]
            skill = cls(
                space=meta["space"], n_components=p["n_components"], k_max=p["k_max"],
                theta=p["theta"], stabilize=p["stabilize"], random_state=p["random_state"],
                tool_offset=meta["tool_offset"], urdf=urdf, limits=limits,
                base_frame=base_frame, tool_frame=tool_frame,
                model_params=p.get("model_params") or {},
                mode=meta.get("mode", "state"),  # version 1: state mode only
                **{k: p[k] for k in cls._PLAN_PARAMS},
            )
            skill._setup()
            check_same_arm(meta, path, skill.kinematics_, urdf, check_urdf)
            check_model(model, path, skill.space, skill.mode, skill.space_.dim)
            skill.held_orientation_ = held_orientation(meta, path)
            skill.target_joints_ = np.asarray(meta["target_joints"], dtype=float)
            # absent from files written before it was recorded: the gate then uses the
            # configured default box and says so
            skill.workspace_ = meta.get("workspace")
        except ModelFileError:
            raise
        except (KeyError, TypeError, ValueError) as err:
            raise ModelFileError(f"{path}: inconsistent skill metadata ({err}); retrain") from err
        skill.model_ = model
        return skill
