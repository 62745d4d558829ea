"""generator node: plans a joint trajectory with the learned skill and sends it to the controller.

Interfaces
----------
~/generate : std_srvs/Trigger
    Takes the latest ``/joint_states`` (rejected when older than ``max_state_age``, when a
    joint is missing or a value is not finite), plans model -> path -> IK -> timing ->
    validation from it, re-validates the trajectory against the newest measured state
    right before publishing, and publishes a trajectory_msgs/JointTrajectory (stamp 0,
    six joints, velocities in every point, last point at rest) on ``trajectory_topic``.
    ``dry_run: true`` publishes only the preview. The response says the duration, the
    number of points and the predicted final distance to the target.
~/stop : std_srvs/Trigger
    Sends a one-point trajectory holding the current measured position (an empty
    trajectory does not stop joint_trajectory_controller). Sent also in dry-run mode:
    stopping never adds motion.
~/planned_path : nav_msgs/Path, ~/planned_markers : visualization_msgs/MarkerArray
    Preview of the planned tool path (latched), for RViz and Foxglove.
``model_topic`` (default /learner/model) : std_msgs/String, latched
    Each announcement (JSON with ``model_path``) makes the generator load that model.
/diagnostics : diagnostic_msgs/DiagnosticArray

Nothing reaches the controller topic without passing
:func:`gmmkvs_ros.core.timing.validate_joint_trajectory` against the latest measured state.
"""
from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from nav_msgs.msg import Path as PathMsg
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory as JointTrajectoryMsg
from visualization_msgs.msg import MarkerArray

from gmmkvs_ros.conversions import (
    JointNameError,
    joint_state_to_arrays,
    tool_path_markers,
    tool_path_to_path_msg,
    trajectory_to_msg,
    trigger_message,
)
from gmmkvs_ros.core.kinematics import JOINT_NAMES
from gmmkvs_ros.nodes._common import (
    ERROR,
    OK,
    WARN,
    DiagnosticsPublisher,
    ParameterBinding,
    ParameterError,
    ParamSpec,
    run_node,
)

NODE_NAME = "generator"
#: Largest number of poses in the ~/planned_path / ~/planned_markers preview.
MAX_PREVIEW_POINTS = 200
#: Seconds ~/generate waits for a model announced just before it to finish loading.
MODEL_LOAD_WAIT = 15.0


class GenerationError(ValueError):
    """A trajectory was not generated; the message says why and what to do."""


@dataclass(frozen=True)
class GeneratorConfig:
    """Validated generator parameters (see :data:`PARAMS` for their meaning)."""

    model_path: str = "~/gmmkvs_models/skill.json"
    model_topic: str = "/learner/model"
    joint_states_topic: str = "/joint_states"
    trajectory_topic: str = "/joint_trajectory_controller/joint_trajectory"
    frame_id: str = "base_link"
    joint_limits_path: str = ""
    max_state_age: float = 0.5
    max_start_speed: float = 0.01
    dry_run: bool = False
    velocity_scaling: float = 0.5
    acceleration_scaling: float = 0.5
    waypoint_period: float = 0.01
    stop_duration: float = 0.2
    diagnostics_period: float = 1.0
    goal_position: tuple = ()

    @property
    def model_file(self) -> Path:
        return Path(os.path.expanduser(self.model_path))


def _positive(name: str):
    return lambda v: None if v > 0 else f"{name}={v!r} must be greater than 0"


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
    ParamSpec("frame_id", "base_link", "Frame of the previewed tool path"),
    ParamSpec("joint_limits_path", "",
              "Joint limits YAML (empty: the package's config/joint_limits.yaml)", read_only=True),
    ParamSpec("max_state_age", 0.5,
              "Oldest /joint_states (seconds since it was received) a plan may start from",
              min=0.001, max=10.0),
    ParamSpec("max_start_speed", 0.01,
              "rad/s; a plan starts only when every measured joint speed is below this",
              min=0.0, max=1.0, check=_positive("max_start_speed")),
    ParamSpec("dry_run", False, "Plan and publish the preview only; nothing to the controller"),
    ParamSpec("velocity_scaling", 0.5, "Fraction of the joint velocity limits, in (0, 1]",
              min=0.0, max=1.0, check=_positive("velocity_scaling")),
    ParamSpec("acceleration_scaling", 0.5, "Fraction of the joint acceleration limits, in (0, 1]",
              min=0.0, max=1.0, check=_positive("acceleration_scaling")),
    ParamSpec("waypoint_period", 0.01, "Seconds between trajectory points sent to the controller",
              min=0.001, max=1.0),
    ParamSpec("stop_duration", 0.2,
              "time_from_start of the one-point hold trajectory sent by ~/stop", min=0.01, max=5.0),
    ParamSpec("diagnostics_period", 1.0, "Seconds between /diagnostics messages",
              min=0.05, max=60.0, read_only=True),
    ParamSpec("goal_position", [], "Tool goal [x, y, z] (m, base frame) of the next plan; "
              "empty: the learned target (cartesian skills only)", kind="float_list",
              check=_goal),
)


