"""generator node: plans a joint trajectory with the learned skill and sends it to the controller.

The node is the ROS adapter; the logic is ROS-free: the model and robot description in
:class:`gmmkvs_ros.app.skill_slot.SkillSlot`, planning and answers in
:mod:`gmmkvs_ros.app.generation`, the stop in :mod:`gmmkvs_ros.robot.stopping` and
:mod:`gmmkvs_ros.robot.braking`, the joint states in :mod:`gmmkvs_ros.robot.state_monitor`,
execution (FollowJointTrajectory or the topic) in :mod:`gmmkvs_ros.ros.nodes._execution`.
docs/nodes.md documents every interface and parameter.

Interfaces: ``~/generate`` and ``~/stop`` (std_srvs/Trigger), ``~/planned_path`` and
``~/planned_markers`` (preview, latched), ``~/execution`` (each goal's state, latched), the
subscriptions ``joint_states_topic``, ``model_topic`` and ``/robot_description``
(``robot_description_source: topic``), and /diagnostics.

``~/generate`` plans from the newest good joint state (fresh, one stream, at rest) and
succeeds once the goal is accepted (``wait_for_result: true``: once the motion ended).
``~/stop`` invalidates every plan in progress and sends the braking plan from the state
:func:`~gmmkvs_ros.robot.stopping.brake_source` picks; with a goal active the braking goal
preempts it, and with no fresh measured state the goal is canceled instead. It is never
refused because the arm is near a limit or fast, and is sent in dry-run mode too.

Nothing reaches the controller except through ``GeneratorNode._send_to_controller``: a plan
must carry the stop token it was started with (a ``~/stop`` since then cancels it) and pass
:func:`gmmkvs_ros.robot.gate.validate_joint_trajectory` and the workspace and self-collision
check (:class:`gmmkvs_ros.robot.collision.WorkspaceGate`) against the newest measured state;
a stop must pass :func:`gmmkvs_ros.robot.braking.check_braking`.
"""
from __future__ import annotations

import os
import sys
import threading
import time
from typing import Any, Sequence

import numpy as np
from nav_msgs.msg import Path as PathMsg
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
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

from gmmkvs_ros.ros.conversions import (
    JointNameError,
    joint_state_to_arrays,
    tool_path_markers,
    tool_path_to_path_msg,
    trajectory_to_msg,
    trigger_message,
)
from gmmkvs_ros.robot.kinematics import KinematicsError, load_robot_description
from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.ros.params import ParameterBinding, ParameterError
from gmmkvs_ros.app import generation
from gmmkvs_ros.app.skill_slot import MODEL_LOAD_WAIT, SkillSlot
from gmmkvs_ros.robot.state_monitor import JointStateMonitor, MotionState, StateError
from gmmkvs_ros.ros.nodes._common import ERROR, OK, WARN, DiagnosticsPublisher, run_node
from gmmkvs_ros.ros.nodes._generator_params import PARAMS, GeneratorConfig
from gmmkvs_ros.ros.nodes._execution import (
    EXECUTION_PARAMS,
    ControllerExecution,
    ExecutionError,
    Outcome,
    headline,
)
from gmmkvs_ros.errors import RosError

NODE_NAME = "generator"
#: Largest number of poses in the ~/planned_path / ~/planned_markers preview.
MAX_PREVIEW_POINTS = 200
#: Latched URDF of the arm (robot_state_publisher), read with robot_description_source: topic.
ROBOT_DESCRIPTION_TOPIC = "/robot_description"


class GenerationError(RosError, ValueError):
    """A trajectory was not generated; the message says why and what to do."""


