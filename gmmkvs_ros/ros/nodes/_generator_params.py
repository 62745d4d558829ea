"""The generator node's parameters: one ParamSpec table and the settings class built from it.

docs/nodes.md documents each parameter; :mod:`gmmkvs_ros.ros.nodes.generator` is the node.
Kept apart from the node so the node module holds only the adapter (services, topics and
the single path to the controller).
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from gmmkvs_ros.robot.kinematics import DEFAULT_BASE_FRAME, DEFAULT_TOOL_FRAME
from gmmkvs_ros.ros.params import ParamSpec, positive, settings_from


#: Coarse reach check of goal_position (m from the base origin); the plan checks the goal
#: exactly by IK with the demonstrated final orientation.
GOAL_MAX_RADIUS = 1.0


def _goal(v) -> str | None:
    if len(v) == 0:
        return None
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        return f"goal_position={list(v)!r} must be empty or 3 finite numbers [x, y, z] (m)"
    if math.hypot(*v) > GOAL_MAX_RADIUS:
        return (f"goal_position={list(v)!r} is {math.hypot(*v):.3f} m from the base, beyond "
                f"the arm's reach ({GOAL_MAX_RADIUS} m)")
    return None


def _box(name: str, allow_empty: bool):
    def check(v):
        if allow_empty and len(v) == 0:
            return None
        if len(v) != 6:
            return (f"{name} has {len(v)} elements; give 6 [x_min, y_min, z_min, x_max, y_max, "
                    f"z_max] (m, base frame){' or [] for the demonstrated workspace' if allow_empty else ''}")
        if any(lo >= hi for lo, hi in zip(v[:3], v[3:])):
            return f"{name}={list(v)!r}: every minimum must be below its maximum"
        return None
    return check


def _topic(name: str):
    return lambda v: None if v.startswith("/") or v.startswith("~/") else (
        f"{name}={v!r} must be an absolute topic name (start with /)")


PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("model_path", "~/gmmkvs_models/skill.json",
              "Model file loaded at start-up (if present); announcements on model_topic replace it"),
    ParamSpec("model_topic", "/learner/model", "Latched std_msgs/String model announcements",
              read_only=True, check=_topic("model_topic")),
    ParamSpec("joint_states_topic", "/joint_states", "Measured sensor_msgs/JointState",
              read_only=True, check=_topic("joint_states_topic")),
    ParamSpec("trajectory_topic", "/joint_trajectory_controller/joint_trajectory",
              "trajectory_msgs/JointTrajectory topic of the controller (published reliable)",
              read_only=True, check=_topic("trajectory_topic")),
    ParamSpec("robot_description_source", "file",
              "file: the URDF at urdf_path; topic: the latched /robot_description the driver "
              "publishes", choices=("file", "topic"), read_only=True),
    ParamSpec("urdf_path", "", "URDF file when robot_description_source is file (empty: the "
              "package's config/aubo_c5.urdf)", read_only=True),
    ParamSpec("base_frame", DEFAULT_BASE_FRAME,
              "Link the plan and the preview are expressed in (fixed to the URDF root)",
              read_only=True),
    ParamSpec("tool_frame", DEFAULT_TOOL_FRAME,
              "Flange link the learned tool path is of (tool_offset is applied to it)",
              read_only=True),
    ParamSpec("joint_limits_path", "",
              "Joint limits YAML (empty: the package's config/joint_limits.yaml)", read_only=True),
    ParamSpec("max_state_age", 0.5,
              "Oldest /joint_states (seconds since it was received, and of its header stamp "
              "against this node's clock) a plan may start from",
              min=0.001, max=10.0),
    ParamSpec("max_start_speed", 0.01,
              "rad/s; a plan starts only when every measured joint speed is below this",
              min=0.0, max=1.0, check=positive("max_start_speed")),
    ParamSpec("dry_run", False, "Plan and publish the preview only; nothing to the controller"),
    ParamSpec("velocity_scaling", 0.5, "Fraction of the joint velocity limits, in (0, 1]",
              min=0.0, max=1.0, check=positive("velocity_scaling")),
    ParamSpec("acceleration_scaling", 0.5, "Fraction of the joint acceleration limits, in (0, 1]",
              min=0.0, max=1.0, check=positive("acceleration_scaling")),
    ParamSpec("waypoint_period", 0.01, "Seconds between trajectory points sent to the controller",
              min=0.001, max=1.0),
    ParamSpec("stop_duration", 0.2,
              "Shortest time_from_start of the ~/stop point (the hold time of an arm at rest)",
              min=0.01, max=5.0),
    ParamSpec("stop_acceleration_scaling", 1.0,
              "Fraction of the joint acceleration limits ~/stop may brake with, in (0, 1]",
              min=0.0, max=1.0, check=positive("stop_acceleration_scaling")),
    ParamSpec("state_conflict_window", 10.0,
              "Seconds ~/generate is refused after two streams of the arm's joints were seen "
              "(stamps or sequence numbers going back)", min=0.0, max=3600.0),
    ParamSpec("diagnostics_period", 1.0, "Seconds between /diagnostics messages",
              min=0.05, max=60.0, read_only=True),
    ParamSpec("goal_position", [], "Tool goal [x, y, z] (m, base frame) of the next plan; "
              "empty: the learned target (cartesian skills only)", kind="float_list",
              check=_goal),
    ParamSpec("check_workspace", True,
              "Refuse motions taking a link origin or the tool out of the keep-in box or "
              "below table_height + table_margin (false: OFF, warned on every request)"),
    ParamSpec("check_self_collision", True,
              "Refuse motions where the URDF's link capsules come within self_collision_margin "
              "(false: OFF, warned on every request)"),
    ParamSpec("workspace_box", [], "Keep-in box [x_min, y_min, z_min, x_max, y_max, z_max] (m, "
              "base frame); [] = the skill's demonstrated workspace + workspace_margin",
              kind="float_list", min=-5.0, max=5.0, check=_box("workspace_box", True)),
    ParamSpec("workspace_margin", 0.10, "m added around the demonstrated workspace",
              min=0.0, max=2.0),
    ParamSpec("default_workspace_box", [-1.0, -1.0, -1.0, 1.0, 1.0, 1.25],
              "Keep-in box (m) for skills that store no demonstrated workspace (older files)",
              min=-5.0, max=5.0, check=_box("default_workspace_box", False)),
    ParamSpec("table_height", 0.0, "z (m, base frame) of the table surface", min=-2.0, max=2.0),
    ParamSpec("table_margin", 0.03,
              "m every link body, link origin and the tool keep above the table",
              min=0.0, max=1.0),
    ParamSpec("self_collision_margin", 0.005, "m the link capsules keep from each other",
              min=0.0, max=0.2),
    ParamSpec("collision_sample_rate", 200.0,
              "Hz at which the interpolated motion is checked (the controller's rate)",
              min=10.0, max=10000.0),
    ParamSpec("collision_urdf", "", "URDF whose <collision> cylinders are the link capsules, "
              "attached to the arm by joint name (empty: the package's config/aubo_c5.urdf)"),
)


@settings_from(PARAMS)
class GeneratorConfig:
    """Validated generator parameters (fields, defaults and meaning: :data:`PARAMS`)."""

    @property
    def model_file(self) -> Path:
        return Path(os.path.expanduser(self.model_path))

    def workspace_settings(self) -> Any:
        """The :class:`~gmmkvs_ros.robot.collision.WorkspaceSettings` of these parameters."""
        from gmmkvs_ros.robot.collision import WorkspaceSettings

        return WorkspaceSettings(
            check_workspace=self.check_workspace, check_self_collision=self.check_self_collision,
            workspace_box=tuple(self.workspace_box) or None,
            workspace_margin=self.workspace_margin,
            default_workspace_box=tuple(self.default_workspace_box),
            table_height=self.table_height, table_margin=self.table_margin,
            self_collision_margin=self.self_collision_margin,
            sample_rate=self.collision_sample_rate,
            collision_urdf=os.path.expanduser(self.collision_urdf) or None)