class GeneratorNode(Node):
    """Turns the learned skill into validated controller trajectories on ``~/generate``.

    Parameters
    ----------
    **kwargs
        Forwarded to ``rclpy.node.Node`` (e.g. ``parameter_overrides``, ``context``).

    Raises
    ------
    ParameterError
        A parameter value is rejected (before any interface is created).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._binding = ParameterBinding(self, PARAMS, GeneratorConfig, on_change=self._on_config)
        self.config: GeneratorConfig = self._binding.settings
        from gmmkvs_ros.core.timing import load_joint_limits

        try:
            self._limits = load_joint_limits(self.config.joint_limits_path or None)
        except (ValueError, OSError) as err:  # reported like a bad parameter: exit 2
            raise ParameterError(
                f"node 'generator': joint_limits_path={self.config.joint_limits_path!r} cannot "
                f"be used: {err}; point it at a joint limits YAML or leave it empty") from err
        self._lock = threading.Lock()
        self._loaded = threading.Condition(self._lock)  # notified when a model load ends
        self._loading = 0  # model loads in progress
        self._skill: Any = None
        self._model_info: dict[str, Any] = {"loaded": False}
        self._model_error = ""
        # (monotonic receive time, q (6,), v (6,)); v is zero when the driver sends none
        self._state: tuple[float, np.ndarray, np.ndarray] | None = None
        self._state_error = ""
        self._last: dict[str, Any] = {"result": "nothing generated yet"}
        self._n_published = 0
        self._planned_with: dict[str, Any] = {}  # model info of the latest plan

        latched = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        reliable = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                              reliability=ReliabilityPolicy.RELIABLE)
        self._traj_pub = self.create_publisher(JointTrajectoryMsg, self.config.trajectory_topic,
                                               reliable)
        self._path_pub = self.create_publisher(PathMsg, "~/planned_path", latched)
        self._marker_pub = self.create_publisher(MarkerArray, "~/planned_markers", latched)
        # Three groups: joint states keep arriving while a plan is computed, and a model
        # announcement never waits behind a plan (it swaps the skill under a lock).
        self._state_group = MutuallyExclusiveCallbackGroup()
        self._plan_group = MutuallyExclusiveCallbackGroup()
        self._model_group = MutuallyExclusiveCallbackGroup()
        self._start_state_listener()
        self.create_subscription(String, self.config.model_topic, self._on_model_announcement,
                                 latched, callback_group=self._model_group)
        self.create_service(Trigger, "~/generate", self._on_generate,
                            callback_group=self._plan_group)
        self.create_service(Trigger, "~/stop", self._on_stop, callback_group=self._state_group)
        self._diagnostics = DiagnosticsPublisher(
            self, self._status, period=self.config.diagnostics_period,
            hardware_id="gmmkvs_generator", callback_group=self._model_group)
        if self.config.model_file.is_file():
            self._load_model(self.config.model_file, reason="start-up")
        else:
            self.get_logger().info(
                f"no model at {self.config.model_file} yet; waiting for {self.config.model_topic}")
            # Import the planning stack now, not when the first announcement arrives.
            self._warmup_timer = self.create_timer(0.01, self._warm_up,
                                                   callback_group=self._model_group)
        self.get_logger().info(
            f"generator ready: trajectories to {self.config.trajectory_topic}"
            f"{' (dry run)' if self.config.dry_run else ''}")

    def _on_config(self, cfg: GeneratorConfig) -> None:
        old = self.config
        self.config = cfg
        if cfg.model_path != old.model_path and cfg.model_file.is_file():
            self._load_model(cfg.model_file, reason="model_path changed")

    # -- inputs -----------------------------------------------------------------------
    def _start_state_listener(self) -> None:
        """Take /joint_states in a node and thread of their own.

        rclpy's MultiThreadedExecutor busy-waits while a ready message waits for its
        callback group: with /joint_states at 200 Hz the idle generator used a whole core
        (103 %, against 11 % single-threaded), and plans took ~10x longer than in-process.
        A listener node spun by a SingleThreadedExecutor in a thread takes the states; the
        services and the model topic stay on this node's executor.
        """
        # The listener ignores the process's global ROS arguments (a `__node:=` remap would
        # give it this node's name), so it subscribes to the name resolved here, remaps
        # included.
        topic = self.resolve_topic_name(self.config.joint_states_topic)
        self._listener = Node(f"{self.get_name()}_state_listener", context=self.context,
                              use_global_arguments=False, start_parameter_services=False)
        # Best effort receives from reliable and best-effort publishers alike; only the
        # newest state matters here.
        self._listener.create_subscription(JointState, topic, self._on_joint_state,
                                           qos_profile_sensor_data)
        self._listener_executor = SingleThreadedExecutor(context=self.context)
        self._listener_executor.add_node(self._listener)
        self._listener_thread = threading.Thread(
            target=self._spin_listener, name="joint_states_listener", daemon=True)
        self._listener_thread.start()

    def _spin_listener(self) -> None:
        try:
            self._listener_executor.spin()
        except Exception:  # the context shut down under it (SIGINT/SIGTERM): just end
            pass

    def destroy_node(self) -> None:
        """Stop and join the state listener before the node itself goes."""
        listener = getattr(self, "_listener", None)
        if listener is not None:
            self._listener_executor.shutdown(timeout_sec=2.0)
            self._listener_thread.join(timeout=5.0)
            listener.destroy_node()
            self._listener = None
        super().destroy_node()

    def _on_joint_state(self, msg: JointState) -> None:
        try:
            sample = joint_state_to_arrays(msg, JOINT_NAMES)
        except JointNameError as err:
            with self._lock:
                self._state_error = str(err)
            return
        vel = sample.velocities if sample.velocities is not None else np.zeros_like(sample.positions)
        with self._lock:
            self._state = (time.monotonic(), sample.positions, vel)
            self._state_error = ""

    def _warm_up(self) -> None:
        self._warmup_timer.cancel()
        self.destroy_timer(self._warmup_timer)
        import gmmkvs_ros.core.skill  # noqa: F401

    def _on_model_announcement(self, msg: String) -> None:
        with self._lock:
            self._loading += 1  # a ~/generate arriving now waits for this model
        try:
            try:
                info = json.loads(msg.data)
                path = Path(os.path.expanduser(str(info["model_path"])))
            except (ValueError, KeyError, TypeError) as err:
                self.get_logger().error(f"ignored model announcement without a model_path: {err}")
                return
            self._load_model(path, reason="announcement", announcement=info)
        finally:
            with self._lock:
                self._loading -= 1
                self._loaded.notify_all()

    def _load_model(self, path: Path, *, reason: str, announcement: Mapping | None = None) -> bool:
        from gmmkvs_ros.core.skill import MotionSkill

        t0 = time.perf_counter()
        try:
            skill = MotionSkill.load(str(path))
        except Exception as err:  # a bad file keeps the previous model in service
            text = str(err) if isinstance(err, ValueError) else f"{type(err).__name__}: {err}"
            with self._lock:
                self._model_error = f"could not load {path}: {text}"
            self.get_logger().error(f"model {path} not loaded ({reason}), previous kept: {text}")
            return False
        model = skill.model_
        info = {"loaded": True, "path": str(path), "reason": reason,
                "k": int(model.n_components_), "space": getattr(skill, "space", "?"),
                "load_time": time.perf_counter() - t0}
        if announcement and "sequence" in announcement:
            info["sequence"] = announcement["sequence"]
        with self._lock:
            self._skill = skill
            self._model_info = info
            self._model_error = ""
        self.get_logger().info(f"loaded model {path} (k={info['k']}, space {info['space']}; {reason})")
        return True

    def latest_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The newest measured joint positions (6,) and velocities (6,), checked.

        Raises
        ------
        GenerationError
            No state yet, too old, a joint missing or a value not finite.
        """
        with self._lock:
            state, problem = self._state, self._state_error
        topic = self.config.joint_states_topic
        if problem:
            raise GenerationError(f"latest {topic} rejected: {problem}")
        if state is None:
            raise GenerationError(
                f"no {topic} received yet; is the arm driver (or sim_arm) running?")
        age = time.monotonic() - state[0]
        if age > self.config.max_state_age:
            raise GenerationError(
                f"latest {topic} is {age:.3f} s old (max_state_age {self.config.max_state_age} s); "
                "check that the driver publishes joint states")
        q, v = state[1], state[2]
        if not np.all(np.isfinite(q)):
            raise GenerationError(f"latest {topic} holds non-finite positions {q.tolist()}")
        if not np.all(np.isfinite(v)):
            raise GenerationError(f"latest {topic} holds non-finite velocities {v.tolist()}")
        return q.copy(), v.copy()

    # -- planning ---------------------------------------------------------------------
    def _validate(self, traj: Any, q_now: np.ndarray, v_now: np.ndarray) -> None:
        from gmmkvs_ros.core.timing import validate_joint_trajectory

        cfg = self.config
        report = validate_joint_trajectory(
            traj, self._limits, q_now, current_velocities=v_now,
            velocity_scaling=cfg.velocity_scaling, acceleration_scaling=cfg.acceleration_scaling)
        if not report.ok:
            raise GenerationError("trajectory rejected by validation: " + "; ".join(report.reasons))

    def plan(self) -> tuple[Any, np.ndarray, dict[str, float]]:
        """Plan from the latest state; returns (Plan, tool path (n, 3), timings)."""
        from gmmkvs_ros.core.skill import PlanningError

        cfg = self.config
        with self._lock:
            # A model just announced is being loaded: plan with it, not with the old one.
            self._loaded.wait_for(lambda: self._loading == 0, timeout=MODEL_LOAD_WAIT)
            skill = self._skill
            model_error = self._model_error
            info = dict(self._model_info)
        if skill is None:
            extra = f" ({model_error})" if model_error else ""
            raise GenerationError(
                f"no model loaded{extra}; train one (call /learner/train) or set model_path")
        q0, v0 = self.latest_state()
        if np.max(np.abs(v0)) > cfg.max_start_speed:
            raise GenerationError(
                f"the arm is moving (largest joint speed {np.max(np.abs(v0)):.3f} rad/s > "
                f"max_start_speed {cfg.max_start_speed}); wait until it is at rest or call ~/stop")
        t0 = time.perf_counter()
        try:
            plan = skill.plan(q0, velocity_scaling=cfg.velocity_scaling,
                              acceleration_scaling=cfg.acceleration_scaling,
                              waypoint_period=cfg.waypoint_period, current_velocities=v0,
                              goal=list(cfg.goal_position) or None)
        except PlanningError as err:
            raise GenerationError(f"planning failed: {err}") from err
        t_plan = time.perf_counter() - t0
        tool_path = plan.tool_path
        if tool_path is None:  # joint-space skill: preview the tool through FK
            from gmmkvs_ros.core.kinematics import ArmKinematics

            kin = getattr(skill, "kinematics_", None) or ArmKinematics(
                tool_offset=tuple(getattr(skill, "tool_offset", (0.0, 0.0, 0.0))))
            tool_path = kin.fk_positions(np.asarray(plan.trajectory.positions))
        timings = {"plan": t_plan, **{k: float(v) for k, v in dict(plan.timings).items()}}
        self._planned_with = info
        return plan, np.asarray(tool_path, dtype=float), timings

    def _publish_preview(self, tool_path: np.ndarray) -> None:
        # A display needs no more than a few hundred poses; keep both ends exact.
        if len(tool_path) > MAX_PREVIEW_POINTS:
            idx = np.unique(np.linspace(0, len(tool_path) - 1, MAX_PREVIEW_POINTS).round().astype(int))
            tool_path = tool_path[idx]
        stamp = self.get_clock().now().to_msg()
        self._path_pub.publish(tool_path_to_path_msg(tool_path, self.config.frame_id, stamp))
        self._marker_pub.publish(tool_path_markers(tool_path, self.config.frame_id, stamp))

    def _on_generate(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        t_start = time.perf_counter()
        cfg = self.config
        try:
            plan, tool_path, timings = self.plan()
            traj = plan.trajectory
            if not cfg.dry_run:
                # The only gate: validate against the newest state, right before sending.
                t0 = time.perf_counter()
                self._validate(traj, *self.latest_state())
                msg = trajectory_to_msg(traj)
                timings["final_validation"] = time.perf_counter() - t0
                t0 = time.perf_counter()
                self._traj_pub.publish(msg)
                timings["publish"] = time.perf_counter() - t0
            # The preview follows the trajectory: the arm waits for nothing it does not need.
            t0 = time.perf_counter()
            self._publish_preview(tool_path)
            timings["preview"] = time.perf_counter() - t0
        except (GenerationError, ValueError) as err:
            reason = str(err)
            self._fail(response, reason)
            return response
        except Exception as err:  # never let a planning bug kill the node
            self._fail(response, f"{type(err).__name__}: {err}")
            return response
        times = np.asarray(traj.times)
        fields = {
            "duration": float(times[-1]),
            "points": int(times.shape[0]),
            "final_distance": float(plan.final_distance),
            "final_distance_unit": "m" if self._planned_with.get("space") == "cartesian" else "rad",
            "k": self._planned_with.get("k"),
            "model_path": self._planned_with.get("path"),
            "space": self._planned_with.get("space"),
            "dry_run": bool(cfg.dry_run),
            "published": not cfg.dry_run,
            "timings": timings,
            "total_time": time.perf_counter() - t_start,
        }
        with self._lock:
            self._last = {"result": "ok", **{k: fields[k] for k in ("duration", "points",
                                                                     "final_distance", "dry_run")}}
            if not cfg.dry_run:
                self._n_published += 1
        unit = fields["final_distance_unit"]
        headline = (
            f"{'planned (dry run, not sent)' if cfg.dry_run else 'sent'} trajectory: "
            f"{fields['duration']:.2f} s, {fields['points']} points, predicted final distance "
            f"to target {fields['final_distance']:.4g} {unit}")
        self.get_logger().info(headline)
        response.success = True
        response.message = trigger_message(headline, fields)
        return response

    def _fail(self, response: Trigger.Response, reason: str) -> None:
        with self._lock:
            self._last = {"result": "failed", "reason": reason}
        self.get_logger().error(f"generate failed: {reason}")
        response.success = False
        response.message = trigger_message(f"not generated: {reason}", {"reason": reason})

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        from gmmkvs_ros.core.timing import JointTrajectory

        try:
            q, v = self.latest_state()
            duration = self.stop_time(v)
            hold = JointTrajectory(
                joint_names=tuple(JOINT_NAMES),
                times=np.array([duration]),
                positions=q[None, :],
                velocities=np.zeros((1, q.shape[0])),
                accelerations=np.zeros((1, q.shape[0])),
            )
            self._validate(hold, q, v)
            self._traj_pub.publish(trajectory_to_msg(hold))
        except (GenerationError, ValueError) as err:
            response.success = False
            response.message = trigger_message(f"stop not sent: {err}", {"reason": str(err)})
            self.get_logger().error(response.message)
            return response
        with self._lock:
            self._last = {"result": "stopped", "hold": q.tolist()}
        response.success = True
        response.message = trigger_message(
            f"holding the current position (braking over {duration:.3f} s)",
            {"positions": q.tolist(), "time_from_start": duration})
        self.get_logger().info(f"stop: holding {np.round(q, 4).tolist()}")
        return response

    def stop_time(self, v: np.ndarray) -> float:
        """time_from_start of the hold point so braking stays within the acceleration limits.

        The controller interpolates a cubic from (q, v) to (q, 0) over T; its largest
        acceleration is 4 |v| / T, so T >= 4 |v| / (scaled acceleration limit).
        """
        amax = np.asarray(self._limits.acceleration, float) * self.config.acceleration_scaling
        need = float(np.max(4.0 * np.abs(v) / amax)) * 1.05
        return max(self.config.stop_duration, need)

    # -- diagnostics ------------------------------------------------------------------
    def _status(self) -> tuple[int, str, dict[str, Any]]:
        with self._lock:
            info, model_error, last = dict(self._model_info), self._model_error, dict(self._last)
            state, state_error, n_pub = self._state, self._state_error, self._n_published
        age = None if state is None else time.monotonic() - state[0]
        values: dict[str, Any] = {
            "model_loaded": info.get("loaded", False),
            "model_path": info.get("path", str(self.config.model_file)),
            "k": info.get("k", ""),
            "space": info.get("space", ""),
            "dry_run": self.config.dry_run,
            "joint_state_age": "none" if age is None else f"{age:.3f}",
            "trajectories_published": n_pub,
            **{f"last_{k}": v for k, v in last.items() if k != "hold"},
        }
        if model_error:
            values["model_error"] = model_error
        if state_error:
            return ERROR, state_error, values
        if not info.get("loaded"):
            return WARN, "no model loaded", values
        if age is None or age > self.config.max_state_age:
            return WARN, "no fresh joint states", values
        return OK, "ready" + (" (dry run)" if self.config.dry_run else ""), values


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run gmmkvs_ros generator``; exit 0 on SIGINT/SIGTERM, 2 on bad parameters."""
    return run_node(GeneratorNode, args, multithreaded=True, num_threads=4)


if __name__ == "__main__":
    sys.exit(main())