class CancelledByStop(GenerationError):
    """A ``~/stop`` came while the plan was being computed: it is never sent."""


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
        try:  # the model, the robot description and its joint limits
            self._slot = SkillSlot(self.config.joint_limits_path or None, self.get_logger())
        except (ValueError, OSError) as err:  # reported like a bad parameter: exit 2
            raise ParameterError(
                f"node 'generator': joint_limits_path={self.config.joint_limits_path!r} cannot "
                f"be used: {err}; point it at a joint limits YAML or leave it empty") from err
        self._lock = threading.Lock()
        self._states = JointStateMonitor(self.config.joint_states_topic, len(JOINT_NAMES),
                                         conflict_window=self.config.state_conflict_window)
        # Stop token: a plan takes it when it starts; ~/stop bumps it, so a plan computed
        # across a stop is never sent. _send_lock makes "check the token, send" atomic
        # against a stop's "bump, brake".
        self._send_lock = threading.RLock()
        self._token = 0
        self._n_stops = 0
        self._n_cancelled = 0
        # What the controller was last sent: (monotonic send time, q (6,), v (6,) it was
        # checked against, core JointTrajectory); a stop without joint states brakes from it.
        self._commanded: tuple[float, np.ndarray, np.ndarray, Any] | None = None
        self._last: dict[str, Any] = {"result": "nothing generated yet"}
        self._n_published = 0
        self._planned_with: dict[str, Any] = {}  # model info of the latest plan
        self._planned_skill: Any = None  # the skill of the latest plan (its workspace gate)
        self._warn_checks_off(self.config)
        if self.config.robot_description_source == "file":  # before any thread starts
            try:
                self._slot.set_description(load_robot_description(
                    self.config.urdf_path or None, base_frame=self.config.base_frame,
                    tool_frame=self.config.tool_frame))
            except (KinematicsError, ValueError, OSError) as err:
                raise ParameterError(
                    f"node 'generator': {err}; set urdf_path, base_frame and tool_frame for "
                    "this arm, or robot_description_source: topic") from err

        self._create_interfaces()
        if os.path.isfile(self.config.model_file):
            self._slot.load(self.config.model_file, reason="start-up")
        else:
            self.get_logger().info(
                f"no model at {self.config.model_file} yet; waiting for {self.config.model_topic}")
            # Import the planning stack now, not when the first announcement arrives.
            self._warmup_timer = self.create_timer(0.01, self._warm_up,
                                                   callback_group=self._model_group)
        self.get_logger().info(
            f"generator ready: trajectories to the {self._execution.target}"
            f"{' (dry run)' if self.config.dry_run else ''}")

    def _create_interfaces(self) -> None:
        """Execution, publishers, subscriptions, services and diagnostics (from __init__)."""
        latched = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        # Exits (ParameterError) when execution: action and control_msgs is missing.
        self._execution = ControllerExecution(
            self, self.config.trajectory_topic,
            on_outcome=lambda _o: getattr(self, "_diagnostics", None) and self._diagnostics.publish(),
            specs=EXECUTION_PARAMS)  # the generator's second parameter table
        self._path_pub = self.create_publisher(PathMsg, "~/planned_path", latched)
        self._marker_pub = self.create_publisher(MarkerArray, "~/planned_markers", latched)
        # Three groups: joint states keep arriving while a plan is computed, and a model
        # announcement never waits behind a plan (it swaps the skill under a lock).
        self._state_group = MutuallyExclusiveCallbackGroup()
        # Reentrant, with a non-blocking lock in _on_generate: a request that arrives while
        # one is served is refused as busy at once instead of waiting in the queue, where it
        # would take a fresh stop token after a ~/stop and move the arm (attack finding).
        self._plan_group = ReentrantCallbackGroup()
        self._generate_busy = threading.Lock()
        self._model_group = MutuallyExclusiveCallbackGroup()
        self._start_state_listener()
        if self.config.robot_description_source == "topic":
            self._slot.description_failed(  # the name after remapping, as the user set it
                f"nothing received on {self.resolve_topic_name(ROBOT_DESCRIPTION_TOPIC)} yet")
            self.create_subscription(String, ROBOT_DESCRIPTION_TOPIC, self._on_robot_description,
                                     latched, callback_group=self._model_group)
        self.create_subscription(String, self.config.model_topic,
                                 lambda msg: self._slot.announce(msg.data), latched,
                                 callback_group=self._model_group)
        self.create_service(Trigger, "~/generate", self._on_generate,
                            callback_group=self._plan_group)
        self.create_service(Trigger, "~/stop", self._on_stop, callback_group=self._state_group)
        self._diagnostics = DiagnosticsPublisher(
            self, self._status, period=self.config.diagnostics_period,
            hardware_id="gmmkvs_generator", callback_group=self._model_group)

    def _on_config(self, cfg: GeneratorConfig) -> None:
        old = self.config
        self.config = cfg
        self._warn_checks_off(cfg)
        self._states.conflict_window = cfg.state_conflict_window
        if cfg.model_path != old.model_path and os.path.isfile(cfg.model_file):
            self._slot.load(cfg.model_file, reason="model_path changed")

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
        if getattr(self, "_execution", None) is not None:
            self._execution.destroy()
        super().destroy_node()

    def _on_joint_state(self, msg: JointState, info: Any) -> None:
        """Feed one message to the state monitor (``info``: rclpy's message info dict)."""
        received = time.monotonic()
        clock = self.get_clock().now().nanoseconds * 1e-9
        try:
            sample = joint_state_to_arrays(msg, JOINT_NAMES)
        except JointNameError as err:
            if set(JOINT_NAMES) - set(msg.name):
                self._states.ignore(str(err))  # not the arm's state (a gripper, another arm)
            else:
                self._states.malformed(str(err), received)
            return
        seq = info.get("publication_sequence_number") if isinstance(info, dict) else None
        self._states.add(received, clock, sample.stamp, sample.positions, sample.velocities,
                         sample.velocity_problem, seq, max_stamp_offset=self.config.max_state_age)

    def _warm_up(self) -> None:
        self._warmup_timer.cancel()
        self.destroy_timer(self._warmup_timer)
        import gmmkvs_ros.robot.skill  # noqa: F401

    def _on_robot_description(self, msg: String) -> None:
        cfg = self.config
        try:
            desc = load_robot_description(msg.data, base_frame=cfg.base_frame,
                                          tool_frame=cfg.tool_frame,
                                          source=self.resolve_topic_name(ROBOT_DESCRIPTION_TOPIC))
            self._slot.set_description(desc)
        except (KinematicsError, ValueError, OSError) as err:  # keep what was in use
            self._slot.description_failed(str(err))
            self.get_logger().error(f"robot description not used: {err}")

    @property
    def _limits(self) -> Any:
        """Joint limits of the arm in use (its URDF's, combined with joint_limits_path)."""
        return self._slot.limits

    def _state_publishers(self) -> str:
        """Who publishes on the state topic (graph), for refusals and diagnostics."""
        try:
            infos = self.get_publishers_info_by_topic(
                self.resolve_topic_name(self.config.joint_states_topic))
        except Exception:  # the graph is unavailable (shutting down): say nothing
            return ""
        return f"{len(infos)}: " + ", ".join(
            sorted(f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos)) if infos else "0"

    def motion_state(self) -> MotionState:
        """The newest good joint state a plan may start from, with its speed, checked.

        Raises
        ------
        GenerationError
            See :meth:`gmmkvs_ros.robot.state_monitor.JointStateMonitor.motion_state`, plus
            the arm moving faster than ``max_start_speed``.
        """
        cfg = self.config
        try:
            state = self._states.motion_state(
                time.monotonic(), self.get_clock().now().nanoseconds * 1e-9, cfg.max_state_age,
                publishers=self._state_publishers())
        except StateError as err:
            raise GenerationError(str(err)) from err
        speed = float(np.max(state.peak_speed))
        if speed > cfg.max_start_speed:
            how = "" if state.velocity_source == "published" else f", {state.velocity_source}"
            raise GenerationError(
                f"the arm is moving (largest joint speed {speed:.3f} rad/s{how} > "
                f"max_start_speed {cfg.max_start_speed}); wait until it is at rest or call ~/stop")
        return state

    def latest_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions (6,) and velocities (6,) of :meth:`motion_state` (an arm at rest)."""
        state = self.motion_state()
        return state.sample.positions.copy(), state.velocities.copy()

    def _warn_checks_off(self, cfg: GeneratorConfig) -> None:
        for name in ("check_workspace", "check_self_collision"):
            if not getattr(cfg, name):
                self.get_logger().warning(
                    f"{name} is false: trajectories are sent WITHOUT that check; set it true "
                    "unless the motion is watched with the e-stop in hand")

    def _check_workspace(self, traj: Any, q_now: np.ndarray, v_now: np.ndarray) -> Any:
        """The workspace / self-collision verdict of the planning skill; raises when refused."""
        from gmmkvs_ros.robot.spaces import PlanningError

        try:
            report = self._planned_skill.check_workspace(
                traj, q_now, v_now, self.config.workspace_settings())
        except PlanningError as err:
            raise GenerationError(str(err)) from err
        if not report.ok:
            raise GenerationError("trajectory rejected by the workspace and collision check: "
                                  + "; ".join(report.reasons))
        return report

    # -- planning ---------------------------------------------------------------------
    def _validate(self, traj: Any, q_now: np.ndarray, v_now: np.ndarray) -> None:
        from gmmkvs_ros.robot.gate import validate_joint_trajectory

        cfg = self.config
        report = validate_joint_trajectory(
            traj, self._limits, q_now, current_velocities=v_now,
            velocity_scaling=cfg.velocity_scaling, acceleration_scaling=cfg.acceleration_scaling)
        if not report.ok:
            raise GenerationError("trajectory rejected by validation: " + "; ".join(report.reasons))

    def plan(self) -> tuple[Any, np.ndarray, dict[str, float]]:
        """Plan from the newest good state; returns (Plan, tool path (n, 3), timings)."""
        from gmmkvs_ros.robot.spaces import PlanningError

        cfg = self.config
        # A model just announced is being loaded: plan with it, not with the old one.
        snap = self._slot.snapshot(wait=MODEL_LOAD_WAIT)
        why = generation.refusal(snap)
        if why:
            raise GenerationError(why)
        q0, v0 = self.latest_state()
        try:
            plan, tool_path, timings = generation.plan_motion(
                snap.skill, q0, v0, velocity_scaling=cfg.velocity_scaling,
                acceleration_scaling=cfg.acceleration_scaling, waypoint_period=cfg.waypoint_period,
                workspace=cfg.workspace_settings(), goal=list(cfg.goal_position) or None)
        except PlanningError as err:
            raise GenerationError(f"planning failed: {err}") from err
        self._planned_with = snap.info
        self._planned_skill = snap.skill
        return plan, tool_path, timings

    def _publish_preview(self, tool_path: np.ndarray) -> None:
        # A display needs no more than a few hundred poses; keep both ends exact.
        if len(tool_path) > MAX_PREVIEW_POINTS:
            idx = np.unique(np.linspace(0, len(tool_path) - 1, MAX_PREVIEW_POINTS).round().astype(int))
            tool_path = tool_path[idx]
        stamp = self.get_clock().now().to_msg()
        self._path_pub.publish(tool_path_to_path_msg(tool_path, self.config.base_frame, stamp))
        self._marker_pub.publish(tool_path_markers(tool_path, self.config.base_frame, stamp))

    # -- the one way to the controller ---------------------------------------------------
    def _take_token(self) -> int:
        """The stop token a plan starts with; a later ~/stop makes it stale."""
        with self._send_lock:
            return self._token

    def _send_to_controller(self, traj: Any, token: int, *,
                            brake_from: tuple[np.ndarray, np.ndarray] | None = None,
                            timings: dict[str, float] | None = None) -> Outcome:
        """Check ``traj`` once more and hand it to the controller: the ONLY way there.

        1. its message is built, then its gate runs on it: a motion (``brake_from`` None)
           must pass every state check on the NEWEST state (fresh, one stream, at rest) and
           :func:`validate_joint_trajectory` and the planning skill's workspace and
           self-collision gate from it, so the approach segment from where the arm is now
           stays within the limits and the workspace; a stop :func:`check_braking` from the
           state it was planned from (holding still adds no motion: no workspace check);
        2. under ``_send_lock`` (a stop's "bump the token, send the brake" holds it too, so
           nothing slips between), ``token`` must still be current: a ``~/stop`` since the
           plan started cancels it (:class:`CancelledByStop`);
        3. :meth:`_deliver` sends it, and it becomes the commanded trajectory; returns the
           :class:`~gmmkvs_ros.ros.nodes._execution.Outcome` (goal accepted, or published).

        The gate runs outside the lock, so a stop never waits for a long validation; the
        state it checks is as old as the validation takes (tens of ms at the defaults).

        Parameters
        ----------
        traj : gmmkvs_ros.robot.timing.JointTrajectory
            In :data:`JOINT_NAMES` order.
        token : int
            From :meth:`_take_token` when the plan started (a stop passes its own).
        brake_from : (q (6,), v (6,)) or None
            The state a braking plan starts from; None for a motion.
        timings : dict, optional
            Gets ``final_workspace`` (s spent in the workspace gate).

        Raises
        ------
        GenerationError
            Cancelled, or refused by a check; nothing was sent.
        """
        from gmmkvs_ros.robot.braking import check_braking

        msg = trajectory_to_msg(traj)
        if brake_from is None:
            q, v = self.latest_state()
            self._validate(traj, q, v)
            t0 = time.perf_counter()
            self._check_workspace(traj, q, v)
            if timings is not None:
                timings["final_workspace"] = time.perf_counter() - t0
        else:
            q, v = brake_from
            report = check_braking(traj, q, v, self._limits,
                                   acceleration_scaling=self.config.stop_acceleration_scaling)
            if not report.ok:
                raise GenerationError("braking plan refused by its check: " + "; ".join(report.reasons))
        with self._send_lock:
            if token != self._token:
                self._n_cancelled += 1
                raise CancelledByStop(
                    f"cancelled: ~/stop was called while this plan was computed (stop "
                    f"#{self._n_stops}); nothing was sent")
            outcome = self._deliver(msg, "motion" if brake_from is None else "stop")
            self._commanded = (time.monotonic(), np.array(q, float), np.array(v, float), traj)
            return outcome

    def _deliver(self, msg: JointTrajectoryMsg, purpose: str) -> Outcome:
        """Put a checked trajectory (``purpose`` motion or stop) on the controller's
        interface (action or topic). Called only by :meth:`_send_to_controller`, under
        ``_send_lock``.
        """
        try:
            return self._execution.send(msg, purpose=purpose)
        except ExecutionError as err:
            raise GenerationError(str(err)) from err

    def _cancel_motion(self) -> str:
        """Cancel the controller's active motion without a new trajectory, if possible.

        Returns what was done, or "" when the interface cannot cancel: a topic has no goal
        to cancel (the controller follows its newest message until it ends). Used by
        ``~/stop`` for the active goal, and when it has no state to brake from. Called under
        ``_send_lock``.
        """
        try:
            record = self._execution.cancel()
        except ExecutionError as err:
            self.get_logger().error(f"stop: {err}")
            return ""
        if record is None:
            return ""
        return f"canceled goal {record.goal_id[:8]}: the controller holds"

    def _commanded_now(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The controller's setpoint now (q (6,), v (6,)) from the last trajectory sent."""
        from gmmkvs_ros.robot.braking import commanded_state

        with self._send_lock:
            sent = self._commanded
        if sent is None:
            return None
        t_sent, q0, v0, traj = sent
        return commanded_state(traj, q0, v0, time.monotonic() - t_sent)

    def _on_generate(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if not self._generate_busy.acquire(blocking=False):
            self._fail(response, "busy: another ~/generate is being served; call again when it "
                                 "has answered")
            return response
        try:
            return self._serve_generate(response)
        finally:
            self._generate_busy.release()

    def _serve_generate(self, response: Trigger.Response) -> Trigger.Response:
        t_start = time.perf_counter()
        cfg = self.config
        token = self._take_token()
        outcome = None
        try:
            plan, tool_path, timings = self.plan()
            traj = plan.trajectory
            if not cfg.dry_run:
                t0 = time.perf_counter()
                outcome = self._send_to_controller(traj, token, timings=timings)
                timings["final_validation"] = time.perf_counter() - t0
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
        waited = outcome is not None and self._execution.settings.wait_for_result
        if waited:
            outcome = self._execution.wait_result(outcome)
        fields = generation.summary(plan, self._planned_with, dry_run=cfg.dry_run, timings=timings,
                                    total_time=time.perf_counter() - t_start,
                                    execution=None if outcome is None else outcome.as_dict())
        with self._lock:
            self._last = {"result": "ok", **{k: fields[k] for k in ("duration", "points",
                                                                     "final_distance", "dry_run")}}
            if not cfg.dry_run:
                self._n_published += 1
        text = generation.headline(fields, "" if outcome is None else headline(outcome))
        # wait_for_result: the answer is the motion's result, not the acceptance
        response.success = not waited or outcome.state == "succeeded"
        if not response.success:
            with self._lock:
                self._last = {"result": f"motion {outcome.state}", "reason": outcome.reason}
        if response.success:  # (one severity per call site: rclpy refuses a second one)
            self.get_logger().info(text)
        else:
            self.get_logger().error(text)
        for note in plan.workspace.notes:
            self.get_logger().warning(f"workspace check: {note}")
        response.message = trigger_message(text, fields)
        return response

    def _fail(self, response: Trigger.Response, reason: str) -> None:
        with self._lock:
            self._last = {"result": "failed", "reason": reason}
        self.get_logger().error(f"generate failed: {reason}")
        response.success = False
        response.message = trigger_message(f"not generated: {reason}", {"reason": reason})

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Invalidate every plan in progress and brake (or hold, or cancel); see
        :mod:`gmmkvs_ros.robot.stopping` and :mod:`gmmkvs_ros.robot.braking`."""
        from gmmkvs_ros.robot.stopping import brake_source, stop_action

        with self._send_lock:  # no plan is sent between the token bump and the brake
            self._token += 1
            self._n_stops += 1
            token = self._token
            active = self._execution.active()
            source = None
            try:
                source = brake_source(self._states, self._commanded_now(), time.monotonic(),
                                      self.config.max_state_age)
            except Exception as err:  # a bug: still stop the controller by a cancel
                self.get_logger().error(f"stop: no brake source ({type(err).__name__}: {err})")
            if stop_action(active is not None, source) == "cancel":
                cancelled = self._cancel_motion()  # the controller holds (JTC's cancel)
                if cancelled:
                    why = ("no measured joint state to brake from" if source is None else
                           f"no measured joint state to brake from ({source.how})")
                    return self._stop_answer(response, True, f"{why}: {cancelled}",
                                             {"mode": "cancel", "cancelled": cancelled,
                                              "reason": why})
            if source is None:
                return self._stop_nothing(response)
            return self._brake(response, source, token, active)

    def _brake(self, response: Trigger.Response, source: Any, token: int,
               active: Outcome | None) -> Trigger.Response:
        """Send the braking plan from ``source`` (under ``_send_lock``); cancel when it fails."""
        from gmmkvs_ros.robot.braking import braking_plan
        from gmmkvs_ros.robot.stopping import stop_summary

        cfg = self.config
        q, v = source.positions, source.velocities
        try:
            plan = braking_plan(q, v, self._limits, acceleration_scaling=cfg.stop_acceleration_scaling,
                                min_duration=cfg.stop_duration)
            outcome = self._send_to_controller(plan.trajectory, token, brake_from=(q, v))
        except Exception as err:  # a bug, or the interface failed: still try to cancel
            cancelled = self._cancel_motion()
            return self._stop_answer(response, bool(cancelled), f"braking plan not sent ({err})"
                                     + (f"; {cancelled}" if cancelled else
                                        "; use the emergency stop if the arm moves"),
                                     {"reason": str(err), "cancelled": cancelled})
        preempted = active.goal_id if active is not None and outcome.goal_id != active.goal_id else ""
        headline, fields = stop_summary(plan, source, outcome.as_dict(), preempted)
        with self._lock:
            self._last = {"result": "stopped", "stop_mode": plan.mode}
        self.get_logger().info(f"stop: {headline}; rest at {np.round(plan.stop_positions, 4).tolist()}")
        if plan.notes:
            self.get_logger().warning("stop: " + "; ".join(plan.notes))
        response.success = True
        response.message = trigger_message(headline, fields)
        return response

    def _stop_nothing(self, response: Trigger.Response) -> Trigger.Response:
        """A stop with no state to brake from: cancel whatever is active, or say it cannot."""
        cancelled = self._cancel_motion()
        if cancelled:
            return self._stop_answer(response, True, f"no joint state to brake from: {cancelled}",
                                     {"mode": "cancel", "cancelled": cancelled})
        reason = (f"no usable {self.config.joint_states_topic} and no trajectory sent by this "
                  "node: nothing to brake from and no goal to cancel; plans in progress are "
                  "cancelled. Use the emergency stop if the arm moves")
        return self._stop_answer(response, False, f"stop not sent: {reason}",
                                 {"reason": reason, "mode": "none"})

    def _stop_answer(self, response: Trigger.Response, ok: bool, text: str,
                     fields: dict[str, Any]) -> Trigger.Response:
        with self._lock:
            self._last = {"result": "stopped" if ok else "stop failed", "reason": text}
        if ok:  # one severity per call site: rclpy raises on a second one from the same line
            self.get_logger().warning(f"stop: {text}")
        else:
            self.get_logger().error(f"stop: {text}")
        response.success = ok
        response.message = trigger_message(text, fields)
        return response

    # -- diagnostics ------------------------------------------------------------------
    def _status(self) -> tuple[int, str, dict[str, Any]]:
        snap = self._slot.snapshot()
        info, model_error, desc, desc_error = snap.info, snap.model_error, snap.description, snap.description_error
        with self._lock:
            last, n_pub = dict(self._last), self._n_published
        with self._send_lock:
            n_stops, n_cancelled = self._n_stops, self._n_cancelled
        now = time.monotonic()
        good = self._states.last_good()
        age = None if good is None else now - good.received
        state_error = self._states.newest_is_bad()
        conflict = self._states.conflict(now)
        values: dict[str, Any] = {
            "model_loaded": info.get("loaded", False),
            "model_path": info.get("path", str(self.config.model_file)),
            "k": info.get("k", ""),
            "space": info.get("space", ""),
            "dry_run": self.config.dry_run,
            "joint_state_age": "none" if age is None else f"{age:.3f}",
            "trajectories_published": n_pub,
            "stops": n_stops,
            "plans_cancelled_by_stop": n_cancelled,
            "joint_states_publishers": self._state_publishers(),
            **self._states.snapshot(),
            **{f"last_{k}": v for k, v in last.items()},
            **self._execution.diagnostic_values(),
        }
        if model_error:
            values["model_error"] = model_error
        values["robot_description"] = desc.source if desc is not None else "none"
        if desc_error:
            values["robot_description_error"] = desc_error
        cfg = self.config
        level, text = generation.health(
            snap, conflict=conflict, state_error=state_error, state_age=age,
            max_state_age=cfg.max_state_age, dry_run=cfg.dry_run, topic=cfg.joint_states_topic,
            checks_off=[n for n in ("check_workspace", "check_self_collision") if not getattr(cfg, n)])
        return {"ok": OK, "warn": WARN, "error": ERROR}[level], text, values


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run gmmkvs_ros generator``; exit 0 on SIGINT/SIGTERM, 2 on bad parameters."""
    return run_node(GeneratorNode, args, multithreaded=True, num_threads=4)


if __name__ == "__main__":
    sys.exit(main())
